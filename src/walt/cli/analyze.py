"""``walt-analyze <run or sweep dir>``: the analysis figures (PNG, TensorBoard, a markdown summary)."""

from __future__ import annotations

import argparse
from pathlib import Path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", help="a run folder or a sweep folder (with results.json files below it)")
    parser.add_argument("--samples", type=int, default=1000, help="test scenes for the representation analysis")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    from walt.analysis.run import plan_figures, representation_analysis, write_summary

    summary = representation_analysis(Path(args.root), args.samples, args.seed)
    for name, s in summary.items():
        if isinstance(s, dict):
            print(
                f"{name:>16}: within {s['within_mean']:.3f}, between {s['between_mean']:.3f}, "
                f"separation {s['separation']:.3f}"
            )
    written = plan_figures(Path(args.root))
    print("cases:", ", ".join(f"{c} {t}" for c, t in written["cases"].items()))
    print(f"written to {write_summary(Path(args.root), written)}")


if __name__ == "__main__":
    main()
