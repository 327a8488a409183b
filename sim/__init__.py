"""The pybullet world standing in for the O7, the wrist and the cameras, with ground truth."""
