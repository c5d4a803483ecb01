"""Shared MuJoCo scene assets: the synthetic corpus and the robot evaluation use the same objects."""
