"""Tabular learners over discrete observations (state indices) and discrete actions."""
