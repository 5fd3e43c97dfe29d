"""Small helpers shared by every part of walt: atomic file writes, hashing, keyed randomness."""
