"""The built-in motion database, generated procedurally and deterministically (no capture shipped)."""

from motionsplice.data.builtin.database import action_targets, build_builtin_database

__all__ = ["action_targets", "build_builtin_database"]
