"""Height-and-velocity footstep detector (paper Sec. 3.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class FootContacts:
    """Contact intervals per foot as (N, 2) arrays of [first_frame, last_frame] (inclusive)."""

    left: np.ndarray
    right: np.ndarray
    fps: float
