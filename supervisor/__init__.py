"""The supervisor: ground truth, H_alpha over time, failure injection, run records."""
