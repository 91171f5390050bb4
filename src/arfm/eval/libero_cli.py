"""`arfm libero`: a LeRobot policy on a LIBERO suite at several action-noise levels."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.ArgumentDefaultsHelpFormatter
    parser.add_argument("--checkpoint", required=True, help="LeRobot pretrained folder (arfm train "
                        "--policy lerobot:..., or lerobot-train's pretrained_model)")  # fmt: skip
    parser.add_argument("--suite", default="libero_10",
                        help="libero_spatial, libero_object, libero_goal, libero_10, libero_90")  # fmt: skip
    parser.add_argument("--noise", default="0", help="action-noise sigmas, comma-separated")
    parser.add_argument("--episodes", type=int, default=50, help="episodes per task")
    parser.add_argument("--seed", type=int, default=1000, help="first seed of the initial states")
    parser.add_argument("--n_envs", type=int, default=1, help="environments run in parallel")
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--out", default="runs/libero", help="folder for one JSON per sigma")


def run(args: argparse.Namespace) -> int:
    from arfm.eval.libero import LiberoUnavailable, check_libero, evaluate_libero
    from arfm.io import check_writable
    from arfm.locks import OutputBusyError, OutputLock

    try:
        check_libero()
        sigmas = [float(s) for s in args.noise.split(",") if s.strip()]
        check_writable(args.out, "the evaluation JSONs")
        with OutputLock(args.out, "arfm libero"):
            for sigma in sigmas:
                out = Path(args.out) / f"{args.suite}-noise{sigma:g}.json"
                r = evaluate_libero(args.checkpoint, args.suite, args.episodes, sigma, args.seed,
                                    args.n_envs, args.device, out)  # fmt: skip
                lo, hi = r["eval/sr_ci95"]
                print(f"sigma {sigma:g}: SR {r['eval/sr']:.3f} [{lo:.3f}, {hi:.3f}] -> {out}")
    except (LiberoUnavailable, ValueError, FileNotFoundError, OutputBusyError) as err:
        print(f"arfm libero: error: {err}", file=sys.stderr)
        return 2
    return 0
