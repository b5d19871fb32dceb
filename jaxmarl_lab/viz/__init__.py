"""Figures for papers: matplotlib with the Agg backend, nothing shown on screen."""
