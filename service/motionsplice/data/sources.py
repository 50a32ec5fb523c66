"""Where a database comes from: the one dispatch the CLI and the server use."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from motionsplice.data.database import MotionDatabase

BUILTIN = "builtin"


def _is_zip(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(4) == b"PK\x03\x04"
    except OSError:
        return False


def load_database(source: str | os.PathLike | None = None, root: str | os.PathLike | None = None) -> MotionDatabase:
    """The database a source names.

    None or "builtin": the built-in, generated database; a path ending in .npz (or any file that
    is a zip archive): an archive written by `motionsplice bake` (`archive.save_database`); any
    other path: a TOML manifest,
    whose clip paths are relative to root when given (`manifest.load_manifest`).
    """
    return load_database_and_extras(source, root)[0]


def load_database_and_extras(
    source: str | os.PathLike | None = None,
    root: str | os.PathLike | None = None,
    extra_types: Iterable[type] | None = None,
) -> tuple[MotionDatabase, dict[str, object]]:
    """`load_database`, and what an archive holds beside the database, decoded with extra_types
    (`archive.load_archive`; {} for other sources, or when extra_types is None)."""
    if source is None or str(source) == BUILTIN:
        from motionsplice.data.builtin import database as builtin  # lazy: generating motion is the slow part

        return builtin.build_builtin_database(), {}
    path = Path(source)
    if path.suffix.lower() == ".npz" or _is_zip(path):  # a baked archive by any name
        from motionsplice.data.archive import load_archive

        return load_archive(path, extra_types)
    from motionsplice.data.manifest import load_manifest

    return load_manifest(path, root=root), {}
