"""The stage store: hashes of exactly the determining config, atomic commits, resumable builds."""

import json
import os
import threading
import time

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

    def make(work):
        (work / "out.txt").write_text("hello")
        assert not entry.path.exists()  # nothing under the final name until the build succeeds

    assert entry.ensure(make) is entry
    assert entry.is_complete() and not entry.partial_path.exists()
    assert (entry.path / "out.txt").read_text() == "hello"
    manifest = entry.manifest()
    assert manifest["stage"] == "data" and manifest["hash"] == entry.hash and manifest["config"] == {"k": 1}
    assert manifest["inputs"] == {"logs": "f00"}
    entry.ensure(lambda work: pytest.fail("a complete entry is not built again"))


def test_interrupted_build_resumes_from_its_work_folder(tmp_path):
    entry = StageStore(tmp_path).entry("world", {"n": 3})

    def interrupted(work):
        (work / "part-0").write_text("done")
        raise KeyboardInterrupt

    def resumed(work):
        assert sorted(p.name for p in work.iterdir()) == ["part-0"]  # what the first attempt wrote is still there
        (work / "part-1").write_text("done")

    with pytest.raises(KeyboardInterrupt):
        entry.ensure(interrupted)
    assert not entry.is_complete() and (entry.partial_path / "part-0").exists()
    entry.ensure(resumed)
    assert sorted(p.name for p in entry.path.iterdir()) == ["part-0", "part-1", "stage.json"]
    json.loads((entry.path / "stage.json").read_text())


def test_restart_clears_the_work_folder(tmp_path):
    entry = StageStore(tmp_path).entry("world", {"n": 4})

    def stale(work):
        (work / "stale").write_text("x")
        raise RuntimeError

    with pytest.raises(RuntimeError):
        entry.ensure(stale)
    entry.ensure(lambda work: assert_empty(work), restart=True)


def assert_empty(folder):
    assert list(folder.iterdir()) == []


def test_a_run_that_waited_for_another_reuses_its_entry(tmp_path, caplog):
    """Two runs of the same command: the second waits on the lock, says who holds it, and reuses the
    entry the first built (it used to fail with FileExistsError)."""
    store = StageStore(tmp_path)
    built, started = [], threading.Event()

    def slow(work):
        started.set()
        time.sleep(1.0)
        (work / "out").write_text("first")
        built.append("first")

    first = threading.Thread(target=lambda: store.entry("world", {"n": 5}).ensure(slow))
    first.start()
    started.wait(10)
    with caplog.at_level("INFO"):
        again = store.entry("world", {"n": 5}).ensure(lambda work: built.append("second"))
    first.join()
    assert built == ["first"] and (again.path / "out").read_text() == "first"
    assert f"is being built by PID {os.getpid()}" in caplog.text and "reusing it" in caplog.text


def test_a_filesystem_without_locks_stops_with_the_store_its_filesystem_and_the_fix(tmp_path, monkeypatch):
    """Lustre without its flock mount option answers flock with ENOSYS (NFS without a lock manager:
    ENOLCK): the build stops before anything is written, naming the lock file, the mount and the fix."""
    import errno
    import fcntl

    from walt.stages import store as store_module

    mounts = tmp_path / "mounts"
    mounts.write_text(f"/dev/sda1 / ext4 rw 0 0\n10.0.0.1@tcp:/scratch {tmp_path} lustre rw 0 0\n")
    monkeypatch.setattr(store_module, "MOUNTS", str(mounts))

    def refuse(fd, op):
        raise OSError(errno.ENOSYS, os.strerror(errno.ENOSYS))

    entry = StageStore(tmp_path / "store").entry("data", {"k": 1})
    monkeypatch.setattr(fcntl, "flock", refuse)
    with pytest.raises(store_module.StoreLockError) as err:
        entry.ensure(lambda work: pytest.fail("nothing is built without the lock"))
    text = str(err.value)
    assert "\n" not in text and str(entry.path.parent / f"{entry.hash}.lock") in text
    assert f"lustre at {tmp_path}" in text and "paths.store" in text and "flock" in text
    assert not entry.partial_path.exists() and not entry.is_complete()


def test_the_mount_of_a_path_is_the_longest_mount_point_holding_it(tmp_path):
    from walt.stages.store import mount_of

    table = tmp_path / "mounts"
    table.write_text(
        "/dev/sda1 / ext4 rw 0 0\nserver:/home /home nfs4 rw 0 0\nfs@tcp:/lus /home/lus lustre rw 0 0\n"
        "x /home/my\\040disk fuse rw 0 0\n"
    )
    assert mount_of("/home/lus/runs/store", str(table)) == ("/home/lus", "lustre")
    assert mount_of("/home/lustre", str(table)) == ("/home", "nfs4")  # a prefix of the name is not a parent
    assert mount_of("/home/my disk/x", str(table)) == ("/home/my disk", "fuse")
    assert mount_of("/tmp", str(table)) == ("/", "ext4")
    assert mount_of("/tmp", str(tmp_path / "missing")) == ("?", "unknown")


def test_registry(monkeypatch):
    monkeypatch.setattr("walt.stages.registry.STAGES", dict(STAGES))
    from omegaconf import OmegaConf

    import walt.stages.registry as reg

    register_stage("extra", help="after eval", after=("eval",))(lambda cfg, ctx: {})
    register_stage("early", help="after world", after=("world",), applies=lambda cfg: cfg.get("use_early", False))(
        lambda cfg, ctx: {}
    )
    order = reg.chain()
    shipped = ["world", "data", "world_model", "tokens", "tokenizer", "planner", "plan", "reference", "eval"]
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
