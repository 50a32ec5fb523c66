"""The motion core: skeletons, clips as arrays, quaternions, forward kinematics, BVH, footsteps, body partition.

Imports nothing from the rest of the package but `motionsplice.errors`.
"""
