"""Configs of the lerobot-train plugin: LeRobot's pi0 / pi05 / smolvla configs plus one nested
section, ``arfm`` (``--policy.arfm.method``, ``--policy.arfm.solver.lam``, ...: the same names as
``arfm train --objective.*``). Registered with LeRobot's config registry on import.

Until 2026-12 the section was flat fields ``arfm_<name>``. An old flag on lerobot-train's command
line, or a ``--policy.path`` / ``--config_path`` whose config still holds them, stops it with the
new spelling or the command that rewrites the folder (:func:`refuse_before`, run on import);
``arfm lerobot-plugin --upgrade DIR`` rewrites it (:func:`upgrade`, :func:`migrate_flat`); arfm's
own loader stops the same way."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from lerobot.configs import PreTrainedConfig
from lerobot.policies.pi0.configuration_pi0 import PI0Config
from lerobot.policies.pi05.configuration_pi05 import PI05Config
from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig

from arfm.core.settings import LEROBOT_SOLVER, AlphaSolverConfig
from arfm.objectives.registry import PLUGIN_METHODS
from arfm.objectives.settings import RWRConfig

SECTION = "arfm"
CONFIG_FILE, TRAIN_CONFIG_FILE = "config.json", "train_config.json"  # LeRobot's names
PREFIX = "arfm_"  # the flat fields of before, see FLAT_FIELDS
# flat field of before -> its path in the section
FLAT_FIELDS: dict[str, tuple[str, ...]] = {
    "arfm_method": ("method",),
    "arfm_labels": ("labels",),
    "arfm_tiny": ("tiny",),
    "arfm_lam": ("solver", "lam"),
    "arfm_target_ess": ("solver", "target_ess"),
    "arfm_alpha_min": ("solver", "alpha_min"),
    "arfm_alpha_max": ("solver", "alpha_max"),
    "arfm_rwr_beta": ("rwr", "beta"),
}


@dataclass(frozen=True)
class PluginObjective:
    """The plugin's section (``--policy.arfm.*``): the objective, nested as arfm train's
    ``--objective.*``, and where its advantages come from."""

    method: Literal[PLUGIN_METHODS] = "arfm"
    """fm (uniform), rwr (softmax(R / beta)) or arfm (softmax(alpha* R), alpha* per batch)."""
    labels: str | None = None
    """Dataset root holding arfm_labels.parquet (`arfm label --dataset ROOT`); rwr/arfm need it."""
    solver: AlphaSolverConfig = field(default_factory=lambda: LEROBOT_SOLVER)
    """Algorithm 1's settings (arfm): lam (default auto: calibrated over the run to target_ess, docs/algorithm.md; or a number), alpha_min, alpha_max, ..."""
    rwr: RWRConfig = field(default_factory=RWRConfig)
    """rwr's temperature."""
    tiny: bool = False
    """Build a tiny random model offline instead of the stock sizes (pi0/pi05; tests, laptops)."""

    def __post_init__(self) -> None:
        if self.method not in PLUGIN_METHODS:
            raise ValueError(
                f"policy.arfm.method must be one of {', '.join(PLUGIN_METHODS)}, got "
                f"{self.method!r}"
            )

    def check_labels(self) -> None:
        """rwr and arfm need labels (checked by the policy config, not here: the section's
        defaults must build without them)."""
        if self.method != "fm" and not self.labels:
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


def migrate_flat(config: dict) -> dict:
    """A plugin config dict with the flat ``arfm_<name>`` fields of before moved into the
    section (a value already in the section wins); other keys are kept."""
    if not any(k in config for k in FLAT_FIELDS):
        return config
    out = {k: v for k, v in config.items() if k not in FLAT_FIELDS}
    section = json.loads(json.dumps(out.get(SECTION) or {}))  # a deep copy
    for flat, path in FLAT_FIELDS.items():
        if flat in config:
            node = section
            for key in path[:-1]:
                node = node.setdefault(key, {})
            node.setdefault(path[-1], config[flat])
    out[SECTION] = section
    return out


def new_spelling(flag: str) -> str | None:
    """``--policy.arfm_lam=auto`` -> ``--policy.arfm.solver.lam=auto`` (None: not an old flag)."""
    name, eq, value = flag.partition("=")
    path = FLAT_FIELDS.get(name.removeprefix("--policy."))
    if not name.startswith("--policy.") or path is None:
        return None
    return f"--policy.{SECTION}.{'.'.join(path)}{eq}{value}"


def _flat_files(path: str) -> list[Path]:
    """The configs under ``path`` (a folder or a JSON file) that still hold flat fields."""
    p = Path(path)
    candidates = [p] if p.suffix == ".json" else [p / CONFIG_FILE, p / TRAIN_CONFIG_FILE]
    found = []
    for file in candidates:
        try:
            data = json.loads(file.read_text())
        except (OSError, ValueError):
            continue
        section = data.get("policy", {}) if file.name == TRAIN_CONFIG_FILE else data
        if isinstance(section, dict) and any(k in section for k in FLAT_FIELDS):
            found.append(file)
    return found


def flat_layout(argv: list[str]) -> str | None:
    """What in ``argv`` (lerobot-train's arguments) is of the flat layout of before, with its
    fix: flat ``--policy.arfm_<name>`` flags, a ``--policy.path`` / ``--config_path`` whose config
    holds the flat fields (None: nothing)."""
    renamed = ((a, new_spelling(a)) for a in argv)
    lines = [f"  {old}  ->  {new}" for old, new in renamed if new is not None]
    for arg in argv:
        name, _, value = arg.partition("=")
        if name in ("--policy.path", "--config_path") and value:
            for file in _flat_files(value):
                lines.append(f"  {file} holds them: run  arfm lerobot-plugin --upgrade {value}")
    if not lines:
        return None
    return (
        "arfm's lerobot-train plugin nests its options under --policy.arfm (as arfm train's "
        "--objective.*) instead of the flat --policy.arfm_<name> of before:\n" + "\n".join(lines)
    )


def refuse_before(argv: list[str]) -> None:
    """Stop with :func:`flat_layout`'s fix (run on import: lerobot-train reads its arguments
    before it imports the plugin)."""
    problem = flat_layout(argv)
    if problem:
        raise SystemExit(problem)


def upgrade(folder: str | Path) -> list[Path]:
    """Rewrite the flat fields of ``folder``'s config.json and train_config.json (a converted
    folder, a lerobot-train checkpoint's pretrained_model) into the section, atomically; the
    files rewritten (none: already in today's layout)."""
    from arfm.io import atomic_write_json

    folder = Path(folder)
    if not (folder / CONFIG_FILE).is_file():
        raise FileNotFoundError(f"{folder} holds no {CONFIG_FILE}")
    done = []
    for file in _flat_files(str(folder)):
        data = json.loads(file.read_text())
        if file.name == TRAIN_CONFIG_FILE:
            data["policy"] = migrate_flat(data["policy"])
        else:
            data = migrate_flat(data)
        atomic_write_json(file, data)
        done.append(file)
    return done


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
    config = json.loads((src / "config.json").read_text())
    kind = config.get("type")
    if kind not in ("pi0", "pi05", "smolvla"):
        raise ValueError(f"{src} holds a {kind!r} policy; the plugin wraps pi0, pi05 and smolvla")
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
