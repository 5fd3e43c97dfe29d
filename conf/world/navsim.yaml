# Real NAVSIM / OpenScene logs: nothing to generate; data=navsim reads them in place.
kind: navsim
seed: 0
