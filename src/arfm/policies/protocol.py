"""The flow-policy protocol: what the training loop and the evaluation runner ask of a policy.

Batches are dicts with LeRobot's keys: observations (``observation.state``,
``observation.environment_state``, ``observation.images.<camera>``, ``task`` — the instruction
strings), and for training ``action`` [B, H, D_a] in the dataset's units with LeRobot's
``action_is_pad`` [B, H] (True where the chunk runs past the episode's end). Policies normalise
inside, so callers pass raw values and get raw actions back.

Training calls ``policy(batch, noise=, time=)`` (``forward``, so that DDP's hooks see it). It
returns a :class:`FlowLoss`: ``per_sample`` [B], the flow-matching loss of each sample, which the
objective weights, and ``extras: dict[str, Tensor]`` (empty for pi0_mini and the LeRobot
adapters; ReinboT's return regression): ``extras["aux_loss"]``, when present, is a scalar
already multiplied by its config weight and added to the weighted loss as it is (a mean over the
local batch is right under data parallelism, whose gradient averaging makes it the global mean);
every other entry is a 0-dim diagnostic. All of them, ``aux_loss`` included, are logged as
``train/<key>``.

What the loop and the runner read of a policy is its ``config``, a :class:`PolicySpec`
(pi0_mini's and ReinboT's :class:`arfm.policies.settings.Pi0MiniConfig`, the LeRobot adapters'
:class:`arfm.policies.lerobot.adapter.PolicyView`).

A policy that trains on per-frame labels of ``arfm label`` (:mod:`arfm.data.labels`) names their
columns in a class attribute ``label_columns`` (e.g. ``("rtg",)``); the loop then puts each
column, looked up by the frames' ``index``, into the batch under its name ([B], dataset units),
and passes the column's mean and std over the training selection to ``normalizer.set_stats``
with the dataset's feature statistics. Policies without the attribute need no labels. A policy
that needs more of its label columns than their mean and std (RECAP's per-task thresholds) defines
``fit_labels(columns, task_index)``, which the loop calls once with each column and the task index
of every frame of the training selection ([N] each). A policy whose loss draws random numbers of
its own (RECAP's indicator dropout) names them in a class attribute ``sample_draws`` (keys): the
loop puts a uniform [0, 1) draw [B] under each key into the batch, drawn for the global batch
from the step's generator after the noise, times and augmentation, so that the draws, like
those, are the same whatever the number of processes and on resume.

``config.json`` of ``save_pretrained`` names the policy's type under ``policy`` (``pi0_mini``,
``reinbot``); :func:`arfm.train.policy.load_pretrained` dispatches on it.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple, Protocol, runtime_checkable

import torch


@runtime_checkable
class PolicySpec(Protocol):
    """The observation and action contract of a policy, as the loop and the runner use it."""

    obs_mode: str
    """state (the 39-dim environment state) or pixels (the cameras)."""
    cameras: tuple[str, ...]
    """Camera keys read in pixels mode."""
    state_key: str
    """The proprio state's key."""
    env_state_key: str
    """The environment state's key (state mode)."""
    image_size: int | None
    """Camera size the policy expects (None: any)."""
    horizon: int
    """H: action steps per predicted chunk."""
    action_dim: int
    """D_a: the dataset's action dimensions."""
    n_action_steps: int
    """Steps of a chunk executed before the next prediction."""
    time_distribution: str
    """The flow times of training: beta (pi0) or uniform."""

    @property
    def noise_shape(self) -> tuple[int, int]:
        """[H, D] of the noise a training step draws per sample."""
        ...


class FlowLoss(NamedTuple):
    """What ``policy(batch, noise=, time=)`` returns in training (see the module docstring)."""

    per_sample: torch.Tensor
    extras: dict[str, torch.Tensor]


@runtime_checkable
class FlowPolicy(Protocol):
    name: str
    config: PolicySpec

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
