"""Evaluation: Suite 1, Suite 2, statistics and the paper's tables."""
