"""`arfm train`: a preset, a dataset, a method, and any option of the run's configuration."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from arfm import config as cfg_io
from arfm.train.config import TrainConfig
from arfm.train.presets import DEFAULT_PRESETS, PRESETS, default_preset, for_lerobot, get_preset

#: Short options for the fields set most often: --steps is --run.steps, and so on; and LeRobot's
#: spellings (lerobot-train --dataset.root DIR, --policy.path DIR).
SHORTCUTS = {
    "--dataset": "data.dataset",
    "--dataset.root": "data.dataset",
    "--method": "objective.method",
    "--steps": "run.steps",
    "--seed": "run.seed",
    "--out": "run.out",
    "--batch_size": "data.batch_size",
    "--tasks": "data.tasks",
    "--episodes_per_task": "data.episodes_per_task",
    "--lam": "objective.solver.lam",
    "--policy.path": "lerobot.path",
}
POLICIES = ("pi0_mini", "lerobot:pi0", "lerobot:pi05", "lerobot:smolvla")


@dataclass(frozen=True)
class PolicyChoice:
    type: Literal[POLICIES] = "pi0_mini"
    """The policy to train, as lerobot-train's --policy.type: pi0_mini (built in; --method reinbot: its ReinboT variant; its options are --policy.*) or a LeRobot policy (with --policy.path DIR or a cached hub id for a pretrained one, or --lerobot.tiny true for a tiny offline one)."""


@dataclass(frozen=True)
class DatasetHub:
    repo_id: str = ""
    """A LeRobot dataset by its hub id, as lerobot-train names it, found offline in $HF_LEROBOT_HOME/ID or a hub cache (never downloaded; fetch it first with `hf download ID --repo-type dataset --local-dir $HF_LEROBOT_HOME/ID`); --dataset.root DIR, when given too, is its folder."""


@dataclass(frozen=True)
class TrainCommand:
    """How `arfm train` runs; the run itself is a TrainConfig (the other options)."""

    preset: Literal[tuple(PRESETS)] | None = None
    """Run preset: the values of every option below, which the options given override."""
    config_path: str = ""
    """Replay a saved run: its train_config.json (or the run folder holding it) instead of a preset, with the options given here applied on top (e.g. --out, --run.seed)."""
    resume: bool = False
    """Continue the run in --out exactly."""
    progress: bool = True
    """Show a progress bar."""
    policy: PolicyChoice = field(default_factory=PolicyChoice)
    dataset: DatasetHub = field(default_factory=DatasetHub)


COMMAND_OPTIONS = ("preset", "config_path", "resume", "progress")
COMMON_OPTIONS = ("policy.type", "dataset.repo_id")


def policy_kind(value: str) -> str:
    """--policy.type NAME -> lerobot.kind ("" for the built-in pi0_mini)."""
    return value.removeprefix("lerobot:").replace("pi0_mini", "")


def shown_preset(words: list[str]) -> str:
    """The preset whose values --help shows: the one ``--preset NAME`` names, else pi0_mini's
    default (an unknown name shows the default; parsing then says it is unknown)."""
    for i, word in enumerate(words):
        name = word.partition("=")[2] if word.startswith("--preset=") else None
        if word == "--preset" and i + 1 < len(words):
            name = words[i + 1]
        if name in PRESETS:
            return name
    return DEFAULT_PRESETS["pi0_mini"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from arfm.objectives.registry import method_names

    parser.formatter_class = argparse.ArgumentDefaultsHelpFormatter
    by_policy = (
        f"{DEFAULT_PRESETS['lerobot']} for a LeRobot policy, {DEFAULT_PRESETS['pi0_mini']} else"
    )
    shown = shown_preset(getattr(parser, "command_line", []))
    values = get_preset(shown)
    cfg_io.add_arguments(  # the preset's default depends on --policy.type (build_config)
        parser, TrainCommand, TrainCommand(), only=COMMAND_OPTIONS, no_default=("preset",),
        extra_help={"preset": f"(default: {by_policy})"},
    )  # fmt: skip
    short = parser.add_argument_group(
        f"common options (shortcuts of the dotted ones below; defaults: preset {shown}'s values, "
        "--preset NAME --help shows another's)"
    )
    cfg_io.add_arguments(short, TrainCommand, TrainCommand(), only=COMMON_OPTIONS)
    cfg_io.add_arguments(
        short, TrainConfig, values, only=set(SHORTCUTS.values()), aliases=SHORTCUTS,
        extra_help={"objective.method": f"One of: {', '.join(method_names())}."},
    )  # fmt: skip
    full = parser.add_argument_group(
        f"all options of the run (defaults: preset {shown}'s values, before a LeRobot policy's "
        "own lambda and optimiser)"
    )
    cfg_io.add_arguments(
        full, TrainConfig, values, skip={"preset", "lerobot.kind", *SHORTCUTS.values()}
    )


def build_config(args: argparse.Namespace) -> TrainConfig:
    """The preset with the options applied; a LeRobot policy first takes LeRobot's lambda (auto)
    and LeRobot's optimiser and schedule preset for it (--lerobot.optimizer_preset), which the
    options then override.
    The preset's schedule is fitted to the run's length, the length it started with on --resume."""
    command = cfg_io.build(TrainCommand, args)
    given = dict(vars(args))
    if "policy.type" in given:  # only when given: a replayed run keeps its own policy
        given["lerobot.kind"] = policy_kind(command.policy.type)
    if command.dataset.repo_id and "data.dataset" not in given:  # --dataset.root: its folder
        from arfm.hub import resolve_dataset

        given["data.dataset"] = str(resolve_dataset(command.dataset.repo_id))
    if command.config_path:
        return replayed_config(command, argparse.Namespace(**given))
    # --preset, or the default for the policy --policy.type names
    given["preset"] = command.preset or default_preset(given.get("lerobot.kind", ""))
    args = argparse.Namespace(**given)
    preset = get_preset(args.preset)
    config = cfg_io.apply_arguments(preset, args)
    if config.lerobot.kind:  # LeRobot's lambda, whatever the preset (options override it)
        preset = for_lerobot(preset)
        config = cfg_io.apply_arguments(preset, args)
    if config.lerobot.kind and config.lerobot.optimizer_preset:
        from arfm.policies.lerobot.factory import optimizer_preset
        from arfm.train.checkpoint import CONFIG_FILE, load_config
        from arfm.train.loop import default_out

        steps = config.run.steps
        saved = (Path(config.run.out) if config.run.out else default_out(config)) / CONFIG_FILE
        if command.resume and saved.is_file():
            steps = load_config(saved).run.steps
        values = optimizer_preset(config.lerobot, steps)
        preset = dataclasses.replace(preset, optim=dataclasses.replace(preset.optim, **values))
        config = cfg_io.apply_arguments(preset, args)
    return config


def replayed_config(command: TrainCommand, args: argparse.Namespace) -> TrainConfig:
    """--config_path: the saved configuration (every value it was trained with: the preset's,
    a LeRobot policy's lambda and optimiser) with the options given applied on top."""
    from arfm.train.checkpoint import CONFIG_FILE, load_config

    if command.preset:
        raise ValueError("give --preset or --config_path, not both (the file holds a whole run)")
    path = Path(command.config_path)
    if path.is_dir():
        path = path / CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(
            f"--config_path {command.config_path}: no such file; give a run's {CONFIG_FILE} or "
            "the run folder holding it"
        )
    return cfg_io.apply_arguments(load_config(path), args)


def resampled_note(config) -> str | None:
    """A note for a run that samples by advantage from a dataset `arfm resample` wrote, whose
    uniform draws are that sampler's already (None otherwise)."""
    from arfm.data.resample import RESAMPLE_FILE

    if config.data.sampling != "advantage" or not config.data.dataset:
        return None
    if not (Path(config.data.dataset) / RESAMPLE_FILE).is_file():
        return None
    return (
        f"{config.data.dataset} was resampled by advantage (arfm resample): uniform draws from it "
        "are the sampler's already, so advantage sampling on it samples twice, more sharply; fm "
        "on it is fm_adv, arfm arfm_adv"
    )


def run(args: argparse.Namespace) -> int:
    from arfm.io import SymlinkRefused
    from arfm.train.checkpoint import CheckpointWriteError
    from arfm.train.loop import Trainer, TrainingError

    try:
        command = cfg_io.build(TrainCommand, args)
        config = build_config(args)
        how = (
            f"from --config_path {command.config_path}"
            if command.config_path
            else "--preset"
            if command.preset
            else f"the default for {config.policy_name}"
        )
        print(f"arfm train: preset {config.preset} ({how})", file=sys.stderr)
        note = resampled_note(config)
        if note:
            print(f"arfm train: note: {note}", file=sys.stderr)
        trainer = Trainer(config, resume=command.resume, progress=command.progress)
        out = trainer.fit()
    except (
        TrainingError,
        ValueError,
        FileNotFoundError,
        SymlinkRefused,
        CheckpointWriteError,
    ) as err:
        print(f"arfm train: error: {err}", file=sys.stderr)
        return 2
    print(f"done: checkpoints and train_log.jsonl in {out}")
    return 0
