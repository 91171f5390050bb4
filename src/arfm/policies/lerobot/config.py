"""Which LeRobot policy to train and how to build it (imports nothing of lerobot: cheap)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

KINDS: tuple[str, ...] = ("pi0", "pi05", "smolvla")
Kind = Literal["", "pi0", "pi05", "smolvla"]


@dataclass(frozen=True)
class LeRobotConfig:
    """A LeRobot flow policy in arfm's loop (``arfm train --policy.type lerobot:pi0 --policy.path DIR``)."""

    kind: Kind = ""
    """pi0, pi05 or smolvla (empty: train the built-in pi0_mini instead)."""
    path: str = ""
    """A pretrained LeRobot policy: its folder (config.json, model.safetensors, processors), an
    arfm or lerobot-train run or checkpoint folder (its newest pretrained_model), or a hub id
    found in the local hub cache (lerobot/smolvla_base; never downloaded); empty: random initial
    weights."""
    tiny: bool = False
    """Random initial weights of a tiny model built offline (tests, laptops); needs path empty."""
    tokenizer: str = ""
    """A tokenizer replacing the hub tokenizer named by the processors: a local folder, or a hub id in the local cache (offline runs)."""
    chunk_size: int | None = None
    """Action chunk length H (none: the checkpoint's, or 50 for new models)."""
    n_action_steps: int | None = None
    """Actions executed per chunk at evaluation (none: the checkpoint's / chunk_size)."""
    rename_map: str = ""
    """Dataset key -> policy key renames, "data_key=policy_key,..." (cameras named differently)."""
    optimizer_preset: bool = True
    """Use the policy's LeRobot optimiser and schedule preset (lr, betas, weight decay, clip,
    warm-up, decay) for options not given on the command line."""
    dtype: Literal["float32", "bfloat16"] = "float32"
    """Parameter dtype LeRobot builds the model in (bfloat16 halves memory; autocast is
    --run.mixed_precision)."""
    gradient_checkpointing: bool = False
    """Recompute activations in the backward pass (less memory, ~30% slower)."""

    def __post_init__(self) -> None:
        if self.kind and self.kind not in KINDS:
            raise ValueError(f"lerobot.kind must be one of {KINDS}, got {self.kind!r}")
        if self.tiny and self.path:
            raise ValueError("lerobot.tiny builds a new random model: leave lerobot.path empty")
        if (self.path or self.tiny) and not self.kind:
            raise ValueError(
                "set the policy kind: --policy.type lerobot:pi0|lerobot:pi05|lerobot:smolvla"
            )
        for value, name in (
            (self.chunk_size, "chunk_size"),
            (self.n_action_steps, "n_action_steps"),
        ):
            if value is not None and value < 1:
                raise ValueError(f"lerobot.{name} must be >= 1, got {value}")
        self.renames()

    def renames(self) -> dict[str, str]:
        out = {}
        for item in filter(None, (s.strip() for s in self.rename_map.split(","))):
            key, sep, value = item.partition("=")
            if not sep or not key or not value:
                raise ValueError(
                    f"lerobot.rename_map entries are data_key=policy_key, got {item!r}"
                )
            out[key.strip()] = value.strip()
        return out
