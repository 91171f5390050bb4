"""`arfm lerobot-plugin SRC DST`: a pretrained LeRobot pi0 / pi05 / smolvla folder, ready for
``lerobot-train --policy.path=DST`` with arfm's plugin (:mod:`arfm.policies.lerobot.plugin`)."""

from __future__ import annotations

import argparse
import sys

from arfm.core.alpha import AlphaSolverConfig
from arfm.objectives.registry import PLUGIN_METHODS

SOLVER = AlphaSolverConfig()  # the defaults, written once there


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.ArgumentDefaultsHelpFormatter
    parser.add_argument("src", help="pretrained LeRobot folder (config.json, model.safetensors)")
    parser.add_argument(
        "dst", help="new folder: SRC's files linked, config.json naming arfm_<type>"
    )
    parser.add_argument("--method", default="arfm", choices=PLUGIN_METHODS)
    parser.add_argument("--labels", default=None, help="dataset root with arfm_labels.parquet")
    parser.add_argument(
        "--lam", type=lam_value, default=SOLVER.lam,
        help="lambda of Algorithm 1, or auto (calibrated to --target_ess over the run)",
    )  # fmt: skip
    parser.add_argument(
        "--target_ess", type=float, default=SOLVER.target_ess,
        help="--lam auto: the ESS fraction of softmax(alpha R) an average batch gets",
    )  # fmt: skip


def lam_value(text: str):
    """--lam: a number or auto (the solver's own parser, so the spellings are train's)."""
    from arfm import config as cfg_io
    from arfm.core.alpha import AlphaSolverConfig

    return cfg_io.field_parser(AlphaSolverConfig, "lam")(text)


def run(args: argparse.Namespace) -> int:
    from arfm.policies.lerobot.plugin import convert

    if args.method != "fm" and not args.labels:
        print(f"arfm lerobot-plugin: error: --method {args.method} needs --labels DATA_ROOT "
              "(labelled with `arfm label --dataset DATA_ROOT`)", file=sys.stderr)  # fmt: skip
        return 2
    fields = {"arfm_method": args.method, "arfm_lam": args.lam, "arfm_target_ess": args.target_ess}
    if args.labels:
        fields["arfm_labels"] = args.labels
    try:
        dst = convert(args.src, args.dst, **fields)
    except (FileNotFoundError, FileExistsError, ValueError) as err:
        print(f"arfm lerobot-plugin: error: {err}", file=sys.stderr)
        return 2
    print(
        f"wrote {dst}; train with\n  lerobot-train --policy.path={dst} "
        "--policy.discover_packages_path=arfm.policies.lerobot.plugin "
        "--dataset.repo_id=REPO --dataset.root=DATA_ROOT ..."
    )
    return 0
