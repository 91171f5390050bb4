"""`arfm train`: a preset, a dataset, a method, and any option of the run's configuration."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from arfm import config as cfg_io
from arfm.train.config import TrainConfig
from arfm.train.presets import DEFAULT_PRESETS, PRESETS, default_preset, for_lerobot, get_preset

#: Short options for the fields set most often: --steps is --run.steps, and so on.
SHORTCUTS = {
    "dataset": "data.dataset",
    "method": "objective.method",
    "steps": "run.steps",
    "seed": "run.seed",
    "out": "run.out",
    "batch_size": "data.batch_size",
    "tasks": "data.tasks",
    "episodes_per_task": "data.episodes_per_task",
    "lam": "objective.solver.lam",
    "policy.path": "lerobot.path",
}
#: Further spellings of a shortcut: LeRobot's (lerobot-train --dataset.root DIR).
SPELLINGS = {"dataset": ("--dataset.root",)}
POLICIES = ("pi0_mini", "lerobot:pi0", "lerobot:pi05", "lerobot:smolvla")


def policy_kind(value: str) -> str:
    """--policy.type NAME -> lerobot.kind ("" for the built-in pi0_mini)."""
    if value not in POLICIES:
        raise argparse.ArgumentTypeError(f"--policy.type must be one of {', '.join(POLICIES)}")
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
    parser.formatter_class = argparse.ArgumentDefaultsHelpFormatter
    by_policy = (
        f"{DEFAULT_PRESETS['lerobot']} for a LeRobot policy, {DEFAULT_PRESETS['pi0_mini']} else"
    )
    shown = shown_preset(getattr(parser, "command_line", []))
    values = get_preset(shown)
    parser.add_argument(  # no default here: it depends on --policy.type (preset_name)
        "--preset", default=argparse.SUPPRESS,
        help=f"run preset: {', '.join(PRESETS)} (default: {by_policy})",
    )  # fmt: skip
    parser.add_argument(
        "--config_path", default=argparse.SUPPRESS, metavar="FILE",
        help="replay a saved run: its train_config.json (or the run folder holding it) instead "
        "of a preset, with the options given here applied on top (e.g. --out, --run.seed)",
    )  # fmt: skip
    parser.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    parse_bool, _ = cfg_io.leaf_parser(bool)
    parser.add_argument(
        "--progress", type=parse_bool, nargs="?", const=True, default=True, metavar="BOOL",
        help="show a progress bar",
    )  # fmt: skip
    short = parser.add_argument_group(
        f"common options (shortcuts of the dotted ones below; defaults: preset {shown}'s values, "
        "--preset NAME --help shows another's)"
    )
    short.add_argument(
        "--policy.type", dest="lerobot.kind", type=policy_kind,
        default=argparse.SUPPRESS, metavar="|".join(POLICIES),
        help="the policy to train, as lerobot-train's --policy.type: pi0_mini (built in; "
        "--method reinbot: its ReinboT variant; its options are --policy.*) or a LeRobot policy "
        "(with --policy.path DIR or a cached hub id for a pretrained one, or --lerobot.tiny true "
        "for a tiny offline one); default pi0_mini",
    )  # fmt: skip
    helps = {name: doc for name, _, doc in cfg_io.iter_leaves(TrainConfig)}
    parsers = {name: cfg_io.leaf_parser(tp) for name, tp, _ in cfg_io.iter_leaves(TrainConfig)}
    from arfm.objectives.registry import method_names

    helps["objective.method"] += f" One of: {', '.join(method_names())}."
    for short_name, dotted in SHORTCUTS.items():
        parse, metavar = parsers[dotted]
        short.add_argument(
            f"--{short_name}", *SPELLINGS.get(short_name, ()), f"--{dotted}", dest=dotted,
            type=parse, metavar=metavar, default=argparse.SUPPRESS,
            help=f"{helps[dotted]} (default: {cfg_io.shown(cfg_io.get_path(values, dotted))})"
            .replace("%", "%%"),
        )  # fmt: skip
    short.add_argument(
        "--dataset.repo_id", dest="dataset_repo_id", default=argparse.SUPPRESS, metavar="ID",
        help="a LeRobot dataset by its hub id, as lerobot-train names it, found offline in "
        "$HF_LEROBOT_HOME/ID or a hub cache (never downloaded; fetch it first with `hf download "
        "ID --repo-type dataset --local-dir $HF_LEROBOT_HOME/ID`); --dataset.root DIR, when "
        "given too, is its folder",
    )  # fmt: skip
    full = parser.add_argument_group(
        f"all options of the run (defaults: preset {shown}'s values, before a LeRobot policy's "
        "own lambda and optimiser)"
    )
    cfg_io.add_arguments(
        full, TrainConfig, values, skip={"preset", "lerobot.kind", *SHORTCUTS.values()}
    )


def preset_name(args: argparse.Namespace) -> str:
    """--preset, or the default for the policy it names (--policy.type)."""
    return getattr(args, "preset", None) or default_preset(getattr(args, "lerobot.kind", ""))


def build_config(args: argparse.Namespace) -> TrainConfig:
    """The preset with the options applied; a LeRobot policy first takes LeRobot's lambda (auto)
    and LeRobot's optimiser and schedule preset for it (--lerobot.optimizer_preset), which the
    options then override.
    The preset's schedule is fitted to the run's length, the length it started with on --resume."""
    repo_id = getattr(args, "dataset_repo_id", None)
    if repo_id and not hasattr(args, "data.dataset"):  # --dataset.root names the folder itself
        from arfm.hub import resolve_dataset

        args = argparse.Namespace(**vars(args), **{"data.dataset": str(resolve_dataset(repo_id))})
    if hasattr(args, "config_path"):
        return replayed_config(args)
    args = argparse.Namespace(**{**vars(args), "preset": preset_name(args)})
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
        if getattr(args, "resume", False) and saved.is_file():
            steps = load_config(saved).run.steps
        values = optimizer_preset(config.lerobot, steps)
        preset = dataclasses.replace(preset, optim=dataclasses.replace(preset.optim, **values))
        config = cfg_io.apply_arguments(preset, args)
    return config


def replayed_config(args: argparse.Namespace) -> TrainConfig:
    """--config_path: the saved configuration (every value it was trained with: the preset's,
    a LeRobot policy's lambda and optimiser) with the options given applied on top."""
    from arfm.train.checkpoint import CONFIG_FILE, load_config

    if hasattr(args, "preset"):
        raise ValueError("give --preset or --config_path, not both (the file holds a whole run)")
    path = Path(args.config_path)
    if path.is_dir():
        path = path / CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(
            f"--config_path {args.config_path}: no such file; give a run's {CONFIG_FILE} or the "
            "run folder holding it"
        )
    return cfg_io.apply_arguments(load_config(path), args)


def run(args: argparse.Namespace) -> int:
    from arfm.io import SymlinkRefused
    from arfm.train.checkpoint import CheckpointWriteError
    from arfm.train.loop import Trainer, TrainingError

    try:
        config = build_config(args)
        how = (
            f"from --config_path {args.config_path}"
            if hasattr(args, "config_path")
            else "--preset"
            if hasattr(args, "preset")
            else f"the default for {config.policy_name}"
        )
        print(f"arfm train: preset {config.preset} ({how})", file=sys.stderr)
        trainer = Trainer(config, resume=args.resume, progress=args.progress)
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
