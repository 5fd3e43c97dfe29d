"""NAVSIM PDM score (PDMS v1, EPDMS v2), open-loop metrics and their torchmetrics wrappers."""
