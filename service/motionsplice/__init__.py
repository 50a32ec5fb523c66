"""motionsplice: motion splicing of concurrent upper-body actions onto locomotion.

Conventions everywhere: right-handed, Y up, metres, seconds; quaternions (x, y, z, w).
"""

from motionsplice.core.body_partition import BodyPartition, canonical_joint_names, partition_skeleton
from motionsplice.core.bvh import load_bvh, save_bvh
from motionsplice.core.clip import Clip
from motionsplice.core.footsteps import FootContacts, detect_foot_contacts
from motionsplice.core.skeleton import Skeleton
from motionsplice.data.database import MotionDatabase
from motionsplice.data.manifest import load_manifest
from motionsplice.data.sources import load_database
from motionsplice.errors import (
    BVHError,
    ManifestError,
    MotionDataError,
    MotionspliceError,
    RequestError,
    UnreachableTargetError,
)

__all__ = [
    "BVHError",
    "BodyPartition",
    "Clip",
    "FootContacts",
    "ManifestError",
    "MotionDataError",
    "MotionDatabase",
    "MotionspliceError",
    "RequestError",
    "Skeleton",
    "UnreachableTargetError",
    "canonical_joint_names",
    "detect_foot_contacts",
    "load_bvh",
    "load_database",
    "load_manifest",
    "partition_skeleton",
    "save_bvh",
]
