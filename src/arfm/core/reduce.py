"""The one reduction of arfm: per-element losses -> per-sample losses [B] -> one scalar (docs/algorithm.md, §5).

Masks select; they never multiply. A padded chunk step whose prediction is NaN or inf therefore
cannot leak into the loss or its gradient (NaN * 0 is NaN; ``torch.where`` drops it).

    per-sample   L_i = mean of (v - u)^2 over the valid chunk steps and real action dims of i
    batch        loss = sum_i w_i L_i           with weights normalised over the global batch

Shapes: B batch, H action horizon, D_a action dimension.
"""

from __future__ import annotations

import torch

from arfm.core import _dist


def masked_mean(values: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """Per-sample mean of ``values`` [B, ...] over the entries where ``valid`` is True.

    ``valid`` is a bool tensor broadcastable to ``values`` (None: all valid). A sample with no
    valid entry gets 0. Returns [B].
    """
    if values.dim() < 1:
        raise ValueError(f"values must have a batch dimension, got shape {tuple(values.shape)}")
    flat_dims = tuple(range(1, values.dim()))
    if valid is None:
        return values.mean(dim=flat_dims) if flat_dims else values
    if valid.dtype != torch.bool:
        raise ValueError(f"valid must be a bool mask, got {valid.dtype}")
    valid = torch.broadcast_to(valid, values.shape)
    total = torch.where(valid, values, torch.zeros((), dtype=values.dtype, device=values.device))
    count = valid.sum(dim=flat_dims).to(values.dtype) if flat_dims else valid.to(values.dtype)
    total = total.sum(dim=flat_dims) if flat_dims else total
    return total / count.clamp_min(1)


def chunk_mask(
    shape: torch.Size | tuple[int, ...],
    action_is_pad: torch.Tensor | None = None,
    action_dim: int | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor | None:
    """The valid entries of a [B, H, D_a] chunk: steps not padded (LeRobot's ``action_is_pad``,
    [B, H], True = padded) and the first ``action_dim`` dimensions (policies such as pi0 pad the
    action vector to a fixed width). None when everything is valid."""
    b, h, d = shape
    mask = None
    if action_is_pad is not None:
        if tuple(action_is_pad.shape) != (b, h):
            raise ValueError(
                f"action_is_pad must have shape [B, H] = [{b}, {h}], got {tuple(action_is_pad.shape)}"
            )
        mask = (~action_is_pad.to(torch.bool)).reshape(b, h, 1)
    if action_dim is not None and action_dim != d:
        if not 1 <= action_dim <= d:
            raise ValueError(f"action_dim must be in [1, {d}], got {action_dim}")
        dims = (torch.arange(d, device=device) < action_dim).reshape(1, 1, d)
        mask = dims if mask is None else mask & dims.to(mask.device)
    return mask


def per_sample_mse(
    pred: torch.Tensor,
    target: torch.Tensor,
    action_is_pad: torch.Tensor | None = None,
    action_dim: int | None = None,
) -> torch.Tensor:
    """The per-sample flow-matching loss (docs/algorithm.md): MSE of ``pred`` vs ``target`` [B, H, D_a] over
    the valid chunk steps and the real action dimensions. Returns [B]."""
    if pred.shape != target.shape or pred.dim() != 3:
        raise ValueError(
            f"pred {tuple(pred.shape)} and target {tuple(target.shape)} must both be [B, H, D_a]"
        )
    mask = chunk_mask(pred.shape, action_is_pad, action_dim, device=pred.device)
    diff = pred - target
    if mask is not None:
        # Select before squaring: the backward of square(NaN) would be 0 * NaN = NaN.
        diff = torch.where(mask, diff, torch.zeros((), dtype=diff.dtype, device=diff.device))
    return masked_mean(diff.square(), mask)


def weighted_loss(
    per_sample: torch.Tensor,
    weights: torch.Tensor,
    *,
    gradient_averaging: bool = True,
) -> torch.Tensor:
    """sum_i w_i L_i: the scalar to backpropagate, for weights normalised over the global batch.

    Gradients flow through ``per_sample`` only (the weights are detached). Under
    torch.distributed, data parallelism (DDP, FSDP, accelerate) averages gradients over the N
    processes; with ``gradient_averaging`` the local sum is multiplied by N, so that the averaged
    gradient is exactly that of the global weighted loss. In one process the factor is 1.
    """
    if per_sample.dim() != 1 or per_sample.shape != weights.shape:
        raise ValueError(
            f"per_sample {tuple(per_sample.shape)} and weights {tuple(weights.shape)} "
            "must share one shape [B]"
        )
    dtype = torch.promote_types(per_sample.dtype, weights.dtype)
    loss = (weights.detach().to(dtype) * per_sample.to(dtype)).sum()
    if gradient_averaging and _dist.is_distributed():
        loss = loss * _dist.world_size()
    return loss
