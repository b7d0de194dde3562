"""Accuracy evaluation against ground truth (the paper's Sec. 5): metrics, baselines, report."""
