"""Save and load a whole MotionDatabase as one compressed .npz (no pickle).

Used to bake the built-in database into the container image at build time, so replicas
start by reading arrays instead of generating motion. The layout is generic over the
database's dataclasses: a JSON tree names each object's type and fields, and every numpy
array lives in the archive under a numbered key, so adding a field needs no format change.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from motionsplice.core import body_partition, clip, footsteps, skeleton
from motionsplice.data import database
from motionsplice.errors import ManifestError

FORMAT = "motionsplice-database/1"

_TYPES = {
    cls.__name__: cls
    for cls in (
        skeleton.Skeleton,
        clip.Clip,
        footsteps.FootContacts,
        body_partition.BodyPartition,
        database.Locomotion,
        database.ActionExample,
        database.Action,
        database.TwoHandedSample,
        database.MotionDatabase,
    )
}


def _encode(value, arrays: list[np.ndarray]):
    if dataclasses.is_dataclass(value) and type(value).__name__ in _TYPES:
        fields = {f.name: _encode(getattr(value, f.name), arrays) for f in dataclasses.fields(value)}
        return {"__type__": type(value).__name__, "fields": fields}
    if isinstance(value, np.ndarray):
        arrays.append(value)
        return {"__array__": len(arrays) - 1}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        # Keys may be ints (end sites): keep their type.
        return {"__dict__": [[_encode(k, arrays), _encode(v, arrays)] for k, v in value.items()]}
    if isinstance(value, tuple):
        return {"__tuple__": [_encode(v, arrays) for v in value]}
    if isinstance(value, list):
        return [_encode(v, arrays) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"cannot archive a {type(value).__name__}")


def _decode(node, arrays):
    if isinstance(node, list):
        return [_decode(v, arrays) for v in node]
    if not isinstance(node, dict):
        return node
    if "__array__" in node:
        return arrays[f"a{node['__array__']}"]
    if "__tuple__" in node:
        return tuple(_decode(v, arrays) for v in node["__tuple__"])
    if "__dict__" in node:
        return {_decode(k, arrays): _decode(v, arrays) for k, v in node["__dict__"]}
    cls = _TYPES.get(node.get("__type__", ""))
    if cls is None:
        raise ManifestError(f"unknown object type {node.get('__type__')!r} in database archive")
    known = {f.name for f in dataclasses.fields(cls)}
    kwargs = {k: _decode(v, arrays) for k, v in node["fields"].items() if k in known}
    return cls(**kwargs)


def save_database(db: database.MotionDatabase, path: str | os.PathLike) -> None:
    arrays: list[np.ndarray] = []
    tree = _encode(db, arrays)
    header = json.dumps({"format": FORMAT, "database": tree}).encode()
    with open(path, "wb") as f:
        np.savez_compressed(
            f, header=np.frombuffer(header, dtype=np.uint8), **{f"a{i}": a for i, a in enumerate(arrays)}
        )


def load_database_archive(path: str | os.PathLike) -> database.MotionDatabase:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(data["header"].tobytes())
            if header.get("format") != FORMAT:
                raise ManifestError(f"{path}: not a {FORMAT} archive")
            arrays = {k: data[k] for k in data.files if k != "header"}
    except (OSError, ValueError, KeyError) as e:
        raise ManifestError(f"{path}: cannot read database archive: {e}") from None
    db = _decode(header["database"], arrays)
    if not isinstance(db, database.MotionDatabase):
        raise ManifestError(f"{path}: archive does not hold a motion database")
    return db
