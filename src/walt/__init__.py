"""WALT: World-Model-Aligned Latent Trajectories for NAVSIM planning."""

__version__ = "0.1.0"
