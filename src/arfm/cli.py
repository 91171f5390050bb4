"""The ``arfm`` command: thin entry points over the library (docs/design.md).

Subcommands are registered in ``_SUBCOMMANDS``; each is a (help, add_arguments, run) triple, so
that a later stage (collect, label, train, eval, bench) adds one entry and nothing else here.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from arfm import __version__

Runner = Callable[[argparse.Namespace], int]


def _env_arguments(parser: argparse.ArgumentParser) -> None:
    del parser  # no options


def _env_run(args: argparse.Namespace) -> int:
    """Print what arfm runs on: versions and accelerators (useful before a GPU run)."""
    del args
    import importlib.metadata as md
    import platform

    import torch

    print(f"arfm {__version__} on Python {platform.python_version()} ({platform.machine()})")
    for package in ("torch", "lerobot", "metaworld", "mujoco", "transformers", "accelerate"):
        try:
            print(f"  {package:<13}{md.version(package)}")
        except md.PackageNotFoundError:
            print(f"  {package:<13}not installed")
    if torch.cuda.is_available():
        for i in range(torch.cuda.device_count()):
            props = torch.cuda.get_device_properties(i)
            print(f"  cuda:{i}       {props.name}, {props.total_memory / 2**30:.0f} GiB")
    else:
        print("  accelerator  none (CPU only)")
    return 0


def _lazy(module: str, prefix: str = "") -> tuple[Callable, Runner]:
    """(add_arguments, run) of a subcommand's CLI module (``<prefix>arguments`` and
    ``<prefix>run`` with a prefix), imported only when the command is built."""
    import importlib

    def add_arguments(parser: argparse.ArgumentParser) -> None:
        module_ = importlib.import_module(module)
        getattr(module_, f"{prefix}arguments" if prefix else "add_arguments")(parser)

    def run(args: argparse.Namespace) -> int:
        return getattr(importlib.import_module(module), f"{prefix}run")(args)

    return add_arguments, run


_SUBCOMMANDS: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None], Runner]] = {
    "env": ("show versions and accelerators arfm runs on", _env_arguments, _env_run),
    "demo": (
        "the main job end to end: collect, label, train fm / fm_oracle / fm_adv / arfm, report",
        *_lazy("arfm.bench.cli", "demo_"),
    ),
    "train": (
        "train a flow policy with fm, rwr, arfm, a sampler or a baseline",
        *_lazy("arfm.train.cli"),
    ),
    "bench": (
        "the paper's experiments (multi-task, perturbation, few-shot, continual, ablation) and sampling",
        *_lazy("arfm.bench.cli"),
    ),
    "label": (
        "label every frame of a dataset: dense rewards, return-to-go, advantages",
        *_lazy("arfm.rewards.cli"),
    ),
    "resample": (
        "copy a labelled dataset with its episodes repeated by advantage, for uniform samplers",
        *_lazy("arfm.data.cli"),
    ),
    "collect": (
        "record scripted Meta-World demonstrations as a LeRobotDataset",
        *_lazy("arfm.envs.cli"),
    ),
    "eval": (
        "success rates of a policy on a Meta-World suite under action noise",
        *_lazy("arfm.eval.cli"),
    ),
    "libero": (
        "success rates of a LeRobot policy on LIBERO under action noise (needs lerobot[libero])",
        *_lazy("arfm.eval.libero_cli"),
    ),
    "lerobot-plugin": (
        "prepare a pretrained LeRobot pi0/pi05/smolvla for lerobot-train with ARFM weights",
        *_lazy("arfm.policies.lerobot.cli"),
    ),
}


#: Subcommands that run the embedded Meta-World benchmark, whose simulator is the bench extra.
SIMULATOR_COMMANDS = ("demo", "bench", "collect", "eval")
SIMULATOR_PACKAGES = ("metaworld", "mujoco")


def missing_simulator(args: argparse.Namespace) -> list[str]:
    """The bench extra's packages that ``args``'s command needs and this environment lacks
    (found without importing them: MuJoCo must load after arfm.envs chose its GL backend)."""
    import importlib.util

    if args.command not in SIMULATOR_COMMANDS:
        return []
    if args.command == "bench" and (
        getattr(args, "dry_run", False) or getattr(args, "report_only", False)
    ):
        return []  # lists runs or tabulates finished ones: no episode is simulated
    return [name for name in SIMULATOR_PACKAGES if importlib.util.find_spec(name) is None]


def _chosen_command(argv: list[str] | None) -> str | None:
    """The subcommand named on the command line (its first word that is not an option)."""
    words = sys.argv[1:] if argv is None else argv
    return next((w for w in words if not w.startswith("-")), None)


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The ``arfm`` parser. Only the chosen command's options are built (importing its module and
    what that needs); the others are listed with their help line, so ``arfm CMD --help`` and a
    command's start pay for one command, not for torch, LeRobot and MuJoCo behind every other."""
    chosen = _chosen_command(argv)
    parser = argparse.ArgumentParser(
        prog="arfm",
        description=(
            "arfm: Adaptive Reinforced Flow Matching — offline-RL post-training of "
            "vision-language-action flow-matching policies."
        ),
    )
    parser.add_argument("--version", action="version", version=f"arfm {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (help_text, add_arguments, run) in _SUBCOMMANDS.items():
        # one spelling per option: no prefix of an option stands for it
        p = sub.add_parser(name, help=help_text, description=help_text, allow_abbrev=False)
        if name == chosen:
            # the words being parsed, for a help that depends on them (train: a preset's values)
            p.command_line = sys.argv[1:] if argv is None else list(argv)
            add_arguments(p)
            p.set_defaults(_run=run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    missing = missing_simulator(args)
    if missing:
        print(
            f"arfm {args.command}: error: this command runs the embedded Meta-World benchmark, "
            f"whose simulator is not installed ({', '.join(missing)}): pip install 'arfm[bench]'",
            file=sys.stderr,
        )
        return 2
    try:
        return args._run(args)
    except KeyboardInterrupt:  # Ctrl-C: a line, not a traceback (writes are atomic: no torn file)
        print(
            f"arfm {args.command}: interrupted; what it wrote is whole (files are written "
            "atomically): run it again, with --resume for train, to go on",
            file=sys.stderr,
        )
        return 130


if __name__ == "__main__":
    sys.exit(main())
