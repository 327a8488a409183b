"""Evaluation against the simulator's ground truth: metrics, trials, the paper's tables."""
