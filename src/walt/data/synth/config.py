"""The embedded world's parameters, checked before any work."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field

from walt.data.synth.scenarios import TEMPLATES

GENERATOR_VERSION = 3  # bump whenever the generator's output changes for the same config: it keys the store
# (3: every frame lists navsim's eight cameras, which navsim's SceneLoader reads even without sensors;
# the metric-cache metadata lists paths relative to the split's cache folder, not the build folder's)
SPLITS = ("train", "val", "test")
SCORED_SPLITS = ("val", "test")


@dataclass(frozen=True)
class WorldConfig:
    """What determines the generated world (``workers``/``progress``/``preview`` do not)."""

    seed: int = 0
    logs: dict[str, int] = field(default_factory=lambda: {"train": 2000, "val": 200, "test": 400})
    scenes_per_log: dict[str, int] = field(default_factory=lambda: {"train": 6, "val": 5, "test": 5})
    templates: dict[str, float] = field(default_factory=lambda: {name: 1.0 for name in TEMPLATES})
    workers: int = 2
    progress: bool = True
    preview: int = 0

    def __post_init__(self) -> None:
        for name, mapping, least in (("logs", self.logs, 0), ("scenes_per_log", self.scenes_per_log, 1)):
            if set(mapping) != set(SPLITS):
                raise ValueError(f"world.{name} must give {', '.join(SPLITS)} (got {sorted(mapping)})")
            for split, value in mapping.items():
                if not isinstance(value, int) or value < least:
                    raise ValueError(f"world.{name}.{split} must be an integer >= {least}, got {value!r}")
        unknown = set(self.templates) - set(TEMPLATES)
        if unknown:
            raise ValueError(f"unknown world template(s) {sorted(unknown)}; known: {', '.join(TEMPLATES)}")
        if any(w < 0 for w in self.templates.values()) or sum(self.templates.values()) <= 0:
            raise ValueError("world.templates weights must be >= 0 with a positive sum")
        if self.logs["train"] == 0:
            raise ValueError("world.logs.train must be at least 1")
        if self.workers < 0 or self.preview < 0:
            raise ValueError("world.workers and world.preview must be >= 0")

    @classmethod
    def from_dict(cls, cfg: Mapping) -> WorldConfig:
        cfg = dict(cfg)
        if cfg.pop("kind", "embedded") != "embedded":
            raise ValueError("WorldConfig describes the embedded world (world.kind=embedded)")
        known = set(cls.__dataclass_fields__)
        extra = set(cfg) - known
        if extra:
            raise ValueError(f"unknown world option(s) {sorted(extra)}")
        for key in ("logs", "scenes_per_log", "templates"):
            if key in cfg:
                cfg[key] = dict(cfg[key])
        return cls(**cfg)

    def key(self) -> dict:
        """The part of the config the world's content depends on (the stage-store key)."""
        d = asdict(self)
        for k in ("workers", "progress", "preview"):
            d.pop(k)
        d["templates"] = {k: v for k, v in sorted(self.templates.items()) if v > 0}
        d["generator_version"] = GENERATOR_VERSION
        return d
