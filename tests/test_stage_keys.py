"""Stage keys are complete by construction: every setting a training stage reads changes its hash, and
the settings in ``NOT_KEYED`` change how it runs, not what it makes."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from walt._conf import config_dir
from walt.experiments import EXPERIMENTS
from walt.stages import STAGES
from walt.stages.keys import NOT_KEYED, Reads, keyed, leaves
from walt.stages.store import StageStore
from walt.utils.config import ConfigError

from helpers import walt_train

TRAINING = ("world_model", "tokens", "tokenizer", "planner")
# leaves no other value of passes the start-up checks, with why: their hash is still checked with an invalid one
FIXED = {
    "data.seed": "follows seed (data.seed=${seed}); the start-up check refuses any other value",
    "world_model.kind": "external needs a store of its own (a different stage graph)",
    "data._target_": "the DataModule class; no other ships",
    "tokenizer.model._target_": "the tokenizer network; no other ships",
    "planner.model._target_": "the planner network; no other ships",
    "world_model.model._target_": "the world model network; no other ships",
    "tokenizer.model.num_poses": "the data's trajectories have 8 poses",
    "tokenizer.objective": "the objective's name, set by its file with its terms",
    "tokenizer.task": "the task that trains the objective, set by its file with its terms",
    "planner.objective": "the objective's name, set by its file",
    "planner.task": "the task class, set by the objective's file",
    "planner.target": "raw or latent, set by the experiment with its Stage 1",
    "tokenizer.terms.align._target_": "the term's class, set by the objective's file",
    "data.num_future_frames": "JEPA-Traj needs exactly 10 (repa's teacher, jepa's tokenizer)",
    "data.num_history_frames": "JEPA-Traj needs exactly 4 (repa's teacher, jepa's tokenizer)",
    "tokenizer.terms.jepa._target_": "the term's class, set by the objective's file",
}


def _compose(tmp_path, *overrides):
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        return compose("train", overrides=[f"paths.root={tmp_path}", "scale=tiny", *overrides])


def _entry(cfg, stage: str):
    from walt.stages.planner import planner_entry
    from walt.stages.tokenizer import tokenizer_entry
    from walt.stages.tokens import tokens_entry
    from walt.stages.world_model import world_model_entry

    build = {
        "world_model": world_model_entry,
        "tokens": tokens_entry,
        "tokenizer": tokenizer_entry,
        "planner": planner_entry,
    }[stage]
    return build(cfg.paths.store, cfg)


def _candidates(value):
    """Other values of a leaf, the likeliest valid first."""
    if isinstance(value, bool):
        return [not value]
    if isinstance(value, int):
        return [value + 1, value + 2, 2 * value, value - 1, 0, 1, 2, 4]
    if isinstance(value, float):
        return [2 * value, value / 2, value + 0.5, 0.5, 1.0]
    if value is None:
        return [1, 0.5, True, [1, 1], "mean", "x"]
    if isinstance(value, list):
        if value and isinstance(value[-1], int | float):
            return [[*value[:-1], other] for other in _candidates(value[-1])]
        return [[*value, 1], []]
    text = str(value)
    alternatives = {
        "paper": "normalized",
        "constant": "cosine",
        "cosine": "constant",
        "32-true": "bf16-mixed",
        "float16": "float32",
    }
    return [alternatives[text]] if text in alternatives else [f"{text}x"]


def _valid(cfg) -> bool:
    from walt.stages.preflight import check_values

    try:
        check_values(cfg)
    except ConfigError:
        return False
    return True


def _perturbed(cfg, leaf: str):
    """(cfg with ``leaf`` at another value, whether that value passes the start-up checks)."""
    value = OmegaConf.to_container(cfg, resolve=False)
    for part in leaf.split("."):
        value = value[part]
    if isinstance(value, str) and value.startswith("${"):  # an interpolation: other values of what it resolves to
        value = OmegaConf.select(cfg, leaf)
        value = OmegaConf.to_container(value) if OmegaConf.is_config(value) else value
    first = None
    for candidate in [c for c in _candidates(value) if c != value]:
        changed = copy.deepcopy(cfg)
        OmegaConf.update(changed, leaf, candidate, merge=False)
        if _valid(changed):
            return changed, True
        first = first if first is not None else changed
    return first, False


CASES = sorted(
    {(stage, experiment) for experiment in EXPERIMENTS for stage in TRAINING}
    - {("tokenizer", "raw"), ("tokenizer", "blind")},
)


@pytest.mark.parametrize(("stage", "experiment"), CASES, ids=[f"{s}-{e}" for s, e in CASES])
def test_every_leaf_a_training_stage_reads_changes_its_hash(tmp_path, stage, experiment):
    cfg = _compose(tmp_path, f"experiment={experiment}")
    reads = STAGES[stage].reads(cfg)
    base = _entry(cfg, stage).hash
    unchanged, fixed = [], []
    for leaf in leaves(cfg, reads):
        changed, valid = _perturbed(cfg, leaf)
        if not valid:
            fixed.append(leaf)
            assert leaf in FIXED, f"{leaf}: no other value passes the start-up checks; name it in FIXED, with why"
        try:
            hash_ = _entry(changed, stage).hash
        except Exception:  # an invalid value (an unimportable class) may not even make a key
            assert not valid, leaf
            continue
        if hash_ == base:
            unchanged.append(leaf)
    assert not unchanged, f"the {stage} key of {experiment} misses {unchanged}"
    assert len(leaves(cfg, reads)) > len(fixed)  # the test perturbed something


@pytest.mark.parametrize("experiment", ["walt", "repa"])
def test_not_keyed_leaves_leave_the_hash_alone(tmp_path, experiment):
    cfg = _compose(tmp_path, f"experiment={experiment}")
    for stage in ("world_model", "tokenizer", "planner"):
        base = _entry(cfg, stage)
        skipped = [leaf for leaf in _all_leaves(cfg, STAGES[stage].reads(cfg)) if leaf in NOT_KEYED]
        assert skipped, stage
        for leaf in skipped:
            changed, _ = _perturbed(cfg, leaf)
            assert _entry(changed, stage).hash == base.hash, leaf


def _all_leaves(cfg, reads: Reads) -> list[str]:
    return leaves(cfg, Reads(reads.paths)) + [p for p in NOT_KEYED if OmegaConf.select(cfg, p, default="-") != "-"]


def test_a_stage_without_tokens_does_not_key_on_them(tmp_path):
    """ae's Stage 1 reads no world-model tokens: the blind control's shuffling and the token store leave it;
    walt's L_WALT reads them, so both key it."""
    ae = lambda *o: _entry(_compose(tmp_path, "experiment=ae", *o), "tokenizer")  # noqa: E731
    walt = lambda *o: _entry(_compose(tmp_path, "experiment=walt", *o), "tokenizer")  # noqa: E731
    assert ae().hash == ae("data.shuffle_tokens=true").hash == ae("tokens.pool=mean").hash
    assert not ae().inputs
    assert walt().hash != walt("data.shuffle_tokens=true").hash != walt("tokens.pool=mean").hash
    assert set(walt().inputs) == {"tokens"}


def test_the_key_is_the_sections_as_composed(tmp_path):
    cfg = _compose(tmp_path, "experiment=jepa")
    key = keyed(cfg, STAGES["tokenizer"].reads(cfg))
    assert set(key) == {"seed", "tokenizer", "trainer", "callbacks", "data"}
    assert key["callbacks"] == {}  # the shipped callbacks only observe
    assert key["tokenizer"]["terms"]["jepa"]["predictor"] == {"hidden": 32, "depth": 1, "heads": 2}
    assert "compile" not in key["tokenizer"] and "num_workers" not in key["data"]
    assert key["trainer"] == {"precision": "32-true"}
    assert set(key["data"]["splits"]) == {"train", "val"}  # the test split is planned later
    assert StageStore(cfg.paths.store).entry("tokenizer", key).hash == _entry(cfg, "tokenizer").hash


@pytest.mark.slow
def test_not_keyed_settings_leave_the_trained_weights_identical(tiny_root):
    """Stage 1 of ae trained twice under one key, the second time with every NOT_KEYED setting it has
    changed (progress bars, loader settings, checkpoint interval, logging interval): the same weights.
    ``compile`` is not changed: compiled steps differ from eager ones in float rounding only."""
    root = tiny_root
    walt_train(root, "experiment=ae", "seed=11", "planner.target=null")  # no Stage 2: Stage 1 is compared
    (entry,) = _tokenizer_entries(root, "ae", seed=11)
    before = torch.load(entry / "tokenizer.pt", weights_only=True)["state_dict"]
    moved = entry.with_name(entry.name + ".kept")
    entry.rename(moved)
    walt_train(
        root,
        "experiment=ae",
        "seed=11",
        "planner.target=null",
        "checkpoint_every_n_steps=1",
        "trainer.log_every_n_steps=3",
        "data.index_workers=1",
        "trainer.deterministic=true",
    )
    after = torch.load(entry / "tokenizer.pt", weights_only=True)["state_dict"]
    assert before.keys() == after.keys()
    for name in before:
        assert torch.equal(before[name], after[name]), name


def _tokenizer_entries(root, objective: str, seed: int):
    import json

    store = root / "walt-outputs" / "store" / "tokenizer"
    return [
        p
        for p in store.iterdir()
        if p.is_dir()
        and (p / "stage.json").is_file()
        and json.loads((p / "stage.json").read_text())["config"]["tokenizer"]["objective"] == objective
        and json.loads((p / "stage.json").read_text())["config"]["seed"] == seed
    ]


def test_a_callback_that_changes_training_is_keyed(tmp_path):
    """Early stopping changes what a stage trains: it keys the stage; Lightning's observers (a progress bar,
    the learning-rate monitor) and a callback class that says ``observes_only`` do not."""
    base = _entry(_compose(tmp_path, "experiment=ae"), "tokenizer").hash
    stop = "+callbacks.stop={_target_:lightning.pytorch.callbacks.EarlyStopping,monitor:val/ade,patience:1}"
    assert _entry(_compose(tmp_path, "experiment=ae", stop), "tokenizer").hash != base
    for observer in (
        "+callbacks.bar={_target_:lightning.pytorch.callbacks.RichProgressBar}",
        "+callbacks.kill={_target_:helpers.KillDuring,task:TokenizerPretraining}",
        "callbacks=none",
    ):
        assert _entry(_compose(tmp_path, "experiment=ae", observer), "tokenizer").hash == base, observer


def test_a_key_names_paths_in_the_store_relative_to_it():
    from walt.stages.store import STORE_IN_KEY, store_relative

    key = {"a": "/s/world/x", "b": ["/s", "/sx/y", 3, None], "c": {"d": "/s/"}}
    assert store_relative(key, ("/s",)) == {
        "a": f"{STORE_IN_KEY}/world/x",
        "b": [STORE_IN_KEY, "/sx/y", 3, None],  # /sx is another folder
        "c": {"d": f"{STORE_IN_KEY}/"},
    }
    assert store_relative(key, ()) == key


def test_a_store_at_another_path_keeps_every_key(tmp_path, monkeypatch):
    """The embedded world's logs are read from the store (`<store>/world/<hash>/navsim_logs/...`): a store that
    is moved, given relative to the working folder, or mounted elsewhere on another node keys every stage as
    before, so nothing is trained again; logs outside the store (real NAVSIM data) are keyed where they are."""
    from walt.stages.evaluate import _eval_key
    from walt.stages.plan import plan_entry

    def hashes(root, *overrides):
        cfg = _compose(root, "experiment=walt", *overrides)
        out = {stage: _entry(cfg, stage).hash for stage in TRAINING}
        scores = StageStore(cfg.paths.store).entry("eval", _eval_key(cfg) | {"agent": "walt"})
        return out | {"plan": plan_entry(cfg, "test").hash, "eval": scores.hash}

    here = hashes(tmp_path / "a")
    monkeypatch.chdir(tmp_path)
    assert hashes(tmp_path / "b" / "elsewhere") == here == hashes(Path("relative"))
    cfg = _compose(tmp_path / "a", "experiment=walt")
    manifest = _entry(cfg, "planner").config
    assert manifest["data"]["splits"]["train"]["logs_dir"].startswith("<paths.store>/world/")
    real = [f"data.splits.train.logs_dir={tmp_path}/{d}/navsim_logs/train" for d in ("x", "y")]
    assert hashes(tmp_path / "a", real[0])["planner"] != hashes(tmp_path / "a", real[1])["planner"]
