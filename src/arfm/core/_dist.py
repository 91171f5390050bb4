"""Global-batch reductions: identity in one process, all-reduce under torch.distributed (docs/algorithm.md).

Every batch statistic of the weights (sigma_R^2, sigma_L^2, the softmax normaliser, the batch
size) goes through these helpers, so that N processes compute exactly what one process would
compute on the concatenated batch. Gradients never flow through them: they are used on
detached tensors only.
"""

from __future__ import annotations

import torch
import torch.distributed as dist


def is_distributed() -> bool:
    return dist.is_available() and dist.is_initialized()


def world_size() -> int:
    return dist.get_world_size() if is_distributed() else 1


def global_sum(x: torch.Tensor) -> torch.Tensor:
    """Sum over processes of a (small) tensor; a copy, never in place on the caller's tensor."""
    if not is_distributed():
        return x
    out = x.clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out


def global_max(x: torch.Tensor) -> torch.Tensor:
    if not is_distributed():
        return x
    out = x.clone()
    dist.all_reduce(out, op=dist.ReduceOp.MAX)
    return out


def global_count(x: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """Number of elements of ``x`` over all processes, as a 0-dim tensor of ``dtype``."""
    return global_sum(torch.tensor(float(x.numel()), device=x.device, dtype=dtype))
