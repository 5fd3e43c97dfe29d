"""``results.json`` of a run: scores, open-loop errors, FLOPs, stage times and hashes, config, versions.

``collect`` writes it (schema: ``docs/results.md``); ``read_results`` is how ``walt-report`` and
``walt-analyze`` read it back, with the stage entries it names resolved through the store.
"""

from __future__ import annotations

import gzip
import json
import shutil
from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as package_version
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from walt.stages.store import StageEntry, StageStore

SCHEMA = 1  # results.json's "schema"; bump when a key changes meaning
ARCHIVED_SCENES = "scenes.csv.gz"  # beside an archived results.json: its eval entry's scenes.csv
PACKAGES = ("walt", "torch", "lightning", "hydra-core", "omegaconf", "torchmetrics", "numpy", "scipy", "shapely")


def _versions() -> dict[str, str]:
    out = {}
    for p in PACKAGES:
        try:
            out[p] = package_version(p)
        except PackageNotFoundError:
            out[p] = "not installed"
    return out


def planner_flops(planner_path: StageEntry, tokenizer: dict | None = None) -> dict[str, float] | None:
    """FLOPs per sample and denoising step of the run's planner shape, raw vs. latent (meta device);
    the latent side uses the planner's tokenizer, else ``tokenizer`` (the run's Stage 1 config)."""
    import torch

    from walt.analysis.flops import head_flops
    from walt.models.tokenizer import tokenizer_config

    ckpt = planner_path.checkpoint
    if not ckpt.is_file():
        return None
    hp = torch.load(ckpt, map_location="cpu", weights_only=False)["hyper_parameters"]
    model = dict(hp["model"])
    grid = model.get("cond_grid")
    tokens = int(grid[0] * grid[1]) if grid else int(model.get("cond_tokens", 1))
    tok = tokenizer_config(hp.get("tokenizer") or tokenizer or {})
    f = head_flops(model, tokens, int(model["cond_channels"]), tuple(grid) if grid else None, tok)
    steps = int((hp.get("flow") or {}).get("steps", 10))
    raw_plan, latent_plan = f.rollout(steps)
    return {
        "raw_step": f.raw_step,
        "latent_step": f.latent_step,
        "decoder": f.decoder,
        "latent_step_with_decoder": f.latent_step_with_decoder,
        "reduction": f.reduction,
        "sampling_steps": steps,
        "raw_plan": raw_plan,
        "latent_plan": latent_plan,
    }


def collect(cfg: DictConfig, results: dict[str, dict], seconds: dict[str, float]) -> dict[str, Any]:
    """What a run produced, from the stages' results (a stage that did not run leaves its part out)."""
    name = OmegaConf.select(cfg, "experiment_name")
    out: dict[str, Any] = {
        "schema": SCHEMA,
        "experiment": name,
        "seeds": {"seed": int(cfg.seed), "world": int(cfg.world.seed), "world_model": int(cfg.world_model.seed)},
        "stage_seconds": seconds,
        "stage_hashes": {s: r["hash"] for s, r in results.items() if isinstance(r, dict) and "hash" in r},
    }
    planner = results.get("planner")
    if planner and "hash" in planner:
        entry = StageStore(cfg.paths.store).existing("planner", planner["hash"])
        metrics = entry.metrics()
        out["open_loop"] = {"val": metrics.get("val", {})}
        out["planner"] = {
            k: metrics[k] for k in ("target", "repa", "blind", "parameters", "condition_tokens") if k in metrics
        }
        from walt.utils.config import plain

        out["flops"] = planner_flops(entry, plain(cfg.tokenizer.model))
    plan = results.get("plan")
    if plan and "hash" in plan:
        out["plans"] = {k: plan[k] for k in ("split", "scenes", "plans", "submission", "open_loop")}
    evaluation = results.get("eval")
    if plan and not evaluation:  # planned, not scored here (real logs: navsim's scorer replays the plans)
        out["pdms"] = out["epdms"] = None
    if evaluation:
        agent = name if name in evaluation else next(iter(evaluation))
        scores = evaluation[agent]
        out["pdms"] = {k[3:]: v for k, v in scores.items() if k.startswith("v1_")}
        out["epdms"] = {k[3:]: v for k, v in scores.items() if k.startswith("v2_")}
        summary = StageStore(cfg.paths.store).existing("eval", scores["hash"]).summary()
        out["eval"] = {k: summary[k] for k in ("split", "scenes", "semantics", "token_list_hash", "human_filter")}
        out["stage_hashes"] |= {"eval": scores["hash"]}
        out["baselines"] = {
            b: {
                "pdms": {k[3:]: v for k, v in s.items() if k.startswith("v1_")},
                "epdms": {k[3:]: v for k, v in s.items() if k.startswith("v2_")},
            }
            for b, s in evaluation.items()
            if b != agent
        }
    from walt.stages.checkpoint import checkpoint_record

    out["checkpoint"] = checkpoint_record(cfg)  # ckpt_path: the file, its sha256, what the run did with it
    out["config"] = OmegaConf.to_container(cfg, resolve=True)
    out["packages"] = _versions()
    return out


class RunResult(dict):
    """One run's ``results.json`` (a dict), with the stage entries it names resolved in its store."""

    def __init__(self, data: dict, path: Path):
        if data.get("schema") != SCHEMA:
            raise ValueError(
                f"{path}: results.json schema {data.get('schema')!r}, this walt reads schema {SCHEMA} "
                "(rerun the experiment to rewrite it)"
            )
        super().__init__(data)
        self.path = path

    @property
    def experiment(self) -> str | None:
        return self.get("experiment")

    @property
    def seed(self) -> int:
        return int(self["seeds"]["seed"])

    @property
    def store(self) -> StageStore:
        return StageStore(self["config"]["paths"]["store"])

    def has(self, stage: str) -> bool:
        return stage in self["stage_hashes"]

    def entry(self, stage: str) -> StageEntry:
        """The complete store entry of ``stage`` this run used (an error names what is missing)."""
        if not self.has(stage):
            raise KeyError(f"{self.path}: the run has no {stage} stage (stages: {', '.join(self['stage_hashes'])})")
        return self.store.existing(stage, self["stage_hashes"][stage])

    @property
    def scenes(self) -> Path:
        """The run's per-scene scores: ``scenes.csv.gz`` beside an archived ``results.json``, else its
        eval entry's ``scenes.csv`` in the store."""
        archived = self.path.parent / ARCHIVED_SCENES
        return archived if archived.is_file() else self.entry("eval").scenes

    def scene_rows(self) -> dict[str, dict[str, str]]:
        """``scenes`` as ``{scene token: row}`` (every column a string; an empty one has no value)."""
        import csv

        path = self.scenes
        with gzip.open(path, "rt", newline="") if path.suffix == ".gz" else open(path, newline="") as f:
            return {row["token"]: row for row in csv.DictReader(f)}

    def archive(self, dest: str | Path) -> Path:
        """Copy what ``walt-report`` reads of this run to ``dest/<experiment>/seed<seed>/``: its
        ``results.json`` and its per-scene scores as ``scenes.csv.gz``, so a sweep's scores outlive
        its store (commit them, share them, report them beside new sweeps). Returns that folder.

        A run whose stage hashes are those already archived there reused that run's entries: the same
        scores, but stage seconds near zero. The archived record, which holds what building them cost,
        is kept; a run of other entries replaces it."""
        from walt.utils.io import atomic_open, atomic_write_json

        out = Path(dest) / str(self.experiment) / f"seed{self.seed}"
        kept = out / "results.json"
        if kept.is_file() and json.loads(kept.read_text()).get("stage_hashes") == self.get("stage_hashes"):
            return out
        out.mkdir(parents=True, exist_ok=True)
        source = self.scenes
        with atomic_open(out / ARCHIVED_SCENES, "wb") as raw:
            if source.suffix == ".gz":
                with open(source, "rb") as f:
                    shutil.copyfileobj(f, raw)
            else:  # mtime 0: the same scores give the same bytes
                with open(source, "rb") as f, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as z:
                    shutil.copyfileobj(f, z)
        atomic_write_json(out / "results.json", dict(self))
        return out

    @property
    def scored(self) -> bool:
        """Scored with both PDM score versions (eval.version=both)."""
        return (self.get("pdms") or {}).get("pdms") is not None and (self.get("epdms") or {}).get("epdms") is not None


def read_results(root: str | Path) -> list[RunResult]:
    """Every ``results.json`` below ``root`` (a run folder or a sweep), in path order."""
    paths = sorted(Path(root).rglob("results.json"))
    if not paths:
        raise FileNotFoundError(f"{root}: no results.json below it; run walt-train experiment=... first")
    return [RunResult(json.loads(p.read_text()), p) for p in paths]
