"""World–trajectory correspondence maps (the paper's Fig. 3) and qualitative plans on the BEV.

The map of a scene: the cosine similarity between each projected semantic token of a
planner-generated latent and each world-model token, averaged over the trajectory tokens and put
back on the world model's token grid (row-major over the BEV raster: token (i, j) covers raster
rows i*h..(i+1)*h and columns j*w..(j+1)*w), drawn over the BEV observation.
"""

from __future__ import annotations

import numpy as np
import torch

from walt.data.behavior import CLASS_INDEX

CASES = ("braking", "straight", "turn", "curve")


def correspondence(projected: torch.Tensor, wm_tokens: torch.Tensor) -> torch.Tensor:
    """(B, K, d) projected semantic tokens, (B, M, d) world-model tokens -> (B, M) mean cosine over K."""
    p = torch.nn.functional.normalize(projected.float(), dim=-1)
    w = torch.nn.functional.normalize(wm_tokens.float(), dim=-1)
    return torch.einsum("bkd,bmd->bkm", p, w).mean(1)


def token_grid(values: np.ndarray, grid: tuple[int, int]) -> np.ndarray:
    """(..., M) per-token values -> (..., gh, gw) in the world model's row-major token order."""
    gh, gw = grid
    values = np.asarray(values)
    if values.shape[-1] != gh * gw:
        raise ValueError(f"{values.shape[-1]} tokens do not fill a {gh} x {gw} grid")
    return values.reshape(*values.shape[:-1], gh, gw)


def pick_cases(behavior: np.ndarray, braking: np.ndarray, curve: np.ndarray) -> dict[str, int]:
    """The first scene of each case, each a different scene: braking (tag), straight (untagged), turn
    (left/right turn), curve (tag, not a turn)."""
    straight = CLASS_INDEX["straight"]
    turns = (CLASS_INDEX["left_turn"], CLASS_INDEX["right_turn"])
    masks = {
        "braking": braking,
        "straight": (behavior == straight) & ~braking & ~curve,
        "turn": np.isin(behavior, turns),
        "curve": curve & ~np.isin(behavior, turns),
    }
    out: dict[str, int] = {}
    for name, mask in masks.items():
        free = [i for i in np.flatnonzero(mask) if i not in out.values()]
        if free:
            out[name] = int(free[0])
    return out


def bev_image(history: np.ndarray) -> np.ndarray:
    """(C, H, W) {0, 1} raster -> (H, W, 3) grey image: map layers light, objects at t = 0 dark."""
    static = history[:3].max(0)
    dynamic = history[-3:].max(0)  # the current frame's dynamic layers
    img = 1.0 - 0.25 * static - 0.6 * dynamic
    return np.repeat(np.clip(img, 0, 1)[..., None], 3, axis=-1)


def draw_case(ax, bev: np.ndarray, grid_values: np.ndarray | None, truth: np.ndarray, plans: list[np.ndarray], raster):
    """One panel: BEV, the correspondence map (if any), ground truth (green) and plans (red)."""
    ax.imshow(bev, interpolation="nearest")
    h, w = bev.shape[:2]
    if grid_values is not None:
        up = np.kron(grid_values, np.ones((h // grid_values.shape[0], w // grid_values.shape[1])))
        ax.imshow(up, cmap="magma", alpha=0.45, interpolation="nearest")
    pix = raster.pixels(truth[:, :2])
    ax.plot(pix[:, 0], pix[:, 1], "-o", color="limegreen", ms=2, lw=1.5, label="ground truth")
    for k, plan in enumerate(plans):
        pix = raster.pixels(plan[:, :2])
        ax.plot(pix[:, 0], pix[:, 1], "-", color="red", lw=1, alpha=0.8, label="plans" if k == 0 else None)
    ax.set_xticks([])
    ax.set_yticks([])
