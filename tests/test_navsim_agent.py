"""The stand-alone navsim adapter (``walt/navsim_agent.py``): Python 3.9, imports only the standard
library, numpy and navsim, and its agent and submission writer work against minimal stand-ins of
navsim's classes (v2 and v1.1 constructors) — and against the real devkit where it is importable."""

from __future__ import annotations

import ast
import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import walt.navsim_agent as adapter
from walt.eval.predictions import save_plans_npz

from helpers import navsim_stand_ins

SOURCE = Path(adapter.__file__)
ALLOWED = {"numpy", "navsim", "nuplan", "__future__"}

CHECK = r"""
import pickle, sys
from types import SimpleNamespace
import numpy as np
from navsim.agents import walt_navsim_agent as m

plans_path, second_path, out = sys.argv[1:4]
plans = m.load_plans(plans_path)
meta = ["--team-name", "T", "--authors", "A B", "--email", "a@b.c", "--institution", "I", "--country", "C"]
assert m.main(["submission", plans_path, out + ".v1", "--version", "v1", *meta]) == 0
assert m.main(["submission", plans_path, out + ".v2", "--version", "v2", "--second-stage", second_path, *meta]) == 0
assert "torch" not in sys.modules and "walt" not in sys.modules, "the converter imported torch or walt"
v1, v2 = (pickle.load(open(out + ext, "rb")) for ext in (".v1", ".v2"))
assert set(v1) == {"team_name", "authors", "email", "institution", "country / region", "predictions"}
assert set(v2) - set(v1) == {"first_stage_predictions", "second_stage_predictions"} and "predictions" not in v2
assert v1["authors"] == "A B" and v1["country / region"] == "C"
for stage, want in ((v1["predictions"], plans), (v2["first_stage_predictions"], plans),
                    (v2["second_stage_predictions"], m.load_plans(second_path))):
    assert len(stage) == 1 and set(stage[0]) == set(want)
    for token, traj in stage[0].items():
        assert traj.poses.dtype == np.float32 and traj.poses.shape == (8, 3)
        assert np.array_equal(traj.poses, want[token].astype(np.float32))
        assert traj.trajectory_sampling.num_poses == 8 and traj.trajectory_sampling.interval_length == 0.5

agent = m.WaltPlansAgent(plans_path)
assert agent.requires_scene and agent.name() == "walt_plans"
agent.initialize()
for token, poses in plans.items():
    traj = agent.compute_trajectory(None, SimpleNamespace(scene_metadata=SimpleNamespace(initial_token=token)))
    assert np.array_equal(traj.poses, poses.astype(np.float32))
try:
    agent.compute_trajectory(None, SimpleNamespace(scene_metadata=SimpleNamespace(initial_token="nope")))
    raise AssertionError("a missing token must fail")
except KeyError as err:
    assert "nope" in str(err) and plans_path in str(err)
try:
    agent.compute_trajectory(None)
    raise AssertionError("without the scene it must fail")
except TypeError as err:
    assert "submission" in str(err)
clone = pickle.loads(pickle.dumps(agent))  # navsim's workers may receive the agent pickled
assert type(clone).__name__ == "WaltPlansAgent" and clone.plans_path == plans_path
print(m.agent_config(plans_path))
"""


def test_the_adapter_is_python_39_and_imports_only_the_allowed_modules():
    tree = ast.parse(SOURCE.read_text(), feature_version=(3, 9))
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call):  # keywords that Python 3.9's builtins lack
            assert not any(k.arg == "strict" for k in node.keywords), ast.unparse(node)
    assert imported - ALLOWED <= set(sys.stdlib_module_names), imported - ALLOWED - set(sys.stdlib_module_names)
    assert {"numpy", "navsim", "nuplan"} & imported


def _plans(n: int, seed: int, prefix: str) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {f"{prefix}{k:013x}": np.cumsum(rng.uniform(0, 2, (8, 3)), 0) for k in range(n)}


def _run_check(tmp_path: Path, pythonpath: str | None) -> str:
    plans, second = tmp_path / "plans.npz", tmp_path / "second.npz"
    save_plans_npz(_plans(5, 0, "abc"), plans)
    save_plans_npz(_plans(3, 1, "fffff"), second)  # 17-character synthetic tokens
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    res = subprocess.run(
        [sys.executable, "-c", CHECK, str(plans), str(second), str(tmp_path / "submission.pkl")],
        env=env,
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    return res.stdout


@pytest.mark.parametrize("v1", [False, True], ids=["navsim-v2", "navsim-v1.1"])
def test_agent_and_submission_against_stand_ins(tmp_path, v1):
    config = _run_check(tmp_path, str(navsim_stand_ins(tmp_path, v1)))
    assert "_target_: navsim.agents.walt_navsim_agent.WaltPlansAgent" in config
    assert f"plans_path: {tmp_path / 'plans.npz'}" in config


def test_bad_plans_files_fail_with_the_file_named(tmp_path):
    good = tmp_path / "good.npz"
    save_plans_npz(_plans(2, 0, "abc"), good)
    cases = {
        "missing.npz": None,
        "keys.npz": {"tokens": np.array(["a"]), "plans": np.zeros((1, 8, 3))},
        "shape.npz": {"tokens": np.array(["a"]), "poses": np.zeros((1, 6, 3))},
        "nan.npz": {"tokens": np.array(["a", "b"]), "poses": np.stack([np.zeros((8, 3)), np.full((8, 3), np.nan)])},
        "dup.npz": {"tokens": np.array(["a", "a"]), "poses": np.zeros((2, 8, 3))},
        "objects.npz": {"tokens": np.array(["a"], dtype=object), "poses": np.zeros((1, 8, 3))},
    }
    for name, arrays in cases.items():
        path = tmp_path / name
        if arrays is not None:
            np.savez(path, **arrays)
        with pytest.raises(adapter.PlansError, match=name):
            adapter.load_plans(str(path))
    assert adapter.main(["check", str(tmp_path / "dup.npz")]) == 2
    assert adapter.main(["check", str(good)]) == 0
    assert adapter.load_plans(str(good)).keys() == _plans(2, 0, "abc").keys()


@pytest.mark.skipif(
    importlib.util.find_spec("navsim") is None or importlib.util.find_spec("nuplan") is None,
    reason="navsim's devkit is not importable here",
)
def test_against_the_real_devkit(tmp_path):
    import navsim.agents

    target = Path(navsim.agents.__path__[0]) / "walt_navsim_agent.py"
    if not target.exists():
        pytest.skip(f"copy {SOURCE} to {target} first (the README's step)")
    _run_check(tmp_path, None)


def test_plan_export_without_the_devkit_names_the_command_for_navsims_environment(tmp_path, caplog):
    from omegaconf import OmegaConf

    from walt.eval.export import devkit_available
    from walt.stages.plan import export_submission

    if devkit_available():
        pytest.skip("navsim's devkit is importable here: the submission is written directly")
    plans = tmp_path / "test.npz"
    save_plans_npz(_plans(3, 0, "abc"), plans)
    export = {"path": str(tmp_path / "sub.pkl"), "version": "v1", "team_name": "T", "authors": ["A"]}
    cfg = OmegaConf.create({"plan": {"export": export | {"email": "e", "institution": "i", "country": "c"}}})
    with caplog.at_level("WARNING"):
        assert export_submission(cfg, plans) is None
    assert f"walt_navsim_agent submission {plans} {tmp_path / 'sub.pkl'} --version v1" in caplog.text
    assert not (tmp_path / "sub.pkl").exists()
