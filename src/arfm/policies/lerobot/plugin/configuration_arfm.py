"""Configs of the lerobot-train plugin: LeRobot's pi0 / pi05 / smolvla configs plus the
objective (``--policy.arfm_*``). Registered with LeRobot's config registry on import."""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from lerobot.configs import PreTrainedConfig
from lerobot.policies.pi0.configuration_pi0 import PI0Config
from lerobot.policies.pi05.configuration_pi05 import PI05Config
from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig

from arfm.core.alpha import AlphaSolverConfig
from arfm.objectives.registry import PLUGIN_METHODS

PREFIX = "arfm_"
_SOLVER = AlphaSolverConfig()  # the solver's defaults, written once there


@dataclass
class _ArfmFields:
    arfm_method: str = "arfm"
    """fm (uniform), rwr (softmax(R / beta)) or arfm (softmax(alpha* R), alpha* per batch)."""
    arfm_labels: str | None = None
    """Dataset root holding arfm_labels.parquet (`arfm label --dataset ROOT`); rwr/arfm need it."""
    arfm_lam: float | Literal["auto"] = _SOLVER.lam
    """lambda of Algorithm 1, or auto: calibrated over the run to the ESS fraction arfm_target_ess (docs/algorithm.md)."""
    arfm_target_ess: float = _SOLVER.target_ess
    """arfm_lam=auto: the ESS fraction of softmax(alpha R) that an average batch gets."""
    arfm_alpha_min: float = _SOLVER.alpha_min
    """Lower end of alpha's search interval."""
    arfm_alpha_max: float = _SOLVER.alpha_max
    """Upper end of alpha's search interval."""
    arfm_rwr_beta: float = 1.0
    """RWR temperature (rwr)."""
    arfm_tiny: bool = False
    """Build a tiny random model offline instead of the stock sizes (pi0/pi05; tests, laptops)."""

    def arfm_solver(self):
        """Algorithm 1's settings from the ``arfm_*`` fields (validated there)."""
        from arfm.core.alpha import AlphaSolverConfig

        return AlphaSolverConfig(
            lam=self.arfm_lam, alpha_min=self.arfm_alpha_min, alpha_max=self.arfm_alpha_max,
            target_ess=self.arfm_target_ess,
        )  # fmt: skip

    def _check_arfm(self) -> None:
        self.arfm_solver()
        if self.arfm_method not in PLUGIN_METHODS:
            raise ValueError(
                f"policy.arfm_method must be one of {', '.join(PLUGIN_METHODS)}, got "
                f"{self.arfm_method!r}"
            )
        if self.arfm_method != "fm" and not self.arfm_labels:
            raise ValueError(
                f"policy.arfm_method={self.arfm_method} needs advantages: pass "
                "--policy.arfm_labels=DATA_ROOT (labelled with `arfm label --dataset DATA_ROOT`)"
            )


@PreTrainedConfig.register_subclass("arfm_pi0")
@dataclass
class ArfmPI0Config(PI0Config, _ArfmFields):
    def __post_init__(self):
        super().__post_init__()
        self._check_arfm()


@PreTrainedConfig.register_subclass("arfm_pi05")
@dataclass
class ArfmPI05Config(PI05Config, _ArfmFields):
    def __post_init__(self):
        super().__post_init__()
        self._check_arfm()


@PreTrainedConfig.register_subclass("arfm_smolvla")
@dataclass
class ArfmSmolVLAConfig(SmolVLAConfig, _ArfmFields):
    def __post_init__(self):
        super().__post_init__()
        self._check_arfm()


def convert(src: str | Path, dst: str | Path, **fields) -> Path:
    """Copy of the pretrained LeRobot folder ``src`` at ``dst`` whose config names the plugin
    type (``pi0`` -> ``arfm_pi0``) with ``fields`` (``arfm_labels=...``); other files are
    symlinked. ``dst`` must not exist."""
    src, dst = Path(src), Path(dst)
    if not (src / "config.json").is_file():
        raise FileNotFoundError(f"{src} is not a LeRobot pretrained folder (no config.json)")
    config = json.loads((src / "config.json").read_text())
    kind = config.get("type")
    if kind not in ("pi0", "pi05", "smolvla"):
        raise ValueError(f"{src} holds a {kind!r} policy; the plugin wraps pi0, pi05 and smolvla")
    unknown = [k for k in fields if not k.startswith(PREFIX)]
    if unknown:
        raise ValueError(f"plugin fields start with {PREFIX!r}: {unknown}")
    if dst.exists():
        raise FileExistsError(f"{dst} exists; choose a new folder")
    tmp = dst.with_name(f".{dst.name}.tmp-{os.getpid()}")
    tmp.mkdir(parents=True)
    try:
        for item in src.iterdir():
            if item.name != "config.json":
                (tmp / item.name).symlink_to(item.resolve())
        config.update(type=PREFIX + kind, **fields)
        (tmp / "config.json").write_text(json.dumps(config, indent=2) + "\n")
        os.replace(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dst
