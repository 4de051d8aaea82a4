"""Inputs: drive logs (CSV, Parquet, ROS 2 bags), human walking trajectories (C3D, BVH, TRC, CSV)
and the gait generator.
"""
