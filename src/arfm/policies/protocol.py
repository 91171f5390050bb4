"""The flow-policy protocol: what the training loop and the evaluation runner ask of a policy.

Batches are dicts with LeRobot's keys: observations (``observation.state``,
``observation.environment_state``, ``observation.images.<camera>``, ``task`` — the instruction
strings), and for training ``action`` [B, H, D_a] in the dataset's units with LeRobot's
``action_is_pad`` [B, H] (True where the chunk runs past the episode's end). Policies normalise
inside, so callers pass raw values and get raw actions back.

Training calls ``policy(batch, noise=, time=)`` (``forward``, so that DDP's hooks see it). It
returns either

- the per-sample flow-matching loss [B] (pi0_mini), which the objective weights, or
- a tuple ``(per_sample [B], extras)`` with ``extras: dict[str, Tensor]`` (ReinboT):
  ``extras["aux_loss"]``, when present, is a scalar already multiplied by its config weight and
  added to the weighted loss as it is (a mean over the local batch is right under data
  parallelism, whose gradient averaging makes it the global mean); every other entry is a 0-dim
  diagnostic. All of them, ``aux_loss`` included, are logged as ``train/<key>``.

A policy that trains on per-frame labels of ``arfm label`` (:mod:`arfm.data.labels`) names their
columns in a class attribute ``label_columns`` (e.g. ``("rtg",)``); the loop then puts each
column, looked up by the frames' ``index``, into the batch under its name ([B], dataset units),
and passes the column's mean and std over the training selection to ``normalizer.set_stats``
with the dataset's feature statistics. Policies without the attribute need no labels.

``config.json`` of ``save_pretrained`` names the policy's type under ``policy`` (``pi0_mini``,
``reinbot``); :func:`arfm.train.policy.load_pretrained` dispatches on it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class FlowPolicy(Protocol):
    name: str
    config: object

    def per_sample_loss(
        self,
        batch: dict,
        noise: torch.Tensor | None = None,
        time: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Flow-matching loss of each sample [B] (docs/algorithm.md: mean over valid chunk steps and real
        action dims). ``noise`` [B, H, D_a] and ``time`` [B] are drawn inside when None."""
        ...

    def sample_actions(self, obs: dict, num_steps: int | None = None) -> torch.Tensor:
        """Action chunks [B, H, D_a] for a batch of observations, in the dataset's units."""
        ...

    def save_pretrained(self, directory: str | Path) -> None: ...


def camera_images(image) -> torch.Tensor:
    """A batch's camera images, uint8 [B, S, S, 3] / [B, 3, S, S] or float [B, 3, S, S] in
    [0, 1] (the runner and the training loop give either), as float [B, 3, S, S] in [0, 1]."""
    image = torch.as_tensor(image)
    if image.dim() != 4:
        raise ValueError(
            f"camera images must be [B, 3, S, S] or [B, S, S, 3], got {tuple(image.shape)}"
        )
    if image.shape[-1] == 3 and image.shape[1] != 3:
        image = image.permute(0, 3, 1, 2)
    return image.float() / 255.0 if image.dtype == torch.uint8 else image.float()
