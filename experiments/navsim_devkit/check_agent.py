"""walt's plans inside navsim's own devkit: run in navsim's environment (navsim and nuplan-devkit
importable, walt not), with ``walt/navsim_agent.py`` copied to ``navsim/agents/walt_navsim_agent.py``.

    python check_agent.py --logs <dir of NAVSIM logs> --scenes walt_scenes.npz --plans plans.npz --out DIR

1. navsim's ``SceneLoader`` (navtest's filter: 4 + 10 frames, every window, a route) cuts the logs:
   its scene tokens must be walt's (``make_inputs.py``), and ``Scene.get_future_trajectory(8)`` must
   equal walt's target trajectory of each scene;
2. the agent is built from ``walt_navsim_agent config`` with Hydra's ``instantiate``, as navsim's
   ``run_pdm_score`` builds ``cfg.agent``, and ``compute_trajectory(agent_input, scene)`` on navsim's own
   ``AgentInput`` and ``Scene`` of every scene must return walt's plan of that scene;
3. ``walt_navsim_agent submission`` writes v1.1 and v2 pickles whose values are navsim's ``Trajectory``.

The one stand-in: ``Scene._build_map_api`` returns ``None``, since the logs' maps are not nuPlan's
(the agent and the future trajectory never read the map). Prints and writes ``DIR/devkit_check.json``.
"""

import argparse
import json
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

import navsim
import numpy as np
from hydra.utils import instantiate
from navsim.agents import walt_navsim_agent as adapter
from navsim.common import dataclasses as dc
from navsim.common.dataloader import SceneLoader
from omegaconf import OmegaConf


def loader(logs: Path) -> SceneLoader:
    scene_filter = dc.SceneFilter(num_history_frames=4, num_future_frames=10, frame_interval=1, has_route=True)
    try:  # navsim v2
        return SceneLoader(data_path=logs, original_sensor_path=Path(tempfile.mkdtemp()), scene_filter=scene_filter)
    except TypeError:  # navsim v1.1
        return SceneLoader(data_path=logs, sensor_blobs_path=Path(tempfile.mkdtemp()), scene_filter=scene_filter)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--logs", type=Path, required=True)
    parser.add_argument("--scenes", required=True)
    parser.add_argument("--plans", required=True)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    dc.Scene._build_map_api = classmethod(lambda cls, map_name: None)  # the stand-in (see above)
    walt = np.load(args.scenes)
    walt_future = dict(zip(walt["tokens"].tolist(), walt["trajectory"]))  # noqa: B905 (Python 3.9 has no strict=)
    plans = adapter.load_plans(args.plans)
    scenes = loader(args.logs)
    tokens = list(scenes.tokens)
    future_diff, plan_diff, checked = 0.0, 0.0, 0
    agent = instantiate(OmegaConf.create(adapter.agent_config(args.plans)))
    agent.initialize()
    assert type(agent).__name__ == "WaltPlansAgent" and agent.requires_scene
    for token in tokens:
        scene = scenes.get_scene_from_token(token)
        future = scene.get_future_trajectory(8).poses
        future_diff = max(future_diff, float(np.abs(future - walt_future[token]).max()))
        traj = agent.compute_trajectory(scenes.get_agent_input_from_token(token), scene)
        assert isinstance(traj, dc.Trajectory) and traj.trajectory_sampling.num_poses == 8
        plan_diff = max(plan_diff, float(np.abs(traj.poses - plans[token].astype(np.float32)).max()))
        checked += 1
    submissions = {}
    meta = ["--team-name", "T", "--authors", "A", "--email", "a@b.c", "--institution", "I", "--country", "C"]
    for version, key in (("v1", "predictions"), ("v2", "first_stage_predictions")):
        out = args.out / f"submission_{version}.pkl"
        cmd = [sys.executable, "-m", "navsim.agents.walt_navsim_agent", "submission", args.plans, str(out)]
        subprocess.run([*cmd, "--version", version, *meta], check=True)
        with open(out, "rb") as f:
            (stage,) = pickle.load(f)[key]
        ok = sorted(stage) == sorted(plans) and all(isinstance(t, dc.Trajectory) for t in stage.values())
        submissions[version] = {"key": key, "plans": len(stage), "navsim_trajectories": ok}
    result = {
        "navsim": str(Path(navsim.__file__).parent),
        "python": sys.version.split()[0],
        "navsim_scenes": len(tokens),
        "walt_scenes": len(walt_future),
        "same_tokens": sorted(tokens) == sorted(walt_future),
        "scenes_replayed": checked,
        "max_abs_future_trajectory_diff_m": future_diff,
        "max_abs_plan_diff": plan_diff,
        "submissions": submissions,
        "walt_imported": "walt" in sys.modules,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "devkit_check.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
