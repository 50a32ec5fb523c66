"""One exception family for the whole library; the service maps each to an HTTP/websocket code."""

from __future__ import annotations


class MotionspliceError(Exception):
    """Base of every error the library raises on purpose."""

    code = "motionsplice_error"

    def __reduce__(self):
        # Errors cross process boundaries (the service computes in worker processes); subclasses'
        # own __init__ signatures would not survive pickle's default of calling cls(*args).
        return _rebuilt, (type(self), self.args, self.__dict__)


def _rebuilt(cls: type[MotionspliceError], args: tuple, state: dict) -> MotionspliceError:
    error = cls.__new__(cls)
    error.args = args
    error.__dict__.update(state)
    return error


class MotionDataError(MotionspliceError, ValueError):
    """Arrays that do not make a valid skeleton or clip (shapes, hierarchy order, fps)."""

    code = "motion_data_invalid"


class BVHError(MotionspliceError):
    """A BVH file that cannot be read. The message names the line and what was expected."""

    code = "bvh_invalid"

    def __init__(self, message: str, line: int | None = None, path: str | None = None):
        where = []
        if path:
            where.append(str(path))
        if line is not None:
            where.append(f"line {line}")
        super().__init__(f"{': '.join(where)}: {message}" if where else message)
        self.line = line
        self.path = path


class ManifestError(MotionspliceError):
    """A database manifest that is malformed or points at missing/invalid clips."""

    code = "manifest_invalid"


class RequestError(MotionspliceError):
    """A splice request the library cannot honour (unknown clip, bad hand, bad duration...).

    code: a finer code than the class's, for clients to switch on (e.g. "unknown_locomotion");
    details: JSON-ready facts that go with it (e.g. the valid choices, the limit).
    """

    code = "invalid_request"

    def __init__(self, message: str, *, code: str | None = None, details: dict | None = None):
        super().__init__(message)
        if code is not None:
            self.code = code
        self.details = details


class UnreachableTargetError(RequestError):
    """A target outside the hand's action space while the request asked for an error."""

    code = "target_unreachable"
    hint = '(send "on_unreachable": "clamp" to aim at it instead)'  # the API's way; the CLI says --clamp

    def __init__(self, hand: str, target, nearest, distance_m: float):
        super().__init__(
            f"{hand} target {list(map(float, target))} is outside the {hand} hand's action space; "
            f"nearest reachable point {list(map(float, nearest))} is {distance_m:.3f} m away {self.hint}",
            details={
                "hand": hand,
                "target": [float(v) for v in target],
                "nearest": [float(v) for v in nearest],
                "distance_m": float(distance_m),
            },
        )
        self.hand = hand
        self.target = target
        self.nearest = nearest
        self.distance_m = distance_m
