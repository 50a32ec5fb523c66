"""Save and load a whole MotionDatabase as one compressed .npz (no pickle).

Used to bake the built-in database into the container image at build time, so replicas
start by reading arrays instead of generating motion. The layout is generic over the
database's dataclasses: a JSON tree names each object's type and fields, so adding a field
needs no format change.

Format 2 (what `save_database` writes) is laid out for start-up time: an object shared in
memory (the one Skeleton of every clip) is stored once and shared again when loaded, and the
arrays are packed into one flat buffer per dtype, each loaded array a view into it. Format 1
(every array its own .npz member, every clip its own copy of the skeleton: 4,400 members and
1.2 s to read for the built-in database, against 0.1 s) is still read.

Beside the database an archive may hold named extras (what the splicer precomputes from it, so
a server does not redo that work at start-up), made of the caller's types: dataclasses, or
classes with `archive_fields()` and `from_archive_fields(**fields)`. They share the database's
objects (a stack's skeleton is the database's), and reading the database alone skips them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from motionsplice.core import body_partition, clip, footsteps, skeleton
from motionsplice.data import database
from motionsplice.errors import ManifestError

log = logging.getLogger(__name__)

FORMAT = "motionsplice-database/2"
_READABLE = ("motionsplice-database/1", FORMAT)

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


def _fields(value) -> dict:
    if hasattr(value, "archive_fields"):
        return value.archive_fields()
    return {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}


def _encode(value, arrays: list[np.ndarray], seen: dict[int, tuple], types: Mapping[str, type] = _TYPES):
    if type(value).__name__ in types and types[type(value).__name__] is type(value):
        if id(value) in seen:  # shared in memory: stored once, shared again on load
            return {"__ref__": seen[id(value)][0]}
        # numbered in pre-order, as `_decode` numbers them; held, so no other object takes its id
        seen[id(value)] = (len(seen), value)
        fields = {k: _encode(v, arrays, seen, types) for k, v in _fields(value).items()}
        return {"__type__": type(value).__name__, "fields": fields}
    if isinstance(value, np.ndarray):
        arrays.append(value)
        return {"__array__": len(arrays) - 1}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        # Keys may be ints (end sites): keep their type.
        return {
            "__dict__": [[_encode(k, arrays, seen, types), _encode(v, arrays, seen, types)] for k, v in value.items()]
        }
    if isinstance(value, tuple):
        return {"__tuple__": [_encode(v, arrays, seen, types) for v in value]}
    if isinstance(value, list):
        return [_encode(v, arrays, seen, types) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"cannot archive a {type(value).__name__}")


def _decode(node, arrays, objects: list, types: Mapping[str, type] = _TYPES):
    if isinstance(node, list):
        return [_decode(v, arrays, objects, types) for v in node]
    if not isinstance(node, dict):
        return node
    if "__array__" in node:
        return arrays[node["__array__"]]
    if "__ref__" in node:
        return objects[node["__ref__"]]
    if "__tuple__" in node:
        return tuple(_decode(v, arrays, objects, types) for v in node["__tuple__"])
    if "__dict__" in node:
        return {_decode(k, arrays, objects, types): _decode(v, arrays, objects, types) for k, v in node["__dict__"]}
    cls = types.get(node.get("__type__", ""))
    if cls is None:
        raise ManifestError(f"unknown object type {node.get('__type__')!r} in database archive")
    slot = len(objects)
    objects.append(None)
    if hasattr(cls, "from_archive_fields"):
        objects[slot] = cls.from_archive_fields(
            **{k: _decode(v, arrays, objects, types) for k, v in node["fields"].items()}
        )
        return objects[slot]
    known = {f.name for f in dataclasses.fields(cls)}
    # every field is decoded, the unknown ones too (then dropped): the objects inside them take their
    # numbers, so later references still point at the right objects
    decoded = {k: _decode(v, arrays, objects, types) for k, v in node["fields"].items()}
    objects[slot] = cls(**{k: v for k, v in decoded.items() if k in known})
    return objects[slot]


def _types(extra_types: Iterable[type]) -> dict[str, type]:
    return {**_TYPES, **{cls.__name__: cls for cls in extra_types}}


def _pack(arrays: list[np.ndarray]) -> tuple[dict[str, np.ndarray], list[list]]:
    """({dtype name: one flat buffer}, per array [dtype name, start, shape]) for `_unpack`."""
    buffers: dict[str, list[np.ndarray]] = {}
    sizes: dict[str, int] = {}
    table = []
    for a in arrays:
        start = sizes.get(a.dtype.str, 0)
        buffers.setdefault(a.dtype.str, []).append(np.ascontiguousarray(a).reshape(-1))
        sizes[a.dtype.str] = start + a.size
        table.append([a.dtype.str, start, list(a.shape)])
    return {k: np.concatenate(v) for k, v in buffers.items()}, table


def _unpack(buffers: dict[str, np.ndarray], table: list[list]) -> list[np.ndarray]:
    out = []
    for dtype, start, shape in table:
        flat = buffers[dtype]
        out.append(flat[start : start + int(np.prod(shape, dtype=np.int64))].reshape(shape))
    return out


def database_digest(db: database.MotionDatabase) -> str:
    """sha256 of everything a database holds (its archive tree and every array's bytes): what
    tells work computed from one database from another's."""
    arrays: list[np.ndarray] = []
    tree = _encode(db, arrays, {})
    digest = hashlib.sha256(json.dumps(tree, sort_keys=True).encode())
    for a in arrays:
        digest.update(f"{a.dtype.str}{a.shape}".encode())
        digest.update(np.ascontiguousarray(a).data)
    return digest.hexdigest()


def save_database(
    db: database.MotionDatabase,
    path: str | os.PathLike,
    extras: Mapping[str, object] | None = None,
    extra_types: Iterable[type] = (),
) -> None:
    """Write db (and named extras made of extra_types, see the module doc) to path."""
    arrays: list[np.ndarray] = []
    seen: dict[int, tuple] = {}
    types = _types(extra_types)
    tree = _encode(db, arrays, seen, types)  # first: the extras refer to its objects, numbered after it
    # each extra numbered on its own after the database's objects: one left out on load (made by other
    # code) does not shift the others' references
    extra_trees = {name: _encode(value, arrays, dict(seen), types) for name, value in (extras or {}).items()}
    buffers, table = _pack(arrays)
    names = {dtype: f"buffer{i}" for i, dtype in enumerate(buffers)}
    header = json.dumps(
        {
            "format": FORMAT,
            "database": tree,
            "extras": extra_trees,
            "arrays": [[names[d], start, shape] for d, start, shape in table],
        }
    ).encode()
    with open(path, "wb") as f:
        np.savez_compressed(
            f, header=np.frombuffer(header, dtype=np.uint8), **{names[d]: b for d, b in buffers.items()}
        )


def load_archive(
    path: str | os.PathLike, extra_types: Iterable[type] | None = None
) -> tuple[database.MotionDatabase, dict[str, object]]:
    """(the database, its extras) of an archive; extra_types=None skips the extras ({})."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(data["header"].tobytes())
            if header.get("format") not in _READABLE:
                raise ManifestError(f"{path}: not a {FORMAT} archive")
            if "arrays" in header:
                table = header["arrays"]
                arrays = _unpack({name: data[name] for name in {row[0] for row in table}}, table)
            else:  # format 1: member a{i} is array i
                arrays = [data[f"a{i}"] for i in range(len(data.files) - 1)]
    except (OSError, ValueError, KeyError) as e:
        raise ManifestError(f"{path}: cannot read database archive: {e}") from None
    objects: list = []
    try:
        db = _decode(header["database"], arrays, objects)
    except (TypeError, KeyError, IndexError, ValueError) as e:
        raise ManifestError(f"{path}: cannot read database archive: {type(e).__name__}: {e}") from None
    if not isinstance(db, database.MotionDatabase):
        raise ManifestError(f"{path}: archive does not hold a motion database")
    extras: dict[str, object] = {}
    if extra_types is not None:
        types = _types(extra_types)
        for name, tree in header.get("extras", {}).items():
            try:
                extras[name] = _decode(tree, arrays, list(objects), types)
            except (ManifestError, TypeError, KeyError, IndexError, ValueError) as e:
                # an extra is optional (a cache of work): one made by other code is left out, not fatal
                log.warning("archive extra left out", extra={"archive": str(path), "extra": name, "error": str(e)})
    return db, extras


def load_database_archive(path: str | os.PathLike) -> database.MotionDatabase:
    return load_archive(path)[0]
