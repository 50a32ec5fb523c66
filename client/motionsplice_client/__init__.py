"""motionsplice client SDK: REST and websocket clients, a pose player, engine conversions.

Imports nothing from the service package. Needs httpx and websockets; numpy is needed for
PosePlayer, the conversions and the BVH writer (frames are numpy arrays when it is present).
"""

from .client import AsyncSpliceClient, SpliceClient
from .errors import (
    ApiError,
    AuthError,
    ConnectionLostError,
    InvalidInputError,
    InvalidRequestError,
    NotFoundError,
    PayloadTooLargeError,
    RateLimitedError,
    RequestTimeoutError,
    ServerError,
    SpliceClientError,
    StreamBusyError,
    StreamError,
    StreamProtocolError,
    StreamRejectedError,
    TransportError,
    UnavailableError,
    UnreachableTargetError,
)
from .frames import Frame, decode_binary_frame, decode_binary_frames, encode_binary_frame, frame_from_json
from .models import (
    ActionInfo,
    ActionSpace,
    Character,
    ClipCatalog,
    Effector,
    HandReport,
    HandTask,
    Joint,
    LocomotionInfo,
    Skeleton,
    SpliceReport,
    SpliceRequest,
    StartPose,
)
from .retry import RetryPolicy
from .stream import AsyncSpliceStream, SpliceStream, TargetUpdate

__all__ = [
    "ActionInfo",
    "ActionSpace",
    "ApiError",
    "AsyncSpliceClient",
    "AsyncSpliceStream",
    "AuthError",
    "Character",
    "ClipCatalog",
    "ConnectionLostError",
    "Effector",
    "Frame",
    "HandReport",
    "HandTask",
    "InvalidInputError",
    "InvalidRequestError",
    "Joint",
    "LocomotionInfo",
    "NotFoundError",
    "PayloadTooLargeError",
    "PosePlayer",
    "RateLimitedError",
    "RequestTimeoutError",
    "RetryPolicy",
    "ServerError",
    "Skeleton",
    "SpliceClient",
    "SpliceClientError",
    "SpliceReport",
    "SpliceRequest",
    "SpliceStream",
    "StartPose",
    "StreamBusyError",
    "StreamError",
    "StreamProtocolError",
    "StreamRejectedError",
    "TargetUpdate",
    "TransportError",
    "UnavailableError",
    "UnreachableTargetError",
    "decode_binary_frame",
    "decode_binary_frames",
    "encode_binary_frame",
    "frame_from_json",
]


def __getattr__(name: str):
    # numpy-dependent parts load on first use, so the REST client works without numpy.
    if name == "PosePlayer":
        from .player import PosePlayer

        return PosePlayer
    raise AttributeError(name)
