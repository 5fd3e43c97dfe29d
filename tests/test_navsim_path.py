"""The real NAVSIM path end to end, as a user with their own logs and world model takes it: the
embedded world's NAVSIM-format logs read with ``data=navsim``, a tiny external world model given as
``module:function`` -> ``walt-cache`` -> Stage 1 -> Stage 2 -> plans of a test split (no metric
cache) -> navsim's submission pickle through the adapter's converter (navsim stand-ins)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from walt.data.token_store import TokenStore
from walt.eval.predictions import load_predictions
from walt.world_model.external import encoder_inputs, load_encoder

from helpers import navsim_stand_ins, run_cli

TOY_WORLD_MODEL = '''
"""A toy external world model: 16 tokens (a 4 x 4 grid) of width 16 from the past poses and ego status."""
import os

import numpy as np

W = np.random.default_rng(0).standard_normal((20, 16 * 16)) / 4
FAIL_AT = int(os.environ.get("TOY_FAIL_AT", "0"))  # raise on this call (an interrupted encoding)
calls = 0


def encode(batch):
    global calls
    calls += 1
    if calls == FAIL_AT:
        raise RuntimeError("interrupted")
    assert "trajectory" not in batch and "future" not in batch, "a world model sees the past only"
    b = len(batch["scene_token"])
    x = np.concatenate([batch["history"].numpy().reshape(b, -1), batch["ego_status"].numpy()], 1)
    return np.tanh(x @ W).reshape(b, 16, 16)
'''
QUIET = [
    "data.progress=false",
    "world_model.progress=false",
    "plan.progress=false",
    "trainer.enable_progress_bar=false",
]


def _run(cwd: Path, cmd: list[str], env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=600, env=env)


@pytest.fixture(scope="module")
def logs(pipeline) -> Path:
    """The tiny embedded world's logs, ``<world>/navsim_logs/{train,val,test}/*.pkl``."""
    root, _ = pipeline
    (path,) = (root / "walt-outputs" / "store" / "world").glob("*/navsim_logs")
    return path


def _real_path(logs: Path, store: Path, test_logs: list[str] | None = None, val: bool = False) -> list[str]:
    """navsim-like splits: train, test (optionally narrowed to ``test_logs``), and val only if asked (navsim's
    own splits have none)."""
    test = f"data.splits.test.logs=[{','.join(test_logs)}]" if test_logs else "data.splits.test.logs=null"
    return [
        "data=navsim",
        f"data.splits.train.logs_dir={logs / 'train'}",
        *([f"data.splits.val={{logs_dir:{logs / 'val'},frame_interval:1}}"] if val else []),
        f"data.splits.test.logs_dir={logs / 'test'}",
        test,
        "world_model=external",
        "world_model.name=toy",
        f"world_model.store={store}",
        "world_model.config_hash=toy-1",
        "world_model.encoder=toy_wm:encode",
        "world_model.grid=[4,4]",
        "scale=tiny",
        *QUIET,
    ]


def _cfg(cwd: Path, overrides: list[str]):
    from hydra import compose, initialize_config_dir

    from walt._conf import config_dir

    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        return compose("train", overrides=[f"paths.root={cwd / 'walt-outputs'}", *overrides])


def _split_tokens(cwd: Path, overrides: list[str], split: str) -> tuple[list[str], object]:
    from hydra.utils import instantiate

    cfg = _cfg(cwd, overrides)
    dm = instantiate(cfg.data, token_store=None, token_store_hash=None)
    dm.setup()
    return dm.dataset(split).index.tokens.tolist(), dm


def _latest_results_path(cwd: Path) -> Path:
    return sorted((cwd / "walt-outputs" / "logs").glob("*/runs/*/results.json"))[-1]


def _latest_results(cwd: Path) -> dict:
    return json.loads(_latest_results_path(cwd).read_text())


def test_logs_to_a_submission_with_an_external_world_model(logs, tmp_path, monkeypatch):
    cwd, store = tmp_path, tmp_path / "toy_store"
    (cwd / "toy_wm.py").write_text(TOY_WORLD_MODEL)  # a module beside the command, not installed
    names = sorted(p.stem for p in (logs / "test").glob("*.pkl"))
    first, everything = _real_path(logs, store, names[:3]), _real_path(logs, store)

    # 1. walt-cache: every scene of every split, in index order, into a verified store
    out = run_cli(cwd, "walt-cache", *first)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "toy_wm" not in sys.modules and str(cwd) not in sys.path  # run_cli put back what the command added
    test_tokens, dm = _split_tokens(cwd, first, "test")
    stored = TokenStore(store, "toy-1")
    stored.verify()
    expected = [t for split in ("train", "test") for t in dm.dataset(split).index.tokens.tolist()]
    by_row = sorted(stored.manifest["tokens"], key=stored.manifest["tokens"].get)
    assert by_row == expected  # every scene once, split by split in index order
    monkeypatch.syspath_prepend(str(cwd))
    monkeypatch.delitem(sys.modules, "toy_wm", raising=False)
    encode = load_encoder("toy_wm:encode")
    train = dm.dataset("train")
    rows = np.arange(0, len(train), 7)
    want = encode(encoder_inputs(train, rows))
    got = stored.read(stored.rows(train.index.tokens[rows])).astype(np.float32)
    assert got.shape == (len(rows), 16, 16) and np.allclose(got, want, atol=1e-3)  # float16 storage
    assert stored.grid == (4, 4) and stored.manifest["world_model"] == {"name": "toy", "config_hash": "toy-1"}

    # 2. Stage 1 and Stage 2 on it (no val split), ending with plans of the test split and no closed-loop score
    out = run_cli(cwd, "walt-train", "experiment=walt", *first)
    assert out.returncode == 0, out.stderr[-3000:]
    results = _latest_results(cwd)
    assert {"tokenizer", "planner", "plan"} <= set(results["stage_hashes"]) and "eval" not in results
    assert "closed loop  not scored here" in out.stdout
    assert results["pdms"] is None and results["epdms"] is None  # explicitly not scored, not left out
    assert "trained (no val split configured)" in out.stdout and "nan" not in out.stdout
    run_dir = Path(_latest_results_path(cwd)).parent
    out = run_cli(cwd, "walt-analyze", str(run_dir), "--samples", "50")  # real logs, external tokens
    assert out.returncode == 0, out.stderr[-3000:]
    assert "plans: not drawn: the qualitative plans and correspondence maps draw the embedded" in out.stdout
    assert (run_dir / "analysis" / "representation.png").is_file()
    plans = load_predictions(results["plans"]["plans"])
    assert sorted(plans) == sorted(test_tokens) and results["plans"]["scenes"] == len(test_tokens)
    assert all(p.shape == (8, 3) and np.isfinite(p).all() for p in plans.values())
    assert results["plans"]["open_loop"]["ade"] > 0
    planners = sorted(p.name for p in (cwd / "walt-outputs" / "store" / "planner").iterdir())

    # 3. a new test split: its scenes missing from the store stop the run at set-up with a count
    out = run_cli(cwd, "walt-train", "experiment=walt", "stage=plan", *everything)  # refused at set-up
    all_test, _ = _split_tokens(cwd, everything, "test")
    missing = len(all_test) - len(test_tokens)
    assert (
        out.returncode == 2 and f"{missing} of the {len(all_test)} test scenes have no world-model tokens" in out.stderr
    )
    assert "Traceback" not in out.stderr
    # walt-cache extends the store with exactly those scenes, leaving the stored rows as they were
    before = stored.read(np.arange(len(stored))).copy()
    out = run_cli(cwd, "walt-cache", *everything)
    assert out.returncode == 0, out.stderr[-3000:]
    grown = TokenStore(store, "toy-1")
    assert len(grown) == len(stored) + missing and np.array_equal(grown.read(np.arange(len(stored))), before)
    # and the same planner (the test split is not part of its key) plans the whole new split
    out = run_cli(cwd, "walt-train", "experiment=walt", "stage=plan", *everything)
    assert out.returncode == 0, out.stderr[-3000:]
    assert sorted(p.name for p in (cwd / "walt-outputs" / "store" / "planner").iterdir()) == planners
    results = _latest_results(cwd)
    plans_file = Path(results["plans"]["plans"])
    plans = load_predictions(plans_file)
    assert sorted(plans) == sorted(all_test)

    # 4. navsim's submission pickle through the adapter, in an environment with navsim and not walt
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"PYTHONPATH": str(navsim_stand_ins(tmp_path))}
    meta = ["--team-name", "T", "--authors", "A", "--email", "a@b.c", "--institution", "I", "--country", "C"]
    check = (
        "import pickle, sys, numpy as np; sub = pickle.load(open(sys.argv[1], 'rb')); "
        "(stage,) = sub[sys.argv[2]]; plans = np.load(sys.argv[3]); "
        "assert sorted(stage) == sorted(plans['tokens'].tolist()), 'tokens differ'; "
        "assert all(stage[t].poses.shape == (8, 3) and stage[t].poses.dtype == np.float32 for t in stage); "
        "pairs = zip(plans['tokens'], plans['poses']); "
        "assert all(np.array_equal(stage[t].poses, p.astype(np.float32)) for t, p in pairs); "
        "print(len(stage))"
    )
    for version, key in (("v1", "predictions"), ("v2", "first_stage_predictions")):
        sub = tmp_path / f"submission_{version}.pkl"
        cmd = [sys.executable, "-m", "navsim.agents.walt_navsim_agent", "submission", str(plans_file), str(sub)]
        out = _run(tmp_path, [*cmd, "--version", version, *meta], env)
        assert out.returncode == 0, out.stderr[-3000:]
        out = _run(tmp_path, [sys.executable, "-c", check, str(sub), key, str(plans_file)], env)
        assert out.returncode == 0 and out.stdout.strip() == str(len(all_test)), out.stderr[-3000:]


def test_an_interrupted_encoding_resumes_to_the_same_store(logs, tmp_path, monkeypatch):
    from walt.stages.tokens import encode_external

    (tmp_path / "toy_wm.py").write_text(TOY_WORLD_MODEL)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "toy_wm", raising=False)  # this folder's module, its call count at 0
    small = ["tokens.batch_size=16", "tokens.shard_rows=16", "world_model.progress=false"]
    resumed, fresh = (_cfg(tmp_path, [*_real_path(logs, tmp_path / n, val=True), *small]) for n in ("resumed", "fresh"))
    import toy_wm

    monkeypatch.setattr(toy_wm, "FAIL_AT", 4)  # three batches of 16 encoded, written as three shards
    with pytest.raises(RuntimeError, match="interrupted"):
        encode_external(resumed)
    progress = json.loads((tmp_path / "resumed" / "progress.json").read_text())
    assert [s["rows"] for s in progress["shards"]] == [[0, 16], [16, 32], [32, 48]]
    assert not (tmp_path / "resumed" / "manifest.json").exists()
    monkeypatch.setattr(toy_wm, "FAIL_AT", 0)
    assert encode_external(resumed)["encoded"] == encode_external(fresh)["encoded"] - 48  # only the rest
    a, b = TokenStore(tmp_path / "resumed", "toy-1"), TokenStore(tmp_path / "fresh", "toy-1")
    assert a.manifest["tokens"] == b.manifest["tokens"] and a.manifest["shards"] == b.manifest["shards"]
    assert np.array_equal(a.read(np.arange(len(a))), b.read(np.arange(len(b))))
    assert encode_external(fresh)["encoded"] == 0  # a finished store is only checked
    shard = tmp_path / "resumed" / "tokens-00001.npy"  # damaged in place: repaired from that shard on
    data = bytearray(shard.read_bytes())
    data[-1] ^= 0xFF
    shard.write_bytes(bytes(data))
    assert encode_external(resumed)["encoded"] == len(b) - 16
    a = TokenStore(tmp_path / "resumed", "toy-1")
    assert a.manifest == b.manifest and np.array_equal(a.read(np.arange(len(a))), b.read(np.arange(len(b))))
    rebuild = _cfg(tmp_path, [*_real_path(logs, tmp_path / "resumed", val=True), *small, "tokens.rebuild=true"])
    assert encode_external(rebuild)["encoded"] == len(b)  # walt-cache --force
    assert TokenStore(tmp_path / "resumed", "toy-1").manifest == b.manifest


def test_stage_keys_follow_the_tokens_they_read_not_the_store_around_them(logs, tmp_path, monkeypatch):
    """Stage 1, Stage 2 and plan keys carry the digest of the store rows their scenes read: the same
    after the store is extended with other scenes or moved, different once it is rebuilt with other
    tokens under the same world_model.config_hash."""
    import shutil

    from walt.stages.plan import plan_entry
    from walt.stages.planner import planner_key
    from walt.stages.tokenizer import tokenizer_key
    from walt.stages.tokens import encode_external

    (tmp_path / "toy_wm.py").write_text(TOY_WORLD_MODEL)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "toy_wm", raising=False)
    store = tmp_path / "store"
    names = sorted(p.stem for p in (logs / "test").glob("*.pkl"))
    narrow, wide = (["experiment=walt", *_real_path(logs, store, t)] for t in (names[:2], None))

    def keys(overrides: list[str]) -> dict[str, object]:
        cfg = _cfg(tmp_path, overrides)
        return {
            "tokenizer": tokenizer_key(cfg)[1],
            "planner": planner_key(cfg)[1],
            "plan": plan_entry(cfg, "test").hash,
        }

    encode_external(_cfg(tmp_path, narrow))
    before = keys(narrow)
    assert before["tokenizer"]["world_model"] == "toy-1" and len(before["tokenizer"]["content"]) == 64
    assert before["planner"]["content"] == before["tokenizer"]["content"]  # both read the train split
    encode_external(_cfg(tmp_path, wide))  # the store grows by the other test logs' scenes
    assert keys(narrow) == before
    moved = tmp_path / "moved"
    shutil.copytree(store, moved)
    assert keys([*narrow, f"world_model.store={moved}"]) == before
    shutil.rmtree(store)  # rebuilt under the same config hash, by a world model with other weights
    import toy_wm

    monkeypatch.setattr(toy_wm, "W", toy_wm.W * 1.5)
    encode_external(_cfg(tmp_path, narrow))
    after = keys(narrow)
    for stage in ("tokenizer", "planner"):
        assert after[stage]["content"] != before[stage]["content"], stage
        assert {k: v for k, v in after[stage].items() if k not in ("content", "tokenizer")} == {
            k: v for k, v in before[stage].items() if k not in ("content", "tokenizer")
        }
    assert after["plan"] != before["plan"]


def test_external_encoders_are_named_clearly(tmp_path, monkeypatch):
    from walt.utils.config import ConfigError

    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine.py").write_text(
        "class Model:\n    def __init__(self, scale):\n        self.scale = scale\n"
        "    def __call__(self, batch):\n        return self.scale\nNOT_CALLABLE = 3\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    assert load_encoder("mine:Model", {"scale": 2})({}) == 2  # a factory called once with the arguments
    import torch

    stand_in = load_encoder("walt.world_model.external:PastProjection", {"tokens": 4, "width": 8})
    batch = {"scene_token": ["a", "b"], "history": torch.zeros(2, 4, 3), "ego_status": torch.eye(2, 8)}
    out = stand_in(batch)
    assert out.shape == (2, 4, 8) and np.array_equal(out, stand_in(batch)) and not np.allclose(out[0], out[1])
    for spec, message in (
        ("mine", "expected 'package.module:function'"),
        ("nowhere_at_all:f", "cannot import nowhere_at_all"),
        ("mine:missing", "mine has no missing"),
        ("mine:NOT_CALLABLE", "int is not callable"),
    ):
        with pytest.raises(ConfigError, match=message):
            load_encoder(spec)


def test_walt_cache_needs_a_config_hash_and_an_encoder(logs, tmp_path):
    from walt.stages.registry import StageContext
    from walt.stages.store import StageStore
    from walt.stages.tokens import run_tokens
    from walt.utils.config import ConfigError

    base = _real_path(logs, tmp_path / "store")
    out = run_cli(tmp_path, "walt-cache", *base, "world_model.config_hash=null")  # one line, exit 2
    assert out.returncode == 2 and "world_model.config_hash is not set" in out.stderr and "Traceback" not in out.stderr
    ctx = StageContext(StageStore(tmp_path / "walt-outputs" / "store"), tmp_path)
    with pytest.raises(ConfigError, match="has no world_model.encoder"):
        run_tokens(_cfg(tmp_path, [*base, "world_model.encoder=null"]), ctx)
