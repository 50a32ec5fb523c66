"""The paper's method, one module per stage, composed by `splicer`.

spatial_alignment (Sec. 3.2), time_alignment (3.3), layered_interpolation (3.4),
pseudo_blending (3.5), action_space (4.1), splice_on_action (4.2), retargeting (5.1);
`request` holds the request schema and its limits. Imports the core and the data types.
"""
