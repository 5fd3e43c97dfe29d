"""walt's side of the check of walt's plans in navsim's own devkit: the scenes walt cut from a split.

    python experiments/navsim_devkit/make_inputs.py --logs <dir of NAVSIM logs> --out walt_scenes.npz

Writes ``tokens`` (N,) and ``trajectory`` (N, 8, 3), walt's scene index of every log in ``--logs``
(navsim's scene filter: 4 history and 10 future frames, every window, a route required), for
``check_agent.py``, which runs in navsim's environment and compares them with navsim's own
``SceneLoader`` and ``Scene.get_future_trajectory``.
"""

from __future__ import annotations

import argparse

import numpy as np

from walt.data import WaltDataModule


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--logs", required=True, help="a folder of NAVSIM log pickles")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    dm = WaltDataModule({"test": {"logs_dir": args.logs}}, progress=False)
    dm.setup()
    index = dm.dataset("test").index
    np.savez(args.out, tokens=index.tokens.astype(str), trajectory=index.arrays["trajectory"].astype(np.float64))
    print(f"{args.out}: {len(index)} scenes of {len(index.logs)} logs")


if __name__ == "__main__":
    main()
