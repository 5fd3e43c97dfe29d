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


def _finish_as_rank0(entry, after: threading.Event | None = None, delay: float = 0.3) -> threading.Thread:
    """What rank 0 (of this job or another) does last: finalise the entry (a manifest, the rename)."""

    def finish():
        if after is not None:
            after.wait(10)
        time.sleep(delay)
        (entry.partial_path / "stage.json").write_text(json.dumps({"stage": entry.stage, "hash": entry.hash}))
        os.replace(entry.partial_path, entry.path)

    thread = threading.Thread(target=finish)
    thread.start()
    return thread


@pytest.mark.parametrize("whose", ["another job", "this job"])
def test_a_secondary_rank_joins_only_its_own_rank0s_training_build(tmp_path, monkeypatch, whose):
    """A DDP rank other than 0 (SLURM task 1 of job 7) at a training entry: it joins the fit only once
    rank 0 of its own job has said it builds the entry; where another job's rank 0 builds it (and this
    job's rank 0 waits on the lock, then reuses it) it never starts a fit of its own."""
    from walt.stages.store import RANK0, job_identity

    monkeypatch.setenv("SLURM_PROCID", "1")
    monkeypatch.setenv("SLURM_JOB_ID", "7")
    entry = StageStore(tmp_path).entry("tokenizer", {"seed": 0})
    entry.partial_path.mkdir(parents=True)
    rank0 = job_identity() | ({"job": "slurm:99./0"} if whose == "another job" else {})
    (entry.partial_path / RANK0).write_text(json.dumps(rank0))
    fitting = threading.Event()
    finish = _finish_as_rank0(entry, after=fitting if whose == "this job" else None)
    fits = []

    def fit(work):
        fits.append(work)
        fitting.set()

    assert entry.ensure(fit, collective=True).is_complete()
    finish.join()
    assert fits == ([entry.partial_path] if whose == "this job" else [])


def test_rank0_of_a_job_is_recognised_by_its_job_or_as_the_parent_process():
    """Lightning's own ddp launcher starts ranks 1.. as children of rank 0, with no job variables."""
    import socket

    from walt.stages.store import same_job

    mine = {"job": None, "host": socket.gethostname(), "pid": os.getpid()}
    assert same_job({"job": None, "host": socket.gethostname(), "pid": os.getppid()}, mine)
    assert not same_job({"job": None, "host": socket.gethostname(), "pid": os.getpid() + 1}, mine)
    assert same_job({"job": "slurm:7./0", "pid": 1}, {"job": "slurm:7./0"})
    assert not same_job({"job": "slurm:7./0"}, {"job": "slurm:7./1"}) and not same_job({}, mine)


def test_a_secondary_rank_waits_for_rank0s_external_token_store(tmp_path):
    """world_model=external on a DDP rank other than 0: it returns only once the store's manifest holds
    every configured split and rank 0 has released the store's lock."""
    from walt.stages.store import hold_lock
    from walt.stages.tokens import LOCK, _wait_for_rank0

    manifest = tmp_path / "manifest.json"

    def write(splits):
        manifest.write_text(json.dumps({"world_model": {"config_hash": "h"}, "splits": splits}))

    write(["train"])  # an earlier run's store, which rank 0 now extends by the test split
    released = []

    def extend():
        with hold_lock(tmp_path / LOCK, tmp_path):
            time.sleep(0.2)
            write(["test", "train"])
            time.sleep(0.5)  # still verifying under the lock
            released.append(time.monotonic())

    rank0 = threading.Thread(target=extend)
    rank0.start()
    time.sleep(0.05)
    _wait_for_rank0(tmp_path, ["train", "test"], "h", poll=0.05)
    returned = time.monotonic()
    rank0.join()
    assert released and returned >= released[0]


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
