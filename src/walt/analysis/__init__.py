"""Representation analysis, correspondence maps, FLOPs and plots."""
