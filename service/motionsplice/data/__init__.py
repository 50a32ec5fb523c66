"""Motion databases: their types, TOML manifests, .npz archives and the built-in generator.

Imports only the motion core (and `motionsplice.errors`).
"""
