"""LightningModules, one per training task; thin wrappers around walt.models."""
