"""How much of a flow planner's extended comfort (EC) comes from its starting noise.

EC compares a scene's plan with the plan of the previous scene of its log (0.5 s earlier). The plan
stage draws each scene's starting noise z0 afresh, keyed by (sample seed, scene index)
(``RectifiedFlow.plan_noise``), so two consecutive plans differ by their noise as well as by their
inputs. This plans a split three ways with the same trained planner and the same Euler sampler:

- ``scene``: z0 keyed by (sample seed, scene index), the plan stage's way (the paper's);
- ``log``: z0 keyed by (sample seed, log index): the consecutive scenes of a log share their noise;
- ``zero``: z0 = 0, the same (deterministic) start for every scene;

and measures the spread of the plans over sample seeds (:func:`seed_spread`). ``task`` is a trained
``walt.tasks.planner.PlannerTask`` (``load_from_checkpoint``); only its ``flow``, ``net``, ``target``,
``condition`` and ``device`` are used, and nothing here changes them.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from walt.experiments import PLAN_NOISE

MODES = PLAN_NOISE  # the plan stage's plan.noise settings: scene, log, zero


def start_noise(task, batch: Mapping, mode: str, sample_seed: int) -> torch.Tensor:
    """The starting noise of ``batch``'s plans in one of :data:`MODES` (``RectifiedFlow.plan_noise``,
    as ``plan.noise=<mode>`` draws it), on the task's device."""
    if mode not in MODES:
        raise ValueError(f"unknown noise mode {mode!r}; expected one of {MODES}")
    index = batch["log_idx"] if mode == "log" else batch["scene_idx"]
    return task.flow.plan_noise(sample_seed, index, tuple(task.target.shape), mode).to(task.device)


@torch.no_grad()
def plan_from_noise(task, batch: Mapping, z0: torch.Tensor, steps: int | None = None) -> torch.Tensor:
    """Plans (B, 8, 3) from starting noise z0: the flow's Euler sampler on the task's network and
    condition, decoded by its target (``PlannerTask.plan`` with z0 given)."""
    cond = task.condition(batch)
    z = task.flow.sample(lambda z, t: task.net(z, t, cond=cond), z0, steps)
    return task.target.decode(z)


@torch.no_grad()
def plan_split(
    task,
    dataset,
    mode: str,
    sample_seed: int = 0,
    batch_size: int = 256,
    steps: int | None = None,
    progress: bool = False,
) -> dict[str, np.ndarray]:
    """``{scene token: (8, 3) float32}`` for every scene of a ``SceneDataset`` with the noise of ``mode``
    (``"scene"`` gives the plan stage's plans for ``sample_seed``)."""
    if mode not in MODES:
        raise ValueError(f"unknown noise mode {mode!r}; expected one of {MODES}")
    task.eval()
    out: dict[str, np.ndarray] = {}
    starts = range(0, len(dataset), batch_size)
    for start in tqdm(starts, desc=f"planning ({mode} noise, seed {sample_seed})", disable=not progress):
        batch = dataset.__getitems__(list(range(start, min(start + batch_size, len(dataset)))))
        batch = {k: v.to(task.device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        plans = plan_from_noise(task, batch, start_noise(task, batch, mode, sample_seed), steps)
        for token, poses in zip(batch["scene_token"], plans.float().cpu().numpy(), strict=True):
            out[token] = poses
    return out


def seed_spread(plans: np.ndarray) -> dict[str, float]:
    """The spread over sample seeds of plans (S seeds, N scenes, P, 3): per scene and waypoint the
    standard deviation of the xy position over the seeds, sqrt(var x + var y) with ddof = 1 (the RMS
    distance to the scene's mean plan, in metres); ``waypoints``: its mean over the waypoints and the
    scenes, ``final``: over the scenes at the final waypoint."""
    plans = np.asarray(plans, dtype=np.float64)
    if plans.ndim != 4 or plans.shape[0] < 2:
        raise ValueError(f"need plans (S >= 2 seeds, N, P, 3); got {plans.shape}")
    std = np.sqrt(plans[..., :2].var(axis=0, ddof=1).sum(-1))  # (N, P)
    return {"waypoints": float(std.mean()), "final": float(std[:, -1].mean())}


def open_loop(plans: Mapping[str, np.ndarray], tokens: Iterable[str], targets: np.ndarray) -> dict[str, float]:
    """ADE / FDE (m) of ``plans`` against targets (N, P, 3) in the order of ``tokens``."""
    pred = np.stack([plans[t] for t in tokens]).astype(np.float64)
    dist = np.linalg.norm(pred[..., :2] - np.asarray(targets, dtype=np.float64)[..., :2], axis=-1)
    return {"ade": float(dist.mean()), "fde": float(dist[:, -1].mean())}


def decompose(
    task,
    dataset,
    paths: Mapping[str, Path],
    references: Mapping[str, np.ndarray],
    *,
    seeds: Iterable[int] = range(8),
    modes: Iterable[str] = MODES,
    score_seeds: int | None = None,
    batch_size: int = 256,
    workers: int = 1,
    human_filter: bool = True,
    progress: bool = False,
) -> dict[str, dict]:
    """Plan ``dataset`` with every noise mode (``scene`` and ``log`` for each of ``seeds``, ``zero`` once)
    and score the plans on the eval stage's scorer (``paths`` / ``references`` of the same split).

    Returns ``{mode: {"scores": [summary per scored seed], "seeds": [...], "open_loop": [...],
    "spread": seed_spread or None}}``; ``score_seeds`` limits the scored seeds to the first ones (all
    seeds are planned for the spread).
    """
    from walt.analysis.ceiling import score_plans

    seeds = [int(s) for s in seeds]
    modes = list(modes)
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        raise ValueError(f"unknown noise mode(s) {unknown}; expected {MODES}")
    tokens = [str(t) for t in dataset.index.tokens]
    targets = dataset.index.arrays["trajectory"]
    missing, unplanned = sorted(set(tokens) - set(paths)), sorted(set(paths) - set(tokens))
    if missing or unplanned:
        raise ValueError(
            f"the planned split and the scored scenes differ: {len(missing)} planned scene(s) without a metric "
            f"cache (e.g. {missing[:3]}), {len(unplanned)} scored scene(s) not planned (e.g. {unplanned[:3]})"
        )
    n_scored = len(seeds) if score_seeds is None else int(score_seeds)
    out: dict[str, dict] = {}
    for mode in modes:
        mode_seeds = seeds[:1] if mode == "zero" else seeds
        record: dict = {"seeds": [], "scores": [], "open_loop": [], "spread": None}
        stacked = []
        for k, seed in enumerate(mode_seeds):
            plans = plan_split(task, dataset, mode, seed, batch_size, progress=progress)
            stacked.append(np.stack([plans[t] for t in tokens]))
            if k < n_scored:
                _, summary = score_plans(
                    paths, plans, references, human_filter=human_filter, workers=workers, progress=progress
                )
                record["seeds"].append(seed)
                record["scores"].append(summary)
                record["open_loop"].append(open_loop(plans, tokens, targets))
        if len(stacked) > 1:
            record["spread"] = seed_spread(np.stack(stacked))
        out[mode] = record
    return out
