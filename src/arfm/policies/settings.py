"""The built-in policies' settings (``--policy.*``, ``--objective.recap.*``,
``--objective.reinbot.*``), importable without torch."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from arfm.core.settings import TimeDistribution

ObsMode = Literal["pixels", "state"]


@dataclass(frozen=True)
class Pi0MiniConfig:
    """Architecture and I/O of pi0_mini."""

    obs_mode: ObsMode = "state"
    """Observations the policy reads: 'pixels' (cameras + proprio) or 'state' (39-dim state + proprio)."""
    cameras: tuple[str, ...] = ("observation.images.corner", "observation.images.gripperPOV")
    """Camera keys read in pixels mode, each a [B, 3, S, S] float or [B, S, S, 3] uint8 image."""
    image_size: int = 64
    """Side S of the (square) camera images."""
    patch_size: int = 8
    """Side of the image patches that become tokens ((S / patch_size)^2 tokens per camera)."""
    state_key: str = "observation.state"
    """Key of the proprio state (hand xyz + gripper in Meta-World)."""
    state_dim: int = 4
    """Dimension of the proprio state."""
    env_state_key: str = "observation.environment_state"
    """Key of the full low-dimensional state read in state mode."""
    env_state_dim: int = 39
    """Dimension of the full low-dimensional state."""
    action_dim: int = 4
    """D_a: dimension of one action."""
    horizon: int = 50
    """H: length of the predicted action chunk."""
    n_action_steps: int = 10
    """Actions of each chunk executed before the policy is queried again."""
    max_text_tokens: int = 16
    """Instruction length in words (longer instructions are cut)."""
    width: int = 128
    """W: width of the prefix (VLM) stream."""
    expert_width: int = 128
    """E: width of the action expert stream."""
    depth: int = 4
    """Number of shared-attention layers."""
    heads: int = 4
    """N: attention heads (shared by both streams)."""
    head_dim: int = 32
    """d: width of one attention head."""
    mlp_ratio: float = 4.0
    """Hidden width of each MLP, as a multiple of its stream's width."""
    time_distribution: TimeDistribution = "beta"
    """Training time distribution: 'beta' (pi0's Beta(1.5, 1)) or 'uniform' (the paper's)."""
    num_inference_steps: int = 10
    """Euler steps from noise to actions at inference."""

    def __post_init__(self) -> None:
        if self.obs_mode not in ("pixels", "state"):
            raise ValueError(f"obs_mode must be 'pixels' or 'state', got {self.obs_mode!r}")
        if self.obs_mode == "pixels" and not self.cameras:
            raise ValueError("pixels mode needs at least one camera key in cameras")
        if self.image_size % self.patch_size:
            raise ValueError(
                f"image_size {self.image_size} must be a multiple of patch_size {self.patch_size}"
            )
        for name in ("image_size", "patch_size", "state_dim", "env_state_dim", "action_dim",
                     "horizon", "n_action_steps", "max_text_tokens", "width", "expert_width",
                     "depth", "heads", "head_dim", "num_inference_steps"):  # fmt: skip
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.n_action_steps > self.horizon:
            raise ValueError(
                f"n_action_steps ({self.n_action_steps}) cannot exceed horizon ({self.horizon})"
            )

    @property
    def noise_shape(self) -> tuple[int, int]:
        """[H, D_a]: the shape of one sample's flow noise."""
        return (self.horizon, self.action_dim)

    @property
    def normalized_keys(self) -> dict[str, int]:
        keys = {self.state_key: self.state_dim, "action": self.action_dim}
        if self.obs_mode == "state":
            keys[self.env_state_key] = self.env_state_dim
        return keys


@dataclass(frozen=True)
class RecapConfig:
    """What RECAP adds to pi0_mini: the improvement indicator, its dropout and the guidance."""

    positive_share: float = 0.3
    """Share of each task's training frames whose indicator is 1: eps_task is the (1 - share)-quantile of the task's advantages."""
    dropout: float = 0.3
    """Probability that a training sample's indicator is dropped (the unconditional model, for guidance)."""
    guidance: float = 1.0
    """Classifier-free guidance weight w at inference: v_u + w (v_c - v_u); 1 is the conditional model."""

    def __post_init__(self) -> None:
        if not 0 < self.positive_share < 1:
            raise ValueError(f"recap.positive_share must be in (0, 1), got {self.positive_share}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"recap.dropout must be in [0, 1), got {self.dropout}")
        if self.guidance != 1 and self.dropout == 0:
            raise ValueError(
                "recap.guidance other than 1 needs the unconditional model: set recap.dropout > 0"
            )


@dataclass(frozen=True)
class ReinboTConfig:
    """What ReinboT adds to pi0_mini: RTG tokens, the expectile regression, the fusion."""

    rtg_tokens: int = 1
    """K: learnable return-to-go query tokens in the action-expert stream."""
    expectile: float = 0.9
    """m of the expectile regression of the return-to-go (0.5: the mean; towards 1: a high return the data supports)."""
    rtg_loss_weight: float = 0.001
    """Weight of the return-to-go expectile loss, added to the flow-matching loss."""
    condition_on: Literal["label", "prediction"] = "label"
    """The return the actions are trained on: the sample's labelled one (teacher forcing) or the model's prediction (literal reading; adds nothing the observation does not). Inference uses the prediction."""
    detach_rtg: bool = True
    """With condition_on=prediction: fuse it without gradient, so that only the expectile loss trains the RTG head."""
    gate_init: float = 1.0
    """g of the tanh gate at initialisation, not 0 (the encoder's output layer starts at zero, so the policy starts as pi0_mini anyway)."""

    def __post_init__(self) -> None:
        if self.rtg_tokens < 1:
            raise ValueError(f"reinbot.rtg_tokens must be >= 1, got {self.rtg_tokens}")
        if not 0 < self.expectile < 1:
            raise ValueError(f"reinbot.expectile must be in (0, 1), got {self.expectile}")
        if not self.rtg_loss_weight >= 0:
            raise ValueError(f"reinbot.rtg_loss_weight must be >= 0, got {self.rtg_loss_weight}")
        if self.condition_on not in ("label", "prediction"):
            raise ValueError(
                f"reinbot.condition_on must be label or prediction, got {self.condition_on!r}"
            )
        if self.gate_init == 0:
            # A closed gate before a zero layer: neither gets a gradient, the fusion never opens.
            raise ValueError("reinbot.gate_init must not be 0 (the fusion would never open)")
