"""Policies of the lerobot-train plugin: LeRobot's own, with an ARFM ``forward``.

    per_sample = masked flow-matching loss [B]             (arfm.policies.lerobot kind ops)
    w, stats   = objective.weights(per_sample.detach(), R*)  (global batch under accelerate)
    loss       = weighted_loss(per_sample, w)               (the scalar lerobot-train backprops)

Noise and time are drawn by the model's own ``sample_noise`` / ``sample_time`` as in LeRobot's
``forward``. ``forward(batch, reduction="none")`` is what lerobot-train calls under its own
``--sample_weighting``, which then weights the losses itself: the plugin returns them unweighted
for ``method=fm`` and refuses for a method that weights (LeRobot's weights would replace ARFM's).

The labels are checked against the dataset lerobot-train reads (the metadata LeRobot's
``make_policy`` leaves on the config): labels of another dataset, e.g. of the source of an
``arfm resample`` copy, would give frames another frame's advantage.

With ``--policy.arfm.solver.lam=auto`` (the default) the running statistics behind lambda
(:mod:`arfm.core.lam_auto`) are buffers of ``model.arfm_lam_state``: lerobot-train saves them in
model.safetensors with the weights and a resumed run restores them; a stock checkpoint without
them starts them afresh. While training, the diagnostics go through
:class:`arfm.train.diagnostics.WeightingMonitor`: alpha* held at a clip bound, or ESS/B below 0.1,
is said once per run and condition by a ``logging`` warning with its fix.
"""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path

import torch
from lerobot.policies.pi0.modeling_pi0 import PI0Policy
from lerobot.policies.pi05.modeling_pi05 import PI05Policy
from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

from arfm.core.reduce import chunk_mask, masked_mean, weighted_loss
from arfm.objectives.base import objective_state
from arfm.policies.lerobot.adapter import kind_ops
from arfm.policies.lerobot.plugin.configuration_arfm import (
    ArfmPI0Config,
    ArfmPI05Config,
    ArfmSmolVLAConfig,
)
from arfm.train.diagnostics import WeightingMonitor

logger = logging.getLogger(__name__)


class _ArfmForward:
    """The overridden ``forward`` (and construction of a tiny model); ``kind`` names the ops of
    :mod:`arfm.policies.lerobot`."""

    kind: str

    def __init__(self, config, **kwargs):
        with self._backbone(config):  # the wrapped LeRobot policy's __init__, next in the MRO
            super().__init__(config, **kwargs)
        self._arfm_objective = config.arfm.objective().build()
        self._arfm_labels = None
        self._arfm_monitor = None
        self._arfm_warned: set[str] = set()
        if objective_state(self._arfm_objective) is not None:
            # Under ``model`` (the prefix pi0's from_pretrained gives every key), on its device.
            device = next(self.model.parameters()).device
            self.model.arfm_lam_state = self._arfm_objective.state.to(device)

    def _backbone(self, config):
        if not config.arfm.tiny:
            return contextlib.nullcontext()
        from arfm.policies.lerobot.pi0 import TinySizes, tiny_backbone

        if self.kind not in ("pi0", "pi05"):
            raise ValueError("policy.arfm.tiny builds tiny pi0/pi05 models only")
        return tiny_backbone(self.kind, TinySizes())

    def _objective(self):
        """The objective and, loaded on first use, the labels its advantages come from."""
        if self._arfm_labels is None and self._arfm_objective.needs_advantages:
            from arfm.data.labels import LabelTable

            labels = LabelTable.load(self.config.arfm.labels)
            check_labels_match(labels, self.config.arfm.labels, _trained_root(self.config))
            self._arfm_labels = labels
        return self._arfm_objective, self._arfm_labels

    def per_sample_loss(self, batch: dict) -> torch.Tensor:
        """Masked per-sample flow-matching loss [B] (padded chunk steps dropped, docs/algorithm.md)."""
        c = self.config
        actions = batch["action"]
        b, device = actions.shape[0], actions.device
        noise = self.model.sample_noise((b, c.chunk_size, c.max_action_dim), device)
        time = self.model.sample_time(b, device)
        elem = kind_ops(self.kind).model_losses(self, batch, noise, time)
        action_dim = c.output_features["action"].shape[0]
        mask = chunk_mask(elem.shape, batch.get("action_is_pad"), action_dim, device=elem.device)
        return masked_mean(elem.float(), mask)

    def forward(self, batch: dict, reduction: str = "mean"):
        if reduction == "none":
            if self._arfm_objective.needs_advantages:
                raise ValueError(
                    f"--policy.arfm.method={self.config.arfm.method} weights each sample's loss, "
                    "and lerobot-train's --sample_weighting would replace those weights with its "
                    "own: drop --sample_weighting, or train with --policy.arfm.method=fm to use "
                    "LeRobot's weighting alone"
                )
            per_sample = self.per_sample_loss(batch)
            return per_sample, {"loss": per_sample.detach().mean().item()}
        per_sample = self.per_sample_loss(batch)
        objective, labels = self._objective()
        advantages = labels.advantages(batch["index"]) if labels is not None else None
        weights, stats = objective.weights(per_sample.detach(), advantages)
        loss = weighted_loss(per_sample, weights)
        out = {"loss": loss.item(), "loss_mean": per_sample.detach().mean().item()}
        out.update({f"arfm_{k}": float(v) for k, v in stats.items()})
        if self.training and self.config.arfm.method == "arfm":
            self._watch(out)
        return loss, out

    def _watch(self, logged: dict) -> None:
        """Feed this step's diagnostics to the weighting monitor; warn (once per condition, on
        the main process) when ARFM's weighting is off."""
        if self._arfm_monitor is None:
            solver = self.config.arfm.solver
            self._arfm_monitor = WeightingMonitor(solver, flags="--policy.arfm.solver.", sep="=")
        monitor = self._arfm_monitor
        row = {"step": monitor.seen + 1, "train/alpha": logged["arfm_alpha"]}
        row["train/ess_frac"] = logged["arfm_ess_frac"]
        monitor.update(row)
        dist = torch.distributed
        if dist.is_available() and dist.is_initialized() and dist.get_rank() != 0:
            return
        for episode in monitor.episodes:
            if episode.condition not in self._arfm_warned:
                self._arfm_warned.add(episode.condition)
                logger.warning(
                    "arfm: training steps %d-%d: %s",
                    episode.first_step, episode.last_step, episode.message,
                )  # fmt: skip


def _trained_root(config) -> str | None:
    """The root of the dataset lerobot-train trains on, where ``make_policy`` recorded it."""
    meta = getattr(config, "_runtime_dataset_meta", None)
    root = getattr(meta, "root", None)
    return None if root is None else str(root)


def check_labels_match(labels, labels_root: str, dataset_root: str | None) -> None:
    """Raise ValueError unless ``labels`` (of ``labels_root``) were made for the dataset at
    ``dataset_root``, by the content fingerprint they record (None: nothing to check against)."""
    if dataset_root is None:
        return
    from arfm.data.labels import dataset_fingerprint

    if Path(dataset_root).resolve() == Path(labels_root).resolve():
        return  # LabelTable.load has checked them against this folder
    if labels.metadata.get("fingerprint") != dataset_fingerprint(dataset_root):
        raise ValueError(
            f"--policy.arfm.labels={labels_root} holds the labels of another dataset than the "
            f"one lerobot-train reads ({dataset_root}): their frame indices would look up other "
            f"frames' advantages. Pass --policy.arfm.labels={dataset_root} (labelled with "
            f"`arfm label --dataset {dataset_root}`; an `arfm resample` copy holds its own)"
        )


class ArfmPI0Policy(_ArfmForward, PI0Policy):
    config_class = ArfmPI0Config
    kind = "pi0"


class ArfmPI05Policy(_ArfmForward, PI05Policy):
    config_class = ArfmPI05Config
    kind = "pi05"


class ArfmSmolVLAPolicy(_ArfmForward, SmolVLAPolicy):
    config_class = ArfmSmolVLAConfig
    kind = "smolvla"
