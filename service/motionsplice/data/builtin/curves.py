"""Timing and shape curves for procedural motion: progress profiles, splines, bumps, periodic noise.

All functions are pure and vectorised (any array shape for the parameter u).
"""

from __future__ import annotations

import numpy as np
from scipy.special import betainc


def min_jerk(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk progress 10u^3 - 15u^4 + 6u^5 on [0, 1]: zero velocity and acceleration at both ends."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    return u**3 * (10.0 + u * (-15.0 + 6.0 * u))


def beta_progress(u: np.ndarray, a: float, b: float) -> np.ndarray:
    """Progress 0 -> 1 whose speed is proportional to u^a (1 - u)^b: a bell peaking at a / (a + b).

    a = b = 2 is the minimum-jerk bell. Human reaches peak a little before half-way and brake
    longer (a < b); a punch accelerates to the end and stops on impact (a > b, b near 1).
    """
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    return betainc(a + 1.0, b + 1.0, u)


def bump(u: np.ndarray, a: float, b: float) -> np.ndarray:
    """u^a (1 - u)^b on [0, 1] scaled to peak 1 at u = a / (a + b); 0 outside. With a, b >= 3 the
    bump starts and ends with zero velocity and acceleration, so adding it keeps a curve C2."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    peak = a / (a + b)
    return (u / peak) ** a * ((1.0 - u) / (1.0 - peak)) ** b


def hermite(p0, v0, p1, v1, u: np.ndarray) -> np.ndarray:
    """Cubic Hermite curve on u in [0, 1] with end values p and end derivatives v (per unit u)."""
    u = np.asarray(u, dtype=float)
    h00 = 2 * u**3 - 3 * u**2 + 1
    h10 = u**3 - 2 * u**2 + u
    h01 = -2 * u**3 + 3 * u**2
    h11 = u**3 - u**2
    return h00 * p0 + h10 * v0 + h01 * p1 + h11 * v1


def quintic(p0, v0, a0, p1, v1, a1, u: np.ndarray) -> np.ndarray:
    """Quintic Hermite curve on u in [0, 1]: end values p, first derivatives v and second
    derivatives a (per unit u) at both ends, so curves joined with it are C2."""
    u = np.asarray(u, dtype=float)
    u2, u3 = u * u, u * u * u
    u4, u5 = u3 * u, u3 * u2
    h0 = 1 - 10 * u3 + 15 * u4 - 6 * u5
    h1 = u - 6 * u3 + 8 * u4 - 3 * u5
    h2 = 0.5 * (u2 - 3 * u3 + 3 * u4 - u5)
    h3 = 0.5 * (u3 - 2 * u4 + u5)
    h4 = -4 * u3 + 7 * u4 - 3 * u5
    h5 = 10 * u3 - 15 * u4 + 6 * u5
    return h0 * p0 + h1 * v0 + h2 * a0 + h3 * a1 + h4 * v1 + h5 * p1


def smooth_positive(x: np.ndarray, width: float) -> np.ndarray:
    """A smooth max(x, 0) (softplus of the given width), so solvers and poses stay differentiable."""
    x = np.asarray(x, dtype=float) / width
    return width * np.logaddexp(0.0, x)


def window(t: np.ndarray, start: float, rise: float, stop: float, fall: float) -> np.ndarray:
    """0 -> 1 -> 0: minimum-jerk up over [start, start + rise], 1, down over [stop - fall, stop]."""
    t = np.asarray(t, dtype=float)
    up = min_jerk((t - start) / max(rise, 1e-12))
    down = 1.0 - min_jerk((t - (stop - fall)) / max(fall, 1e-12))
    return up * down


def periodic_noise(
    rng: np.random.Generator,
    frames: int,
    period: int,
    size: tuple[int, ...],
    band_hz: tuple[float, float],
    fps: float,
    slope: float = 1.0,
) -> np.ndarray:
    """(frames, *size) smooth band-limited noise with unit RMS that repeats every `period` frames.

    A sum of sinusoids whose frequencies are whole multiples of the loop's fundamental (so the
    loop closes exactly) within band_hz, with random phases and amplitudes falling as
    1 / f^slope (postural sway and fidgeting carry most of their motion at the low end).
    """
    base = fps / period
    harmonics = np.arange(max(1, int(np.ceil(band_hz[0] / base))), int(np.floor(band_hz[1] / base)) + 1)
    t = np.arange(frames) / fps
    amp = (harmonics * base) ** (-slope)
    coef = rng.normal(size=(*size, harmonics.size, 2)) * amp[:, None]
    phase = 2 * np.pi * base * t[:, None] * harmonics[None]  # (F, K)
    out = (
        np.cos(phase) @ coef[..., 0].reshape(-1, harmonics.size).T
        + np.sin(phase) @ coef[..., 1].reshape(-1, harmonics.size).T
    )
    out = out.reshape(frames, *size)
    rms = np.sqrt(np.mean(out[: min(frames, period)] ** 2, axis=0))
    return out / np.maximum(rms, 1e-12)


def smooth_ramp(x: np.ndarray, width: float) -> np.ndarray:
    """A C2 max(x, 0) that is exactly 0 below -width and exactly x above +width (unlike
    softplus, no bias where x is well below 0): 2 w (t^3 - t^4 / 2) with t = (x + w) / 2w between."""
    x = np.asarray(x, dtype=float)
    t = np.clip((x + width) / (2.0 * width), 0.0, 1.0)
    return np.where(x >= width, x, 2.0 * width * t**3 * (1.0 - 0.5 * t))


def c2_start(w: np.ndarray, span: float) -> np.ndarray:
    """0.5 w^2 (1 - w / span)^3 on [0, span], 0 beyond: zero value and slope at w = 0 with unit
    second derivative, fading out C2 by w = span. Added to a curve times the missing second
    derivative, it makes the curve's start C2 without disturbing the rest of it."""
    w = np.asarray(w, dtype=float)
    return np.where(w < span, 0.5 * w * w * np.clip(1.0 - w / span, 0.0, 1.0) ** 3, 0.0)


def keyframes(
    u: np.ndarray, knots: np.ndarray, values: np.ndarray, slopes: np.ndarray, first_curvature: np.ndarray | None = None
) -> np.ndarray:
    """A C2 curve through keyframes: value and slope given at each knot (K,), quintic pieces between.

    Second derivatives at interior knots are the change of the neighbouring secant slopes (a
    smooth, shape-preserving choice); at the first knot `first_curvature` when given (to continue
    another curve C2), else the same rule one-sided; at the last knot, zero curvature change from
    its secant. values and slopes may carry a trailing batch axis (K, N) matching u (N,).
    """
    u = np.asarray(u, dtype=float)
    knots = np.asarray(knots, dtype=float)
    values = np.asarray(values, dtype=float)
    slopes = np.asarray(slopes, dtype=float)
    gaps = np.diff(knots)
    secant = np.diff(values, axis=0) / gaps.reshape(-1, *([1] * (values.ndim - 1)))
    curv = np.zeros_like(values)
    if len(knots) > 2:
        span = 0.5 * (knots[2:] - knots[:-2]).reshape(-1, *([1] * (values.ndim - 1)))
        curv[1:-1] = (secant[1:] - secant[:-1]) / span
    if first_curvature is not None:
        curv[0] = first_curvature
    piece = np.clip(np.searchsorted(knots, u, side="right") - 1, 0, len(knots) - 2)
    lo, width = knots[piece], gaps[piece]
    t = (u - lo) / width

    def at(a: np.ndarray) -> np.ndarray:
        return a[piece] if a.ndim == 1 else np.take_along_axis(a, piece[None], axis=0)[0]

    return quintic(
        at(values[:-1]),
        at(slopes[:-1]) * width,
        at(curv[:-1]) * width**2,
        at(values[1:]),
        at(slopes[1:]) * width,
        at(curv[1:]) * width**2,
        t,
    )
