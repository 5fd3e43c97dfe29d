"""Trajectory-head FLOPs, raw vs. latent, at the default condition budget and at the paper's token budget.

    python experiments/diagnostics/flops_budget.py [--budget NAME ...] [--steps N ...] [--out FILE.md]

Each budget is a named set of Hydra overrides of the shipped ``train`` config
(``walt.analysis.flops.BUDGETS``: ``default``, the shipped planner and tokenizer on the 8 x 8 grid
pooled to 4 x 4; ``paper``, ours, beyond the paper: pooled to 3 x 3, with the tiny preset's tokenizer),
counted per sample by ``walt.analysis.flops.budget_flops`` on the meta device (exact counts, nothing
timed). Per step, and for an N-step plan (N F_step raw, N F_step + F_dec latent; N defaults to
``planner.flow.steps``), next to the paper's 297.47 -> 206.88 GFLOPs. Writes
experiments/results/flops_budget.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from walt.analysis.flops import BUDGETS, BudgetFlops, budget_flops
from walt.utils.machine import describe

PAPER_RAW, PAPER_LATENT = 297.47, 206.88  # GFLOPs per step, the paper's Table 4 (latent: step + decoder)
RAW_TOKENS, LATENT_TOKENS = 8, 2


def equivalents(raw: float, latent: float) -> float:
    """What does not shrink with the trajectory tokens, in trajectory tokens: the raw step over the cost of
    one trajectory token, (raw - latent) / (8 - 2), less the 8 trajectory tokens."""
    return raw / ((raw - latent) / (RAW_TOKENS - LATENT_TOKENS)) - RAW_TOKENS


def step_row(name: str, b: BudgetFlops) -> str:
    f = b.flops
    h, w = b.cond_grid
    return (
        f"| {name} | {h} x {w} + {b.cond_tokens - h * w} = {b.cond_tokens} | {f.raw_step / 1e6:,.2f} | "
        f"{f.latent_step / 1e6:,.2f} | {f.decoder / 1e6:,.2f} | {f.latent_step_with_decoder / 1e6:,.2f} | "
        f"{f.latent_step_with_decoder / f.raw_step:.4f} | {f.latent_step / f.raw_step:.4f} | "
        f"{100 * f.reduction:.1f}% | {equivalents(f.raw_step, f.latent_step_with_decoder):.1f} | "
        f"{equivalents(f.raw_step, f.latent_step):.1f} |"
    )


def plan_row(name: str, b: BudgetFlops, steps: int) -> str:
    raw, latent = b.flops.rollout(steps)
    return (
        f"| {name} | {steps} | {raw / 1e6:,.1f} | {latent / 1e6:,.1f} | {latent / raw:.4f} | "
        f"{100 * (1 - latent / raw):.1f}% |"
    )


def render(names: list[str], steps: list[int] | None, command: str) -> str:
    counted = {name: budget_flops(BUDGETS[name]) for name in names}
    paper = PAPER_LATENT / PAPER_RAW
    lines = [
        "# Trajectory-head FLOPs at the paper's token budget",
        "",
        f"Command: `{command}`",
        "",
        f"Machine: {describe()}, torch {torch.__version__}. FLOPs are counted on the meta device "
        "(`walt.analysis.flops`, math attention), so they are exact, not timed.",
        "",
        "Budgets (`walt.analysis.flops.BUDGETS`, Hydra overrides of the shipped `train` config):",
        "",
        *[f"- `{name}`: `{' '.join(b.overrides) or '(none)'}`" for name, b in counted.items()],
        "",
        "`paper` is ours, beyond the paper (which gives no token counts): its GFLOPs imply that what does",
        "not shrink with the trajectory tokens costs about 12 trajectory tokens, so the 8 x 8 world-model",
        "grid is pooled to 3 x 3 (+ the ego token) and the tokenizer is the tiny preset's, whose decoder is",
        "small next to a step. It is a FLOPs preset: the planner refuses `cond_pool=[3, 3]` on an 8 x 8 grid",
        "(the pool must divide it), so it is counted on the 3 x 3 grid fed directly, which costs the same",
        "(average pooling has no multiply-adds and the condition's projection follows it).",
        "",
        "## Per sample and denoising step (MFLOPs; world model excluded)",
        "",
        "latent / raw and reduction include one decoder pass, as the paper's Table 4 does. Token",
        "equivalents: raw / ((raw - (latent + decoder)) / 6) - 8, what does not shrink (condition tokens,",
        "time modulation, decoder) in units of one trajectory token's cost; w/o decoder: the same with the",
        "latent step alone (the paper's decoder share is not given).",
        "",
        "| budget | condition tokens | raw step | latent step | decoder | latent + decoder | latent / raw "
        "| latent / raw w/o decoder | reduction | token equivalents | w/o decoder |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        *[step_row(name, b) for name, b in counted.items()],
        f"| the paper (GFLOPs) | – | {PAPER_RAW} | – | – | {PAPER_LATENT} | {paper:.4f} | – | "
        f"{100 * (1 - paper):.1f}% | {equivalents(PAPER_RAW, PAPER_LATENT):.1f} | – |",
        "",
        "## An N-step plan (MFLOPs; raw N F_step, latent N F_step + F_dec)",
        "",
        "| budget | N | raw plan | latent plan | latent / raw | reduction |",
        "|---|---:|---:|---:|---:|---:|",
        *[plan_row(name, b, n) for name, b in counted.items() for n in (steps or [b.steps])],
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", nargs="+", choices=sorted(BUDGETS), default=list(BUDGETS))
    parser.add_argument("--steps", nargs="+", type=int, default=None, help="plan lengths (planner.flow.steps)")
    parser.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "results" / "flops_budget.md"))
    args = parser.parse_args()
    command = "python experiments/diagnostics/flops_budget.py"
    if args.budget != list(BUDGETS):
        command += f" --budget {' '.join(args.budget)}"
    if args.steps:
        command += f" --steps {' '.join(map(str, args.steps))}"
    text = render(args.budget, args.steps, command)
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
