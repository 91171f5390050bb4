"""A LeRobot pi0 / pi05 / smolvla policy as an arfm :class:`~arfm.policies.protocol.FlowPolicy`.

    raw batch ──LeRobot preprocessor──► model loss [B, H, D_max] for OUR noise and time
              (rename, normalise,        └─► masked mean over valid steps and real dims ─► [B]
               tokenise, device)

**Where the per-sample loss differs from LeRobot's.** ``PI0Policy.forward(reduction="none")``
and ``PI05Policy``'s average over all H chunk steps, padded ones included (LeRobot pads a chunk
that runs past the episode end by repeating the last action, so those steps train the policy to
stand still at the end); arfm drops steps where ``action_is_pad`` is True (docs/algorithm.md), as
SmolVLA already does. With no padded step the two are equal (tested). Noise and flow time are
drawn by arfm's loop (so N processes see exactly the draws of one) instead of inside
``forward``; both follow LeRobot's convention (x_t = t noise + (1 - t) actions, t ~
Beta(1.5, 1) * 0.999 + 0.001), which is arfm's (docs/algorithm.md).

Building and loading: :mod:`arfm.policies.lerobot.factory`.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from arfm.core.flow import sample_time
from arfm.core.reduce import chunk_mask, masked_mean
from arfm.io import atomic_write_text
from arfm.policies.protocol import FlowLoss, camera_images

SIDE_FILE = "arfm_lerobot.json"
TINY_VLM = "tiny_vlm"  # a tiny smolvla's VLM folder (config + tokenizer), kept in its checkpoints
ACTION, STATE, TASK = "action", "observation.state", "task"
#: pi0's flow-time distribution (arfm.core.flow's "beta") as LeRobot's config fields spell it.
_PI0_TIME = {"beta_alpha": 1.5, "beta_beta": 1.0, "scale": 0.999, "offset": 0.001}


@dataclass(frozen=True)
class PolicyView:
    """What arfm's loop and runner read of a LeRobot policy (mirrors pi0_mini's config)."""

    kind: str
    horizon: int
    action_dim: int
    noise_dim: int
    state_dim: int
    n_action_steps: int
    num_inference_steps: int
    cameras: tuple[str, ...]
    """Camera keys in the dataset's names (before renames)."""
    image_size: int | None
    state_key: str = STATE
    obs_mode: str = "pixels"
    time_distribution: str = "beta"
    env_state_key: str = "observation.environment_state"
    """Not read: LeRobot's policies see the cameras (pixels mode)."""

    @property
    def noise_shape(self) -> tuple[int, int]:
        """[H, D_max]: the policy's action vector is padded to D_max, and so is its noise."""
        return (self.horizon, self.noise_dim)


def kind_ops(kind: str):
    """The module with ``model_losses`` / ``sample_chunk`` for ``kind``."""
    if kind in ("pi0", "pi05"):
        from arfm.policies.lerobot import pi0

        return pi0
    if kind == "smolvla":
        from arfm.policies.lerobot import smolvla

        return smolvla
    raise ValueError(f"unknown LeRobot policy kind {kind!r}")


class LeRobotFlowPolicy(nn.Module):
    """A LeRobot policy with its pre/post-processors. Implements :class:`FlowPolicy`."""

    def __init__(self, kind: str, policy, preprocessor, postprocessor, record: dict):
        super().__init__()
        self.kind = kind
        self.name = f"lerobot:{kind}"
        self.policy = policy
        self.preprocessor, self.postprocessor = preprocessor, postprocessor
        self.record = record
        self.ops = kind_ops(kind)
        c = policy.config
        drawn = tuple(getattr(c, f"time_sampling_{k}", v) for k, v in _PI0_TIME.items())
        if drawn != tuple(_PI0_TIME.values()):
            raise ValueError(
                f"{kind}'s config samples flow times as Beta{drawn[:2]} * {drawn[2]} + {drawn[3]}; "
                "arfm's loop draws pi0's Beta(1.5, 1) * 0.999 + 0.001 (arfm.core.flow)"
            )
        renames = record.get("renames", {})
        back = {v: k for k, v in renames.items()}
        image_keys = list(c.image_features)
        shapes = [c.input_features[k].shape for k in image_keys]
        self.config = PolicyView(
            kind=kind,
            horizon=c.chunk_size,
            action_dim=c.output_features[ACTION].shape[0],
            noise_dim=c.max_action_dim,
            state_dim=c.input_features[STATE].shape[0] if STATE in c.input_features else 0,
            n_action_steps=c.n_action_steps,
            num_inference_steps=getattr(c, "num_inference_steps", None) or c.num_steps,
            cameras=tuple(back.get(k, k) for k in image_keys),
            image_size=shapes[0][-1] if shapes else None,
        )

    # ------------------------------------------------------------------ inputs
    def _lerobot_batch(self, batch: dict, with_action: bool) -> dict:
        """The keys LeRobot's preprocessor reads, images as float [0, 1], tasks as a list."""
        out = {}
        for key in self.config.cameras:
            if key in batch:
                out[key] = camera_images(batch[key])
        if STATE in batch:
            out[STATE] = torch.as_tensor(batch[STATE]).float()
        out[TASK] = list(batch[TASK])
        if with_action:
            out[ACTION] = torch.as_tensor(batch[ACTION]).float()
        return self.preprocessor(out)

    def _device(self) -> torch.device:
        return next(self.policy.parameters()).device

    # ------------------------------------------------------------------ FlowPolicy
    def forward(self, batch: dict, noise=None, time=None) -> FlowLoss:
        """The per-sample loss, through ``forward`` so that DDP's gradient hooks see it."""
        return FlowLoss(self.per_sample_loss(batch, noise=noise, time=time), {})

    def per_sample_loss(self, batch: dict, noise=None, time=None) -> torch.Tensor:
        """Flow-matching loss per sample [B] (docs/algorithm.md): mean over valid chunk steps and real
        action dims. ``noise`` is [B, H, D_max] (the policy's padded action width)."""
        c = self.config
        proc = self._lerobot_batch(batch, with_action=True)
        b = proc[ACTION].shape[0]
        device = self._device()
        if noise is None:
            noise = torch.randn(b, *c.noise_shape, device=device)
        if tuple(noise.shape) != (b, *c.noise_shape):
            raise ValueError(
                f"noise must be [B, H, D_max] = [{b}, {c.horizon}, {c.noise_dim}], got "
                f"{tuple(noise.shape)}"
            )
        if time is None:
            time = sample_time(b, distribution="beta", device=device)
        losses = self.ops.model_losses(self.policy, proc, noise.to(device), time.to(device))
        is_pad = batch.get("action_is_pad")
        if is_pad is not None:
            is_pad = torch.as_tensor(is_pad, device=losses.device)
        return masked_mean(losses.float(), chunk_mask(losses.shape, is_pad, c.action_dim))

    @torch.no_grad()
    def sample_actions(self, obs: dict, num_steps: int | None = None, noise=None) -> torch.Tensor:
        """Action chunks [B, H, D_a] in the dataset's units (LeRobot's postprocessor)."""
        c = self.config
        proc = self._lerobot_batch(obs, with_action=False)
        b = len(obs[TASK])
        if noise is None:
            noise = torch.randn(b, *c.noise_shape)
        chunk = self.ops.sample_chunk(
            self.policy, proc, noise.to(self._device()), num_steps or c.num_inference_steps
        )
        return self.postprocessor(chunk[:, :, : c.action_dim].float())

    def load_weights(self, directory: str | Path) -> None:
        """Load the weights ``save_pretrained`` wrote into ``directory`` (in place; LeRobot's
        file, whose tied embeddings are stored once), strictly."""
        from arfm.policies.weights import WEIGHTS_FILE, load_into

        load_into(self.policy, Path(directory) / WEIGHTS_FILE)

    def save_pretrained(self, directory: str | Path) -> None:
        """A LeRobot pretrained folder (policy + processors) plus ``arfm_lerobot.json``."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        self.policy.save_pretrained(directory)
        self.preprocessor.save_pretrained(directory)
        self.postprocessor.save_pretrained(directory)
        if self.kind == "smolvla" and self.record.get("tiny") is not None:
            vlm = Path(self.policy.config.vlm_model_name)
            if vlm.resolve() != (directory / TINY_VLM).resolve():
                shutil.copytree(vlm, directory / TINY_VLM, dirs_exist_ok=True)
        atomic_write_text(directory / SIDE_FILE, json.dumps(self.record, indent=2) + "\n")
