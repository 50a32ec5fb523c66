"""BVH read and write for any hierarchy and channel order.

Units are normalised to metres on load (`scale` metres per file unit, or `height_m` for the
rig's standing height); each joint keeps its own channel order for writing. Joints may carry
3 rotation channels, 3 position channels, or both (6, in any order). Position channels of
the root give `Clip.root_pos`; those of other joints give `Clip.local_translation` (they
replace the joint's OFFSET, as the root's do). Angles are intrinsic Euler angles in degrees
in the file's channel order (BVH's convention: "Zrotation Yrotation Xrotation" is Rz Ry Rx).

Reading is defensive: the header is checked before the body is read, the body must fit the
size its `Frames:` line can explain, and every malformed file raises `BVHError` naming the
line and what was expected.
"""

from __future__ import annotations

import io
import itertools
import math
import os
import re
import threading
import warnings
from collections.abc import Callable

import numpy as np

from motionsplice.core import kernels, quat
from motionsplice.core.clip import Clip
from motionsplice.core.skeleton import Skeleton
from motionsplice.errors import BVHError, MotionspliceError

CMU_UNIT_M = 0.056444  # cgspeed CMU conversion: one unit is (1/0.45)*2.54 cm

# The hierarchy (and the MOTION/Frames/Frame Time lines) must lie within this many bytes:
# a large file of garbage is rejected after reading this much, not all of it.
HEADER_LIMIT_BYTES = 1 << 20
# Upper bound on the text of one channel value including its separator ("-123.4567890123 ");
# a body larger than Frames * width * this is not a BVH body and is rejected unread.
MAX_BYTES_PER_VALUE = 64
# An fps within this relative distance of an integer is snapped to it (120.00048 -> 120).
FPS_SNAP_TOLERANCE = 1e-4

_POS = ("Xposition", "Yposition", "Zposition")
_ROT = ("Xrotation", "Yrotation", "Zrotation")
_MOTION_RE = re.compile(rb"^[ \t]*MOTION[ \t]*\r?$", re.MULTILINE | re.IGNORECASE)
_CHANNEL_SPELLING = {c.lower(): c for c in _POS + _ROT}
_LEADING_SPACE_RE = re.compile(rb"\s*")
_FRAMES_RE = re.compile(r"^frames:\s*(\S*)$", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"^frame\s+time:\s*(\S*)$", re.IGNORECASE)


# -- hierarchy ---------------------------------------------------------------------------
class _Lines:
    """Whitespace-split lines of the hierarchy with 1-based line numbers (CRLF/tabs tolerant)."""

    def __init__(self, text: str, path: str | None, motion_line: int | None = None):
        # split on "\n" only (not str.splitlines) so numbering matches the byte offsets we
        # count for the motion section, also for files with stray "\r" or form feeds
        self.rows = [(i + 1, ln.split()) for i, ln in enumerate(text.split("\n"))]
        self.pos = 0
        self.path = path
        self.motion_line = motion_line  # the MOTION line that ends the text, if any

    def next(self, expected: str) -> tuple[int, list[str]]:
        while self.pos < len(self.rows):
            num, toks = self.rows[self.pos]
            self.pos += 1
            if toks:
                return num, toks
        if self.motion_line is not None:
            raise BVHError(f"expected {expected}, got MOTION", self.motion_line, self.path)
        raise BVHError(f"unexpected end of file, expected {expected}", self.last_content_line(), self.path)

    def last_content_line(self) -> int:
        return next((num for num, toks in reversed(self.rows) if toks), 1)

    def error(self, line: int, msg: str) -> BVHError:
        return BVHError(msg, line, self.path)


def _floats(lines: _Lines, line: int, toks: list[str], n: int, what: str) -> list[float]:
    if len(toks) != n:
        raise lines.error(line, f"expected {n} numbers for {what}, got {len(toks)}")
    try:
        values = [float(t) for t in toks]
    except ValueError:
        raise lines.error(line, f"expected numbers for {what}, got {' '.join(toks)!r}") from None
    if not all(map(math.isfinite, values)):
        raise lines.error(line, f"expected finite numbers for {what}")
    return values


def _parse_channels(lines: _Lines, num: int, toks: list[str], name: str) -> tuple[str, ...]:
    if toks[0].upper() != "CHANNELS" or len(toks) < 2:
        raise lines.error(num, f"expected 'CHANNELS <count> <names...>' for joint {name!r}")
    try:
        count = int(toks[1])
    except ValueError:
        raise lines.error(num, f"expected a channel count, got {toks[1]!r}") from None
    # channel names are matched case-insensitively and stored in the canonical spelling
    chans = []
    for c in toks[2:]:
        known = _CHANNEL_SPELLING.get(c.lower())
        if known is None:
            raise lines.error(num, f"unknown channel {c!r} (expected X/Y/Z position/rotation)")
        chans.append(known)
    if count != len(chans):
        raise lines.error(num, f"CHANNELS says {count} but lists {len(chans)} channels")
    if len(set(chans)) != len(chans):
        raise lines.error(num, f"repeated channel in {' '.join(chans)!r}")
    n_rot = sum(c in _ROT for c in chans)
    n_pos = len(chans) - n_rot
    if n_rot not in (0, 3):
        raise lines.error(num, f"expected three rotation channels or none, got {n_rot}")
    if n_pos not in (0, 3):
        raise lines.error(num, f"expected three position channels or none, got {n_pos}")
    return tuple(chans)


def _parse_hierarchy(lines: _Lines):
    names, parents, offsets, channels, ends = [], [], [], [], {}
    num, toks = lines.next("HIERARCHY")
    if toks[0].upper() != "HIERARCHY":
        raise lines.error(num, f"expected HIERARCHY, got {toks[0][:40]!r}")
    num, toks = lines.next("ROOT")
    if toks[0].upper() != "ROOT" or len(toks) < 2:
        raise lines.error(num, "expected 'ROOT <name>'")
    stack: list[int] = []  # indices of the joints whose blocks are open
    pending: tuple[str, int, int] | None = (" ".join(toks[1:]), -1, num)
    while True:
        if pending is not None:
            name, parent, decl_line = pending
            pending = None
            num, toks = lines.next("{")
            if toks != ["{"]:
                raise lines.error(num, f"expected '{{' after joint {name!r}")
            num, toks = lines.next("OFFSET")
            if toks[0].upper() != "OFFSET":
                raise lines.error(num, f"expected OFFSET for joint {name!r}")
            off = _floats(lines, num, toks[1:], 3, "OFFSET")
            num, toks = lines.next("CHANNELS")
            chans = _parse_channels(lines, num, toks, name)
            if name in names:
                raise lines.error(decl_line, f"duplicate joint name {name!r}")
            names.append(name)
            parents.append(parent)
            offsets.append(off)
            channels.append(chans)
            stack.append(len(names) - 1)
            continue
        num, toks = lines.next("JOINT, End Site or '}'")
        head = toks[0].upper()
        if head == "JOINT":
            if len(toks) < 2:
                raise lines.error(num, "expected 'JOINT <name>'")
            pending = (" ".join(toks[1:]), stack[-1], num)
        elif head == "END":
            owner = stack[-1]
            n2, t2 = lines.next("{")
            if t2 != ["{"]:
                raise lines.error(n2, "expected '{' after End Site")
            n2, t2 = lines.next("OFFSET")
            if t2[0].upper() != "OFFSET":
                raise lines.error(n2, "expected OFFSET in End Site")
            ends[owner] = _floats(lines, n2, t2[1:], 3, "End Site OFFSET")
            n2, t2 = lines.next("}")
            if t2 != ["}"]:
                raise lines.error(n2, "expected '}' closing End Site")
        elif toks == ["}"]:
            stack.pop()
            if not stack:
                return names, parents, offsets, channels, ends
        else:
            raise lines.error(num, f"expected JOINT, End Site or '}}', got {toks[0][:40]!r}")


# -- file layout ---------------------------------------------------------------------------
def _find_motion_line(head: bytes) -> tuple[int, int] | None:
    """(start, end) byte offsets of the line that reads just MOTION, or None.

    bytes.find first (fast on a MiB); the case-insensitive regex only when that fails.
    """
    pos = 0
    while (i := head.find(b"MOTION", pos)) >= 0:
        start = head.rfind(b"\n", 0, i) + 1
        end = head.find(b"\n", i)
        end = len(head) if end < 0 else end
        if head[start:end].strip() == b"MOTION":
            return start, end
        pos = i + 6
    m = _MOTION_RE.search(head)
    return None if m is None else (m.start(), m.end())


def _header_lines(head: bytes, pos: int, first_line: int, path: str) -> tuple[int, float, int, int]:
    """Parse 'Frames:' and 'Frame Time:' from head[pos:], the bytes after the MOTION line.

    Returns (frames, frame_time_s, byte offset of the body in head, line number of the body).
    """
    found: list[tuple[int, str]] = []
    line = first_line
    while len(found) < 2:
        end = head.find(b"\n", pos)
        if end < 0:
            # the last header line may end the file without a newline
            if pos < len(head) and head[pos:].strip():
                found.append((line, head[pos:].decode("utf-8", errors="replace").strip()))
                pos = len(head)
                continue
            what = "'Frames: <count>'" if not found else "'Frame Time: <seconds>'"
            raise BVHError(f"unexpected end of header, expected {what}", line, path)
        text = head[pos:end].decode("utf-8", errors="replace").strip()
        if text:
            found.append((line, text))
        pos, line = end + 1, line + 1
    (frames_line, frames_text), (time_line, time_text) = found
    m = _FRAMES_RE.match(frames_text)
    if m is None:
        raise BVHError(f"expected 'Frames: <count>', got {frames_text[:40]!r}", frames_line, path)
    try:
        frames = int(m.group(1))
    except ValueError:
        raise BVHError(f"expected a frame count, got {m.group(1)[:40]!r}", frames_line, path) from None
    if frames < 1:
        raise BVHError(f"expected at least one frame, got Frames: {frames}", frames_line, path)
    m = _FRAME_TIME_RE.match(time_text)
    if m is None:
        raise BVHError(f"expected 'Frame Time: <seconds>', got {time_text[:40]!r}", time_line, path)
    try:
        frame_time = float(m.group(1))
    except ValueError:
        raise BVHError(f"expected a frame time in seconds, got {m.group(1)[:40]!r}", time_line, path) from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise BVHError(f"frame time must be a positive number, got {frame_time}", time_line, path)
    return frames, frame_time, pos, line


def snap_fps(frame_time_s: float) -> float:
    """The frame rate of a frame time, snapped to an integer within 0.01% (0.0083333 -> 120)."""
    fps = 1.0 / frame_time_s
    nearest = round(fps)
    if nearest >= 1 and abs(fps - nearest) <= FPS_SNAP_TOLERANCE * nearest:
        return float(nearest)
    return fps


def _diagnose_body(
    body: bytes, first_line: int, frames: int, width: int, path: str, parser_error: str | None = None
) -> BVHError:
    """Find the first bad line of a motion body the fast parser refused (error path only)."""
    rows = 0
    line = first_line
    last_content_line = first_line - 1
    for raw in body.split(b"\n"):
        toks = raw.split()
        if toks:
            last_content_line = line
            if rows == frames:
                return BVHError(f"expected {frames} frame lines (Frames: {frames}), found more", line, path)
            if len(toks) != width:
                return BVHError(f"expected {width} channel values, got {len(toks)}", line, path)
            for col, tok in enumerate(toks):
                try:
                    value = float(tok)
                except ValueError:
                    shown = tok[:40].decode("utf-8", errors="replace")
                    return BVHError(f"expected a number in column {col + 1}, got {shown!r}", line, path)
                if not np.isfinite(value):
                    return BVHError(f"expected a finite number in column {col + 1}", line, path)
            rows += 1
        line += 1
    if rows < frames:
        return BVHError(f"file ends after {rows} of {frames} frames (Frames: {frames})", last_content_line, path)
    # every line looked fine to Python's float() but not to numpy's parser (e.g. "1_0")
    return BVHError(f"unreadable motion data: {parser_error}", first_line, path)


# The fast motion parser reads plain decimals ("-12.3456", "0", "+.5", "7.") separated by
# blanks and line breaks; any other byte (an exponent, "nan", a form feed, garbage) sends the
# body to numpy.loadtxt, which reads or rejects it as before.
_BLANKS = b" \t\r\n"
_DECIMAL_BYTES = b"0123456789.-+" + _BLANKS
_FAST_MAX_PLACES = 15  # digits and point of one token: its digits as an integer stay < 2**50
# _PLACE[place, byte], place counted from the token's end: for a digit, digit * 10**place
# (< 2**50); for the point, (1 + 64 * place) << 50, so the top bits of a token's sum say how
# many points it has and where; a sign is 0 (one more row than places: a signed token of 15
# places has its sign at place 15). Sums are taken modulo 2**64 (a wrapping running sum).
_PLACE = np.zeros((_FAST_MAX_PLACES + 1, 256), dtype=np.uint64)
_PLACE[:, 48:58] = np.arange(10, dtype=np.uint64) * 10 ** np.arange(_FAST_MAX_PLACES + 1, dtype=np.uint64)[:, None]
_PLACE[:, 46] = (1 + 64 * np.arange(_FAST_MAX_PLACES + 1, dtype=np.uint64)) << np.uint64(50)
_PLACE_FLAT = _PLACE.ravel()
_LOW50 = np.uint64((1 << 50) - 1)
_POW10 = 10.0 ** np.arange(_FAST_MAX_PLACES + 2)  # exact doubles
_FAST_CHUNK = 1 << 16  # bytes per step of the per-byte pass (two buffers of 8 bytes a byte)
_fast_scratch = threading.local()


def _fast_buffers() -> tuple[np.ndarray, np.ndarray]:
    """This thread's two scratch buffers for the per-byte pass of `_parse_motion_fast`."""
    bufs = getattr(_fast_scratch, "bufs", None)
    if bufs is None:
        size = _FAST_CHUNK + 2 * _FAST_MAX_PLACES
        bufs = _fast_scratch.bufs = (np.empty(size, dtype=np.intp), np.empty(size, dtype=np.uint64))
    return bufs


def _parse_motion_fast(body: bytes, frames: int, width: int) -> np.ndarray | None:
    """The motion table of a body of plain decimals, or None to say "ask numpy.loadtxt"
    (anything else, or any doubt about the layout; the careful path then names the line).

    With numba one compiled pass over the bytes (`kernels.parse_decimals_kernel`); else
    vectorised over them. Either way each token's digits are taken as one exact integer M (at
    most 15 digits) that is divided by 10**q (q digits after the point). Both are exact
    doubles and IEEE division rounds correctly, so the value is the correctly rounded
    decimal: bit for bit what strtod (and loadtxt) give. The layout must be what loadtxt
    accepts here: `frames` lines of `width` tokens, blank lines anywhere, "\r" only in "\r\n".
    """
    n = frames * width
    if n == 0 or len(body) >= 1 << 31:
        return None
    if kernels.ENABLED:  # the same reading, byte by byte, in one compiled pass
        values, ok = kernels.parse_decimals_kernel(
            np.frombuffer(body, dtype=np.uint8), frames, width, _FAST_MAX_PLACES, _POW10
        )
        return values.reshape(frames, width) if ok else None
    if body.translate(None, _DECIMAL_BYTES):
        return None
    if b"\r" in body and body.count(b"\r") != body.count(b"\r\n"):
        return None  # loadtxt refuses a lone carriage return
    b = np.frombuffer(body, dtype=np.uint8)
    edges = np.flatnonzero(np.diff(b > 32, prepend=False, append=False))
    if len(edges) != 2 * n:
        return None
    starts, ends = edges[0::2], edges[1::2]
    # each frame's tokens on one line, each frame on a later line than the one before
    breaks = np.flatnonzero(b == 10)
    row_first = np.searchsorted(breaks, starts[0::width])
    row_last = np.searchsorted(breaks, starts[width - 1 :: width])
    if not (np.array_equal(row_first, row_last) and bool(np.all(row_first[1:] > row_last[:-1]))):
        return None
    lengths = (ends - starts).astype(np.int32)
    c = np.frombuffer(body.translate(None, _BLANKS), dtype=np.uint8)  # the tokens back to back
    first = np.cumsum(lengths) - lengths
    signs = c[first]
    negative = signs == 45
    has_sign = negative | (signs == 43)
    if int(np.count_nonzero(has_sign)) != body.count(b"-") + body.count(b"+"):
        return None  # a sign inside a token
    if int((lengths - has_sign).max()) > _FAST_MAX_PLACES:
        return None
    # Per byte, in chunks of about _FAST_CHUNK bytes through two reused buffers (fresh arrays
    # the size of the body would cost more in page faults than the arithmetic): its row in
    # _PLACE (its place counted from its token's end) as a running sum of steps, -1 per byte
    # and length - 1 at each token's first byte; then each token's sum as a difference of
    # the running sum of its bytes' _PLACE values (exact modulo 2**64).
    last = first + (lengths - 1)
    steps = (lengths - 1) * 256
    sums = np.empty(n, dtype=np.uint64)
    index_buf, value_buf = _fast_buffers()
    bounds = [*np.searchsorted(first, np.arange(0, len(c), _FAST_CHUNK)).tolist(), n]
    for t0, t1 in itertools.pairwise(bounds):
        if t0 == t1:
            continue
        lo = int(first[t0])
        hi = int(last[t1 - 1]) + 1
        index = index_buf[: hi - lo]
        index.fill(-256)
        index[first[t0:t1] - lo] = steps[t0:t1]
        np.cumsum(index, out=index)
        index += c[lo:hi]
        value = value_buf[: hi - lo]
        _PLACE_FLAT.take(index, out=value)
        np.cumsum(value, out=value)
        at_ends = value[last[t0:t1] - lo]
        sums[t0] = at_ends[0]
        np.subtract(at_ends[1:], at_ends[:-1], out=sums[t0 + 1 : t1])
    point = (sums >> np.uint64(50)).astype(np.int32)
    has_dot = point > 0
    if not bool(np.all((point & 63) == has_dot)) or int((lengths - has_sign - has_dot).min()) < 1:
        return None  # two points in a token, or no digit
    # Below, in place where it can be: fresh arrays the size of the table cost page faults.
    # The digits, the point counted as a zero digit (< 2**50, exact as a double); a token
    # without a point is taken as ending in one, so full = high * 10**(q+1) + 0 + low
    np.bitwise_and(sums, _LOW50, out=sums)
    full = sums.astype(float)
    np.multiply(full, 10.0, out=full, where=~has_dot)
    np.right_shift(point, 6, out=point)  # q: digits after the point
    below = _POW10.take(point)
    point += 1
    above = _POW10.take(point)
    out = np.divide(full, above)
    np.floor(out, out=out)  # high, exact: the quotient's fraction is below 0.1
    np.multiply(above, out, out=above)
    np.subtract(full, above, out=full)  # low
    # M = high * 10**q + low (exact integers below 2**50), value = M / 10**q
    np.multiply(out, below, out=out)
    np.add(out, full, out=out)
    np.divide(out, below, out=out)
    np.negative(out, out=out, where=negative)
    return out.reshape(frames, width)


def _read_motion(f, body_bytes: int, first_line: int, frames: int, width: int, path: str) -> np.ndarray:
    body = f.read(body_bytes)
    values = _parse_motion_fast(body, frames, width)
    if values is not None:
        return values
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data" is handled below
            values = np.loadtxt(io.BytesIO(body), dtype=float, comments=None, ndmin=2)
    except ValueError as e:
        raise _diagnose_body(body, first_line, frames, width, path, str(e)) from None
    if values.shape != (frames, width) or not np.isfinite(values).all():
        raise _diagnose_body(body, first_line, frames, width, path)
    return values


# Metres per file unit of the unit hints a manifest or caller may give.
UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "cmu": CMU_UNIT_M}
_UNIT_NAMES = {"m": "metres", "cm": "centimetres", "mm": "millimetres", "in": "inches", "cmu": "CMU cgspeed units"}


def guess_unit(standing_height: float) -> str:
    """The unit hint (a key of UNITS_M) of a rig standing this many file units tall."""
    if 0.5 <= standing_height <= 3.0:
        return "m"
    if 15.0 <= standing_height <= 45.0:
        return "cmu"
    if 50.0 <= standing_height <= 300.0:
        return "cm"
    if 500.0 <= standing_height <= 3000.0:
        return "mm"
    raise BVHError(
        f"cannot guess the units of a rig standing {standing_height:.3g} units tall; give scale, units or height_m"
    )


def unit_name(unit: str) -> str:
    return _UNIT_NAMES[unit]


def file_standing_height(clip_u: Clip) -> tuple[float, str]:
    """(standing height in file units, how it was found) of a clip as read: the rest pose's when
    it stands upright, else measured in the motion (`core.stature.rig_height`)."""
    from motionsplice.core.body_partition import partition_skeleton
    from motionsplice.core.clip import as_method_rig
    from motionsplice.core.stature import rig_height

    rig = as_method_rig(clip_u)
    return rig_height(rig, partition_skeleton(rig.skeleton))


def _scale_factor(
    clip_u: Callable[[], Clip], scale: float | None, height_m: float | None, units: str | None, path: str
) -> tuple[float, str]:
    """(metres per file unit, how it was decided); clip_u() is the clip in file units."""
    given = [k for k, v in (("scale", scale), ("height_m", height_m), ("units", units)) if v is not None]
    if len(given) > 1:
        raise BVHError(f"give one of scale, height_m and units, not {' and '.join(given)}", None, path)
    if units is not None:
        if units not in UNITS_M:
            raise BVHError(f"unknown units {units!r}; use one of {list(UNITS_M)}", None, path)
        return UNITS_M[units], f"units = {units!r} ({unit_name(units)})"
    if scale is not None:
        if not (np.isfinite(scale) and scale > 0):
            raise BVHError(f"scale must be a positive number, got {scale}", None, path)
        return float(scale), f"scale = {scale:g} m per unit"
    if height_m is not None and not (np.isfinite(height_m) and height_m > 0):
        raise BVHError(f"height_m must be a positive number, got {height_m}", None, path)
    try:
        standing, how = file_standing_height(clip_u())
    except MotionspliceError as err:
        what = "scale by height" if height_m is not None else "guess the units"
        raise BVHError(f"cannot {what}: {err}; give scale or units", None, path) from None
    if height_m is not None:
        if standing <= 0:
            raise BVHError("cannot scale by height: the rig has zero height", None, path)
        return float(height_m) / standing, f"height_m = {height_m:g} (standing height {standing:.4g} units, {how})"
    unit = guess_unit(standing)
    return UNITS_M[unit], f"{unit_name(unit)}, guessed from a standing height of {standing:.4g} units ({how})"


def load_bvh(
    path: str | os.PathLike,
    scale: float | None = None,
    height_m: float | None = None,
    units: str | None = None,
    guess_units: bool = False,
) -> Clip:
    """Read a BVH file into a Clip in metres.

    scale:    metres per file unit (e.g. CMU_UNIT_M for the cgspeed CMU files, 0.01 for cm).
    height_m: alternatively, the standing height to scale to: the rest pose's (end sites
              included) when it stands upright, else measured in the motion (`core.stature`).
    units:    alternatively, a unit hint: "m", "cm", "mm", "in" or "cmu" (UNITS_M).
    None:     the file's units are taken as metres; guess_units=True guesses them from the
              standing height instead (`guess_unit`). `load_bvh_with_units` also says which.
    The frame rate is snapped to an integer when within 0.01% of one.
    Raises BVHError (with the line number where there is one) for any malformed file.
    """
    return load_bvh_with_units(path, scale, height_m, units, guess_units)[0]


def load_bvh_with_units(
    path: str | os.PathLike,
    scale: float | None = None,
    height_m: float | None = None,
    units: str | None = None,
    guess_units: bool = False,
) -> tuple[Clip, str]:
    """`load_bvh`, and a line saying how the file's units were decided (for `motionsplice info`)."""
    path_s = str(path)
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            head = f.read(HEADER_LIMIT_BYTES)
            if head.startswith(b"\xef\xbb\xbf"):
                head = b"   " + head[3:]  # UTF-8 BOM: keep byte offsets, drop the mark
            lead = _LEADING_SPACE_RE.match(head).end()
            if lead == len(head):
                raise BVHError("empty file, expected HIERARCHY", 1, path_s)
            first = head[lead : lead + 9]
            if first.upper() != b"HIERARCHY":
                line = head.count(b"\n", 0, lead) + 1
                raise BVHError(f"expected HIERARCHY at the start of the file, got {first!r}", line, path_s)
            motion = _find_motion_line(head)
            if motion is None:
                if len(head) >= HEADER_LIMIT_BYTES:
                    raise BVHError(f"no MOTION line within the first {HEADER_LIMIT_BYTES} bytes", None, path_s)
                # parse what there is, so a broken hierarchy is named by its line
                lines = _Lines(head.decode("utf-8", errors="replace"), path_s)
                _parse_hierarchy(lines)
                _expect_blank_rest(lines)
                raise BVHError("expected MOTION after the hierarchy", lines.last_content_line(), path_s)
            motion_start, motion_end = motion
            motion_line = head.count(b"\n", 0, motion_start) + 1
            hierarchy = head[:motion_start].decode("utf-8", errors="replace")
            lines = _Lines(hierarchy, path_s, motion_line)
            names, parents, offsets, channels, ends = _parse_hierarchy(lines)
            _expect_blank_rest(lines)
            # past the newline that ends "MOTION"
            frames, frame_time, body_start, body_line = _header_lines(head, motion_end + 1, motion_line + 1, path_s)
            width = sum(len(c) for c in channels)
            if width == 0:
                raise BVHError("the hierarchy declares no channels", motion_line, path_s)
            body_bytes = size - body_start
            limit = frames * width * MAX_BYTES_PER_VALUE + 1024
            if body_bytes > limit:
                raise BVHError(
                    f"motion data is {body_bytes} bytes, more than {frames} frames of {width} "
                    f"channels can take (at most {limit})",
                    body_line - 1,
                    path_s,
                )
            f.seek(body_start)
            values = _read_motion(f, body_bytes, body_line, frames, width, path_s)
    except OSError as e:
        raise BVHError(f"cannot read file: {e.strerror or e}", None, path_s) from None
    skeleton_u = Skeleton(
        tuple(names), np.asarray(parents, dtype=np.int64), np.asarray(offsets, dtype=float), ends, tuple(channels)
    )
    fps = snap_fps(frame_time)
    if scale is None and height_m is None and units is None and not guess_units:
        return clip_from_channels(skeleton_u, values, fps), "metres (no scale, height_m or units given)"
    factor, how = _scale_factor(lambda: clip_from_channels(skeleton_u, values, fps), scale, height_m, units, path_s)
    return clip_from_channels(skeleton_u, values, fps, factor), how


def _expect_blank_rest(lines: _Lines) -> None:
    while lines.pos < len(lines.rows):
        num, toks = lines.rows[lines.pos]
        lines.pos += 1
        if toks:
            raise lines.error(num, f"expected MOTION after the hierarchy, got {toks[0][:40]!r}")


# -- channels <-> clip -----------------------------------------------------------------------
def _columns(skeleton: Skeleton) -> tuple[dict[str, tuple[list[int], list[int]]], list[tuple[int, list[int]]]]:
    """Column layout of the motion table.

    Returns (rotation groups: euler order -> (joints, columns (3 per joint, in order)),
             position blocks: [(joint, [x_col, y_col, z_col])]).
    """
    rot_groups: dict[str, tuple[list[int], list[int]]] = {}
    pos_blocks: list[tuple[int, list[int]]] = []
    col = 0
    for j, chans in enumerate(skeleton.channels):
        rot = [(c[0], col + i) for i, c in enumerate(chans) if c in _ROT]
        pos = {c[0]: col + i for i, c in enumerate(chans) if c in _POS}
        if rot:
            order = "".join(axis for axis, _ in rot)
            joints, cols = rot_groups.setdefault(order, ([], []))
            joints.append(j)
            cols.extend(c for _, c in rot)
        if pos:
            pos_blocks.append((j, [pos["X"], pos["Y"], pos["Z"]]))
        col += len(chans)
    return rot_groups, pos_blocks


def _column_block(values: np.ndarray, cols: list[int]) -> np.ndarray:
    """values[:, cols], as a view when the columns are consecutive (no copy of the table)."""
    first = cols[0]
    if cols == list(range(first, first + len(cols))):
        return values[:, first : first + len(cols)]
    return values[:, cols]


def clip_from_channels(skeleton_u: Skeleton, values: np.ndarray, fps: float, factor: float = 1.0) -> Clip:
    """A Clip from a BVH motion table (F, C) in file units and degrees; lengths times factor."""
    frames = values.shape[0]
    joints = skeleton_u.num_joints
    rot_groups, pos_blocks = _columns(skeleton_u)
    local_rot = None
    if len(rot_groups) == 1:
        ((order, (group, cols)),) = rot_groups.items()
        if group == list(range(joints)):
            # the common case (e.g. every CMU file): every joint rotates, in one order, so the
            # conversion's output is the clip's array (no fill, no scatter, no extra MB)
            local_rot = quat.from_euler(order, _column_block(values, cols).reshape(frames, joints, 3))
    if local_rot is None:
        local_rot = np.empty((frames, joints, 4))
        local_rot[:] = quat.IDENTITY
        for order, (group, cols) in rot_groups.items():
            # one vectorised conversion for every joint sharing this rotation order
            angles = _column_block(values, cols).reshape(frames, len(group), 3)
            local_rot[:, group] = quat.from_euler(order, angles)
    root_pos = np.tile(skeleton_u.offsets[0] * factor, (frames, 1))
    translation = None
    for j, cols in pos_blocks:
        if j == 0:
            root_pos = values[:, cols] * factor
        else:
            if translation is None:
                translation = np.tile(skeleton_u.offsets * factor, (frames, 1, 1))
            translation[:, j] = values[:, cols] * factor
    return Clip(skeleton_u.scaled(factor), root_pos, local_rot, fps, translation)


def channel_table(clip: Clip, scale: float = 1.0) -> np.ndarray:
    """The BVH motion table (F, C) of a clip: each joint's channels in its own order.

    Positions in file units (metres / scale), angles in degrees.
    """
    sk = clip.skeleton
    frames = clip.num_frames
    width = sum(len(c) for c in sk.channels)
    table = np.empty((frames, width))
    rot_groups, pos_blocks = _columns(sk)
    for order, (group, cols) in rot_groups.items():
        table[:, cols] = quat.to_euler(order, clip.local_rot[:, group]).reshape(frames, -1)
    for j, cols in pos_blocks:
        if j == 0:
            p = clip.root_pos
        elif clip.local_translation is not None:
            p = clip.local_translation[:, j]
        else:
            p = np.broadcast_to(sk.offsets[j], (frames, 3))
        table[:, cols] = p / scale
    return table


def save_bvh(clip: Clip, path: str | os.PathLike, scale: float = 1.0, precision: int = 10) -> None:
    """Write a clip as BVH in each joint's own channel order; lengths are metres / scale.

    precision: decimals written; the default 10 keeps a round trip within 1e-9 m.
    """
    if not (np.isfinite(scale) and scale > 0):
        raise BVHError(f"scale must be a positive number, got {scale}", None, str(path))
    sk = clip.skeleton
    inv = 1.0 / scale
    fmt = f"{{:.{precision}f}}"
    out: list[str] = ["HIERARCHY"]
    children: dict[int, list[int]] = {j: [] for j in range(sk.num_joints)}
    for j in range(1, sk.num_joints):
        children[int(sk.parents[j])].append(j)

    def offset_line(ind: str, values: np.ndarray) -> str:
        return f"{ind}OFFSET " + " ".join(fmt.format(v * inv) for v in values)

    # depth-first with an explicit stack (no recursion limit on deep rigs); ("close", j)
    # entries write a joint's end site and closing brace after its children
    stack: list[tuple[str, int, int]] = [("open", 0, 0)]
    while stack:
        what, j, depth = stack.pop()
        ind = "\t" * depth
        if what == "open":
            out.append(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {sk.names[j]}")
            out.append(f"{ind}{{")
            out.append(offset_line(ind + "\t", sk.offsets[j]))
            out.append(f"{ind}\tCHANNELS {len(sk.channels[j])} " + " ".join(sk.channels[j]))
            stack.append(("close", j, depth))
            stack.extend(("open", c, depth + 1) for c in reversed(children[j]))
        else:
            if j in sk.end_sites:
                out += [f"{ind}\tEnd Site", f"{ind}\t{{", offset_line(ind + "\t\t", sk.end_sites[j]), f"{ind}\t}}"]
            out.append(f"{ind}}}")
    out.append("MOTION")
    out.append(f"Frames: {clip.num_frames}")
    out.append(f"Frame Time: {1.0 / clip.fps:.12f}")
    table = channel_table(clip, scale)
    try:
        with open(path, "w", newline="\n") as f:
            f.write("\n".join(out) + "\n")
            np.savetxt(f, table, fmt=f"%.{precision}f", delimiter=" ")
    except OSError as e:
        raise BVHError(f"cannot write file: {e.strerror or e}", None, str(path)) from None
