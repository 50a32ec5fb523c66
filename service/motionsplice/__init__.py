"""motionsplice: motion splicing of concurrent upper-body actions onto locomotion.

Conventions everywhere: right-handed, Y up, metres, seconds; quaternions (x, y, z, w).
"""

from .bvh import load_bvh, save_bvh
from .clip import Clip
from .errors import BVHError, ManifestError, MotionspliceError, RequestError, UnreachableTargetError
from .skeleton import Skeleton

__all__ = [
    "BVHError",
    "Clip",
    "ManifestError",
    "MotionspliceError",
    "RequestError",
    "Skeleton",
    "UnreachableTargetError",
    "load_bvh",
    "save_bvh",
]
