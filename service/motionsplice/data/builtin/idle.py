"""Quiet standing that is never still: one closed 8 s cycle.

- Weight shifts: the pelvis moves over one foot, dwells, moves over the other (the loaded hip
  rises, the free knee softens), turning a little; the trunk stays upright over it.
- Breathing: 15 breaths a minute lift the chest and the clavicles.
- A glance to each side and a nod: the head turns ~15-20 deg, the neck carrying part of it.
- Postural sway and fidgeting: smooth band-limited noise (0.25-2.5 Hz, amplitude falling with
  frequency, see `curves.periodic_noise`) on the trunk, neck, head, clavicles, the hanging hands'
  positions, forearm twist, wrists and fingers. Its amplitude is set so that the upper body's
  median joint speed matches the standing frames of CMU 131_01 (about 8 deg/s,
  bench/realism.py); capture is never still either.

Every component repeats a whole number of times per cycle, so the loop closes exactly.
"""

from __future__ import annotations

import numpy as np

from motionsplice.core import quat
from motionsplice.core.clip import Clip
from motionsplice.core.footsteps import FootContacts
from motionsplice.data.builtin.curves import periodic_noise, window
from motionsplice.data.builtin.rig import FPS, HANDS, SIDE, Rig
from motionsplice.data.builtin.standing import neutral_program, pose
from motionsplice.data.database import Locomotion

IDLE_FRAMES = 480  # 8 s
SWAY_BAND_HZ = (0.25, 2.5)
NOISE_DEG = {"trunk": 0.7, "neck": 1.2, "head": 1.3, "clavicle": 1.0, "supination": 4.0, "wrist": 3.0, "curl": 5.0}
HAND_DRIFT_M = 0.008


def idle(rig: Rig) -> Locomotion:
    period = IDLE_FRAMES
    n = period + 1  # closed: the last frame is the first again
    t = np.arange(n) / FPS
    phase = t / (period / FPS)
    two_pi = 2 * np.pi
    rng = np.random.default_rng(4)
    prog = neutral_program(rig, n)

    def noise(shape: tuple[int, ...], amp_deg: float) -> np.ndarray:
        return np.deg2rad(amp_deg) * periodic_noise(rng, n, period, shape, SWAY_BAND_HZ, FPS)

    # weight shift: dwell over the left foot, shift, dwell over the right (a soft square wave)
    shift = np.tanh(2.5 * np.sin(two_pi * phase + 0.4)) / np.tanh(2.5)
    prog.root_pos[:, 0] += 0.022 * shift + 0.003 * np.sin(two_pi * 3 * phase)
    prog.root_pos[:, 2] += 0.006 * np.sin(two_pi * 2 * phase + 1.1)
    prog.root_pos[:, 1] -= 0.01 + 0.004 * shift**2  # soft knees; the free one softens more
    prog.root_yaw[:] = np.deg2rad(2.0) * np.sin(two_pi * phase + 1.5)
    prog.root_tilt[:, 2] = np.deg2rad(2.5) * shift  # the loaded hip rises
    breath = np.sin(two_pi * 2 * phase)  # 4 s per breath
    prog.trunk[:, 0] = np.deg2rad(2.5) - np.deg2rad(0.8) * breath + noise((), NOISE_DEG["trunk"])  # a slight stoop
    prog.trunk[:, 1] = np.deg2rad(1.5) * np.sin(two_pi * phase + 2.0) + noise((), NOISE_DEG["trunk"])
    prog.trunk[:, 2] = -0.8 * prog.root_tilt[:, 2] + noise((), NOISE_DEG["trunk"])
    # a glance to the left around 2.3 s, to the right around 5.8 s, and a small nod
    look = np.deg2rad(18.0) * window(t, 1.7, 0.45, 3.1, 0.5) - np.deg2rad(13.0) * window(t, 5.2, 0.4, 6.6, 0.5)
    nod = np.deg2rad(5.0) * window(t, 3.9, 0.3, 4.6, 0.35)
    gaze = np.stack([nod, look, np.zeros(n)], axis=1)
    prog.neck[:] = 0.35 * gaze - 0.3 * prog.trunk + noise((3,), NOISE_DEG["neck"])
    prog.head[:] = 0.33 * gaze - 0.2 * prog.trunk + noise((3,), NOISE_DEG["head"])
    for k, hand in enumerate(HANDS):
        side = SIDE[hand]
        # the hanging hands swing a little with the weight shift and drift
        prog.palm_chest[:, k, 0] += 0.006 * side * shift
        prog.palm_chest[:, k] += HAND_DRIFT_M * periodic_noise(rng, n, period, (3,), SWAY_BAND_HZ, FPS)
        prog.clav_extra[:, k, 0] = np.deg2rad(1.2) * (0.5 + 0.5 * breath) + noise((), NOISE_DEG["clavicle"])
        prog.clav_extra[:, k, 1] = noise((), NOISE_DEG["clavicle"])
        prog.wrist[:, k, 0] += noise((), NOISE_DEG["supination"])
        prog.wrist[:, k, 1] += noise((), NOISE_DEG["wrist"])
        prog.curl[:, k] += noise((), NOISE_DEG["curl"])
    root_pos, local_rot, _ = pose(rig, prog)
    clip = Clip(rig.skeleton, root_pos, quat.canonical(local_rot), FPS)  # every joint turns < 180 deg
    whole = np.array([[0, n - 1]], dtype=np.int64)
    none = np.zeros(0, dtype=np.int64)
    contacts = FootContacts(whole, whole.copy(), FPS, none, none.copy())
    return Locomotion(id="idle", clip=clip, loopable=True, contacts=contacts, speed_mps=0.0)
