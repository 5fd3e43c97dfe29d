"""The stage store: hashes of exactly the determining config, atomic commits, resumable builds."""

import json

import pytest

from walt.stages import StageStore
from walt.stages.registry import STAGES, get_stage, register_stage, stage_plan


def test_hash_depends_on_config_and_inputs_only(tmp_path):
    store = StageStore(tmp_path)
    a = store.entry("world", {"seed": 0, "n": {"x": 1, "y": [1, 2]}})
    assert a.hash == store.entry("world", {"n": {"y": [1, 2], "x": 1}, "seed": 0}).hash  # key order is irrelevant
    assert a.hash == StageStore(tmp_path / "elsewhere").entry("world", {"seed": 0, "n": {"x": 1, "y": [1, 2]}}).hash
    assert a.hash != store.entry("world", {"seed": 1, "n": {"x": 1, "y": [1, 2]}}).hash
    assert a.hash != store.entry("world", {"seed": 0, "n": {"x": 1, "y": [1, 2]}}, {"up": "abc"}).hash
    assert a.hash != store.entry("tokens", {"seed": 0, "n": {"x": 1, "y": [1, 2]}}).hash
    assert a.path == tmp_path / "world" / a.hash


def test_build_commits_atomically_and_records_a_manifest(tmp_path):
    entry = StageStore(tmp_path).entry("data", {"k": 1}, {"logs": "f00"})
    assert not entry.is_complete()
    with entry.build() as work:
        (work / "out.txt").write_text("hello")
        assert not entry.path.exists()  # nothing under the final name until the build succeeds
    assert entry.is_complete() and not entry.partial_path.exists()
    assert (entry.path / "out.txt").read_text() == "hello"
    manifest = entry.manifest()
    assert manifest["stage"] == "data" and manifest["hash"] == entry.hash and manifest["config"] == {"k": 1}
    assert manifest["inputs"] == {"logs": "f00"}
    with pytest.raises(FileExistsError), entry.build():
        pass


def test_interrupted_build_resumes_from_its_work_folder(tmp_path):
    entry = StageStore(tmp_path).entry("world", {"n": 3})
    with pytest.raises(KeyboardInterrupt), entry.build() as work:
        (work / "part-0").write_text("done")
        raise KeyboardInterrupt
    assert not entry.is_complete() and (entry.partial_path / "part-0").exists()
    with entry.build() as work:
        assert sorted(p.name for p in work.iterdir()) == ["part-0"]  # what the first attempt wrote is still there
        (work / "part-1").write_text("done")
    assert sorted(p.name for p in entry.path.iterdir()) == ["part-0", "part-1", "stage.json"]
    json.loads((entry.path / "stage.json").read_text())


def test_restart_clears_the_work_folder(tmp_path):
    entry = StageStore(tmp_path).entry("world", {"n": 4})
    with pytest.raises(RuntimeError), entry.build() as work:
        (work / "stale").write_text("x")
        raise RuntimeError
    with entry.build(restart=True) as work:
        assert list(work.iterdir()) == []


def test_registry(monkeypatch):
    monkeypatch.setattr("walt.stages.registry.STAGES", dict(STAGES))
    from omegaconf import OmegaConf

    import walt.stages.registry as reg

    register_stage("extra", help="after eval", after=("eval",))(lambda cfg, ctx: {})
    register_stage("early", help="after world", after=("world",), applies=lambda cfg: cfg.get("use_early", False))(
        lambda cfg, ctx: {}
    )
    order = reg.chain()
    shipped = ["world", "data", "world_model", "tokens", "tokenizer", "planner", "reference", "eval"]
    assert [n for n in order if n in shipped] == shipped and order[-2:] == ["extra", "early"]  # ties: registered first
    for s in order:  # every stage runs after the stages it reads
        assert all(order.index(a) < order.index(s) for a in reg.STAGES[s].after), s
    plan = [s.name for s in reg.stage_plan(OmegaConf.create({"stage": "all", "use_early": True}))]
    assert plan == [n for n in order if n in plan] and {"early", "extra", "data"} <= set(plan)
    assert "early" not in [s.name for s in reg.stage_plan(OmegaConf.create({"stage": "all"}))]
    with pytest.raises(ValueError, match="unregistered stage"):
        register_stage("orphan", help="?", after=("nope",))(lambda cfg, ctx: {})
    assert [s.name for s in stage_plan(OmegaConf.create({"stage": "data"}))] == ["data"]
    with pytest.raises(ValueError, match="unknown stage 'nope'; known stages: all, .*data"):
        get_stage("nope")
    with pytest.raises(ValueError, match="taken"):
        register_stage("data", help="again")(lambda cfg, ctx: {})
