"""Configs of the lerobot-train plugin: LeRobot's pi0 / pi05 / smolvla configs plus one nested
section, ``arfm`` (``--policy.arfm.method``, ``--policy.arfm.solver.lam``, ...: the same names as
``arfm train --objective.*``). Registered with LeRobot's config registry on import."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs import PreTrainedConfig
from lerobot.policies.pi0.configuration_pi0 import PI0Config
from lerobot.policies.pi05.configuration_pi05 import PI05Config
from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig

from arfm.core.settings import LEROBOT_SOLVER, AlphaSolverConfig
from arfm.io import read_json_object
from arfm.objectives.registry import get_method, method_names, plugin_method_error
from arfm.objectives.settings import RWRConfig

SECTION = "arfm"
CONFIG_FILE, TRAIN_CONFIG_FILE = "config.json", "train_config.json"  # LeRobot's names
PREFIX = "arfm_"  # the registered types: arfm_pi0, arfm_pi05, arfm_smolvla


@dataclass(frozen=True)
class PluginObjective:
    """The plugin's section (``--policy.arfm.*``): the objective, nested as arfm train's
    ``--objective.*``, and where its advantages come from."""

    method: str = "arfm"
    """A method of the registry available inside lerobot-train: fm (uniform), rwr (softmax(R / beta)) or arfm (softmax(alpha* R), alpha* per batch)."""
    labels: str | None = None
    """Dataset root holding arfm_labels.parquet (`arfm label --dataset ROOT`); rwr/arfm need it."""
    solver: AlphaSolverConfig = field(default_factory=lambda: LEROBOT_SOLVER)
    """Algorithm 1's settings (arfm): lam (default auto: calibrated over the run to target_ess, docs/algorithm.md; or a number), alpha_min, alpha_max, ..."""
    rwr: RWRConfig = field(default_factory=RWRConfig)
    """rwr's temperature."""
    tiny: bool = False
    """Build a tiny random model offline instead of the stock sizes (pi0/pi05; tests, laptops)."""

    def __post_init__(self) -> None:
        if self.method not in method_names("plugin"):
            raise ValueError(plugin_method_error("policy.arfm.method", self.method))

    def check_labels(self) -> None:
        """rwr and arfm need labels (checked by the policy config, not here: the section's
        defaults must build without them)."""
        if get_method(self.method).advantages and not self.labels:
            raise ValueError(
                f"policy.arfm.method={self.method} needs advantages: pass "
                "--policy.arfm.labels=DATA_ROOT (labelled with `arfm label --dataset DATA_ROOT`)"
            )

    def objective(self):
        """The :class:`arfm.train.config.ObjectiveConfig` this section trains with."""
        from arfm.train.config import ObjectiveConfig

        return ObjectiveConfig(method=self.method, solver=self.solver, rwr=self.rwr)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class _ArfmSection:
    arfm: PluginObjective = field(default_factory=PluginObjective)
    """arfm's objective and labels (--policy.arfm.method, --policy.arfm.labels, --policy.arfm.solver.lam, ...)."""

    def _check_arfm(self) -> None:
        self.arfm.check_labels()


@PreTrainedConfig.register_subclass("arfm_pi0")
@dataclass
class ArfmPI0Config(PI0Config, _ArfmSection):
    def __post_init__(self):
        super().__post_init__()
        self._check_arfm()


@PreTrainedConfig.register_subclass("arfm_pi05")
@dataclass
class ArfmPI05Config(PI05Config, _ArfmSection):
    def __post_init__(self):
        super().__post_init__()
        self._check_arfm()


@PreTrainedConfig.register_subclass("arfm_smolvla")
@dataclass
class ArfmSmolVLAConfig(SmolVLAConfig, _ArfmSection):
    def __post_init__(self):
        super().__post_init__()
        self._check_arfm()


def convert(src: str | Path, dst: str | Path, section: PluginObjective | None = None) -> Path:
    """Copy of the pretrained LeRobot folder ``src`` at ``dst`` whose config names the plugin
    type (``pi0`` -> ``arfm_pi0``) with ``section`` as its ``arfm`` section (default: the
    defaults); other files are symlinked. ``dst`` must not exist."""
    src, dst = Path(src), Path(dst)
    if not (src / "config.json").is_file():
        raise FileNotFoundError(f"{src} is not a LeRobot pretrained folder (no config.json)")
    if not any(src.glob("*.safetensors")):
        raise FileNotFoundError(f"{src} holds no weights (no model.safetensors)")
    config = read_json_object(src / "config.json")
    kind = config.get("type")
    if kind not in ("pi0", "pi05", "smolvla"):
        held = (
            "no LeRobot policy (its config.json has no type)"
            if kind is None
            else f"a {kind!r} policy"
        )
        raise ValueError(
            f"{src} holds {held}; the plugin wraps LeRobot's pi0, pi05 and smolvla (an arfm "
            "pi0_mini checkpoint trains with `arfm train` instead)"
        )
    section = PluginObjective(method="fm") if section is None else section
    from arfm.policies.lerobot.processor_check import check_processors

    check_processors(src)  # lerobot-train would build the copy's steps: none that runs code
    if dst.exists():
        raise FileExistsError(f"{dst} exists; choose a new folder")
    tmp = dst.with_name(f".{dst.name}.tmp-{os.getpid()}")
    tmp.mkdir(parents=True)
    try:
        for item in src.iterdir():
            if item.name != "config.json":
                (tmp / item.name).symlink_to(item.resolve())
        config.update(type=PREFIX + kind, **{SECTION: section.to_dict()})
        (tmp / "config.json").write_text(json.dumps(config, indent=2) + "\n")
        os.replace(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dst
