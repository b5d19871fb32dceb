"""Experiments built from envs and learners: evaluation, paper reproductions, benchmarks."""
