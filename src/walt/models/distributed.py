"""Collectives that carry gradients, for losses over the global batch (no-ops on one process).

``all_gather_grad`` concatenates every rank's tensor in rank order; in backward each rank gets the
sum over ranks of the gradient of its own slice (a reduce-scatter), so that after DDP averages the
parameter gradients, a loss computed from gathered tensors has exactly the gradient of the mean of
the ranks' losses. ``all_reduce_sum_grad`` sums over ranks in forward and backward.
"""

from __future__ import annotations

import torch
import torch.distributed as dist


def world() -> tuple[int, int]:
    """(world size, rank); (1, 0) without an initialised process group."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_world_size(), dist.get_rank()
    return 1, 0


class _AllGather(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        size, rank = world()
        parts = [torch.empty_like(x) for _ in range(size)]
        dist.all_gather(parts, x.contiguous())
        ctx.rank, ctx.rows = rank, x.shape[0]
        return torch.cat(parts, dim=0)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        grad = grad.contiguous()
        dist.all_reduce(grad, op=dist.ReduceOp.SUM)
        return grad[ctx.rank * ctx.rows : (ctx.rank + 1) * ctx.rows]


class _AllReduceSum(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        out = x.clone().contiguous()
        dist.all_reduce(out, op=dist.ReduceOp.SUM)
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        grad = grad.clone().contiguous()
        dist.all_reduce(grad, op=dist.ReduceOp.SUM)
        return grad


def all_gather_grad(x: torch.Tensor) -> torch.Tensor:
    """(b, ...) on each of W ranks -> (W*b, ...) with gradients flowing back to every rank."""
    return _AllGather.apply(x) if world()[0] > 1 else x


def all_gather_no_grad(x: torch.Tensor) -> torch.Tensor:
    """(b, ...) -> (W*b, ...) without gradients (for frozen teachers and metrics)."""
    size, _ = world()
    if size == 1:
        return x.detach()
    with torch.no_grad():
        parts = [torch.empty_like(x) for _ in range(size)]
        dist.all_gather(parts, x.detach().contiguous())
        return torch.cat(parts, dim=0)


def all_reduce_sum_grad(x: torch.Tensor) -> torch.Tensor:
    return _AllReduceSum.apply(x) if world()[0] > 1 else x
