"""The configuration of a training run: frozen dataclasses nested by concern (docs/design.md).

Every leaf is an ``arfm train`` option (``--optim.lr 1e-4``, ``--objective.solver.lam 5e-3``),
documented by the string under it. Presets (:mod:`arfm.train.presets`) fill in whole runs.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

from arfm.core.settings import AlphaSolverConfig
from arfm.data.config import TARGET_SHARE
from arfm.objectives.registry import get_method, method_names
from arfm.objectives.settings import ARFMConfig, RWRConfig
from arfm.policies.lerobot.config import LeRobotConfig
from arfm.policies.settings import Pi0MiniConfig, RecapConfig, ReinboTConfig
from arfm.train.tracking import WandbConfig

if TYPE_CHECKING:
    from arfm.objectives.base import Objective


@dataclass(frozen=True)
class DataConfig:
    """What to train on."""

    dataset: str = ""
    """Root folder of the LeRobotDataset v3.0 (labelled with `arfm label` for rwr/arfm/reinbot); --dataset.root is LeRobot's spelling, and --dataset.repo_id ID finds a downloaded one offline."""
    tasks: tuple[str, ...] = ()
    """Train on these tasks only (instructions or task indices, comma-separated; empty = all)."""
    episodes_per_task: int | None = None
    """k: the first k episodes of each task (few-shot protocols; none = all)."""
    profiles: tuple[str, ...] = ()
    """Train on the episodes of these recorded corruption profiles only (comma-separated names, e.g. clean,pauses; empty = all; fm_oracle sets clean,pauses)."""
    batch_size: int = 16
    """Samples per step and process (the global batch is this times the number of processes)."""
    sampling: Literal["uniform", "advantage"] = "uniform"
    """uniform: every frame once per epoch (the paper); advantage: frames drawn with probability proportional to exp(R* / sampling_temperature), each task keeping its share of the frames (needs labels)."""
    sampling_temperature: float | Literal["auto"] = 1.0
    """Temperature of advantage sampling, in units of the (standardised) advantage; auto: the temperature at which the sampler draws from sampling_target_share of the frames (docs/algorithm.md)."""
    sampling_target_share: float = TARGET_SHARE
    """sampling_temperature auto: the effective share of the frames, 1 / (N sum p_i^2), the sampler draws from (1: uniform); the default is the share measured best on both bench suites (docs/algorithm.md)."""
    sampling_unit: Literal["frame", "episode"] = "frame"
    """The advantage a frame is drawn by: its own R*, or the mean R* of its episode."""
    augment: bool = True
    """The paper's image augmentation (docs/benchmark.md) in pixels mode (brightness, contrast, saturation, hue, sharpness)."""
    camera_memory_gb: float = 16.0
    """Decode all camera frames up front when they take at most this many GiB, else batch by batch (0: always by batch)."""

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ValueError(f"data.batch_size must be >= 1, got {self.batch_size}")
        if self.episodes_per_task is not None and self.episodes_per_task < 1:
            raise ValueError(f"data.episodes_per_task must be >= 1, got {self.episodes_per_task}")
        if self.sampling not in ("uniform", "advantage"):
            raise ValueError(f"data.sampling must be uniform or advantage, got {self.sampling!r}")
        if self.sampling_unit not in ("frame", "episode"):
            raise ValueError(
                f"data.sampling_unit must be frame or episode, got {self.sampling_unit!r}"
            )
        if not 0.0 < self.sampling_target_share <= 1.0:
            raise ValueError(
                f"data.sampling_target_share must be in (0, 1], got {self.sampling_target_share}"
            )
        if self.sampling_temperature != "auto" and not (
            self.sampling_temperature > 0 and math.isfinite(self.sampling_temperature)
        ):
            raise ValueError(
                f"data.sampling_temperature must be auto or a finite number > 0, got "
                f"{self.sampling_temperature}"
            )
        if not self.camera_memory_gb >= 0:
            raise ValueError(f"data.camera_memory_gb must be >= 0, got {self.camera_memory_gb}")


@dataclass(frozen=True)
class OptimConfig:
    """AdamW with cosine decay after a linear warm-up (paper Table "Training hyperparameters")."""

    lr: float = 2.5e-5
    """Peak learning rate."""
    final_lr: float = 2.5e-6
    """Learning rate at the end of the cosine decay (kept afterwards)."""
    warmup_steps: int = 1000
    """Linear warm-up steps from 0 to the peak."""
    decay_steps: int = 30000
    """Steps of the cosine decay from the peak to final_lr (counted from step 0, as LeRobot)."""
    beta1: float = 0.9
    """AdamW beta1."""
    beta2: float = 0.95
    """AdamW beta2."""
    eps: float = 1e-8
    """AdamW epsilon."""
    weight_decay: float = 1e-10
    """AdamW weight decay."""
    grad_clip: float = 10.0
    """Clip the global gradient norm to this (<= 0: no clipping)."""
    ema_decay: float | None = None
    """Keep an exponential moving average of the weights with this decay (none = off; warmed up: update n uses min(decay, (1+n)/(10+n))); eval uses it."""

    def __post_init__(self) -> None:
        if not self.lr > 0 or self.final_lr < 0:
            raise ValueError(
                f"optim.lr must be > 0 and final_lr >= 0, got {self.lr}, {self.final_lr}"
            )
        if self.warmup_steps < 0 or self.decay_steps < 1:
            raise ValueError("optim.warmup_steps must be >= 0 and optim.decay_steps >= 1")
        if self.ema_decay is not None and not 0 < self.ema_decay < 1:
            raise ValueError(f"optim.ema_decay must be in (0, 1), got {self.ema_decay}")
        for name in ("beta1", "beta2"):
            if not 0 <= getattr(self, name) < 1:
                raise ValueError(f"optim.{name} must be in [0, 1), got {getattr(self, name)}")


@dataclass(frozen=True)
class ObjectiveConfig:
    """How the per-sample flow-matching losses are weighted, and what is added to them."""

    method: str = "arfm"
    """A method of the registry (arfm.objectives.registry): fm (pi0: uniform), fm_oracle (fm on the clean and pauses demonstrations only: an oracle reference that needs recorded corruption profiles), rwr (softmax(R / beta)), arfm (softmax(alpha* R), adaptive), reinbot (uniform, plus ReinboT's return-to-go head and gated fusion) or recap (uniform, the actions conditioned on an improvement indicator from the advantages)."""
    solver: AlphaSolverConfig = field(default_factory=AlphaSolverConfig)
    """Algorithm 1's settings (arfm)."""
    rwr: RWRConfig = field(default_factory=RWRConfig)
    """rwr's temperature."""
    arfm: ARFMConfig = field(default_factory=ARFMConfig)
    """arfm's settings beside Algorithm 1's."""
    reinbot: ReinboTConfig = field(default_factory=ReinboTConfig)
    """ReinboT's RTG tokens, expectile regression and fusion (reinbot)."""
    recap: RecapConfig = field(default_factory=RecapConfig)
    """RECAP's improvement indicator, its dropout and the guidance weight (recap)."""

    def __post_init__(self) -> None:
        if self.method not in method_names():
            raise ValueError(
                f"objective.method must be one of {', '.join(method_names())}, got {self.method!r}"
            )

    def build(self) -> Objective:
        return get_method(self.method).build(self)


@dataclass(frozen=True)
class RunConfig:
    """Length, seed, outputs."""

    steps: int = 1000
    """Optimisation steps."""
    seed: int = 0
    """Seed of the initial weights, the batch order, the noise and the flow times."""
    out: str = ""
    """Output folder (logs, checkpoints); default runs/<preset>-<method>-seed<seed>."""
    init_from: str = ""
    """Start from the weights of this pi0_mini run (its folder, one of its checkpoints or a checkpoint's pretrained_model; its EMA weights where it kept them, the ones it is evaluated with) instead of a fresh initialisation: fine-tuning, as a continual-learning stage does; the optimiser, schedule and EMA start afresh, the normalisation statistics are this dataset's (as LeRobot's fine-tuning does). Empty: from scratch."""
    save_every: int = 500
    """Write a checkpoint every this many steps (and at the end)."""
    log_every: int = 1
    """Append a line to train_log.jsonl every this many steps."""
    threads: int | None = None
    """CPU threads of PyTorch in this process (none: as many cores as the load leaves free, see arfm.threads; a resumed run keeps the count it started with)."""
    mixed_precision: Literal["auto", "no", "bf16"] = "auto"
    """bf16 autocast: auto = on a GPU only."""
    tensorboard: bool = False
    """Also write TensorBoard event files to OUT/tensorboard (needs the tensorboard package: pip install tensorboard)."""

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"run.steps must be >= 1, got {self.steps}")
        if self.save_every < 1 or self.log_every < 1:
            raise ValueError("run.save_every and run.log_every must be >= 1")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"run.threads must be >= 1, got {self.threads}")


_FITTED = {"recap": "per-task indicator thresholds", "reinbot": "return normalisation"}
"""What a conditioned baseline fits on the training selection before it trains."""


@dataclass(frozen=True)
class TrainConfig:
    """A whole training run."""

    preset: str = "custom"
    """Name of the preset this run started from."""
    policy: Pi0MiniConfig = field(default_factory=Pi0MiniConfig)
    """The pi0_mini architecture (reinbot adds objective.reinbot to it)."""
    lerobot: LeRobotConfig = field(default_factory=LeRobotConfig)
    """A LeRobot pi0 / pi05 / smolvla to train instead of pi0_mini (--policy.type lerobot:KIND)."""
    data: DataConfig = field(default_factory=DataConfig)
    """Dataset and batches."""
    optim: OptimConfig = field(default_factory=OptimConfig)
    """Optimiser and schedule."""
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    """Training objective."""
    run: RunConfig = field(default_factory=RunConfig)
    """Length, seed, outputs."""
    wandb: WandbConfig = field(default_factory=WandbConfig)
    """Weights & Biases logging (lerobot-train's --wandb.* options)."""

    def __post_init__(self) -> None:
        spec = get_method(self.objective.method)
        if spec.data:  # the method's sampler (fm_adv, arfm_adv), in the config it records
            object.__setattr__(self, "data", dataclasses.replace(self.data, **dict(spec.data)))
        if spec.profiles and self.data.profiles not in ((), spec.profiles):
            raise ValueError(
                f"--method {spec.name} trains on the profiles {','.join(spec.profiles)}; "
                f"--data.profiles {','.join(self.data.profiles)} contradicts it (use --method fm "
                "with --data.profiles for another selection)"
            )
        if spec.policy in ("recap", "reinbot") and self.data.sampling == "advantage":
            raise ValueError(
                f"--method {spec.name} takes the quality signal as its input and fits its "
                f"{_FITTED[spec.policy]} on the training frames drawn uniformly: --data.sampling "
                "advantage would train it on another distribution than the one it fitted (use "
                "--data.sampling uniform, the default)"
            )
        if self.lerobot.kind and not spec.lerobot:
            raise ValueError(
                f"--method {spec.name} trains pi0_mini's {spec.policy} variant; with --policy.type "
                f"lerobot:* use {', '.join(method_names('lerobot'))}"
            )

    @property
    def profiles(self) -> tuple[str, ...]:
        """The corruption profiles the run trains on (() = all episodes)."""
        return get_method(self.objective.method).profiles or self.data.profiles

    @property
    def policy_name(self) -> str:
        """pi0_mini, reinbot (its variant) or lerobot:<kind>."""
        if self.lerobot.kind:
            return f"lerobot:{self.lerobot.kind}"
        return get_method(self.objective.method).policy
