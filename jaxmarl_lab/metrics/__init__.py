"""Metrics computed from training records: convergence measures and statistics."""
