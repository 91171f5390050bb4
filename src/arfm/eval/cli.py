"""``arfm eval``: success rates of a policy on a suite at one or more action-noise levels.

    arfm eval --suite SUITE (--policy expert|random | --checkpoint CKPT) --noise 0,0.1,0.2
              --episodes_per_task 50 --out results.json [--n_envs 10] [--workers 1]
              [--n_action_steps N] [--videos K --video_dir DIR]

The results file holds one runner result per noise level (see :mod:`arfm.eval.runner`) and is
written atomically (a temporary file renamed into place).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from arfm import __version__
from arfm.config import comma_list, field_docs
from arfm.envs.suites import SUITES
from arfm.eval.config import RunnerConfig
from arfm.io import atomic_write_json

POLICIES = ("expert", "random")


def noise_list(text: str) -> tuple[float, ...]:
    """``"0,0.1"`` -> ``(0.0, 0.1)``."""
    try:
        values = tuple(float(v) for v in comma_list(text))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"--noise takes comma-separated numbers: {err}") from err
    if not values:
        raise argparse.ArgumentTypeError("--noise needs at least one sigma, e.g. --noise 0,0.1")
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    doc = field_docs(RunnerConfig)
    d = RunnerConfig()
    parser.add_argument(
        "--suite",
        default=None,
        metavar="SUITE",
        help=f"{doc['suite']} One of: {', '.join(SUITES)}. Default with --checkpoint: the suite "
        "(and tasks) the policy was trained on.",
    )
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument(
        "--policy", choices=POLICIES, help="A reference policy: the scripted expert, or random."
    )
    which.add_argument(
        "--checkpoint",
        metavar="CKPT",
        help="A trained policy: a checkpoint folder, or the --out folder of `arfm train`.",
    )
    parser.add_argument(
        "--loader",
        default="arfm",
        help="Checkpoint loader (arfm.eval.loaders.CHECKPOINT_LOADERS). Default arfm: any "
        "checkpoint of `arfm train` (pi0_mini, reinbot, lerobot:pi0|pi05|smolvla).",
    )
    parser.add_argument("--device", default="cpu", help="Torch device of a learned policy.")
    parser.add_argument(
        "--noise",
        type=noise_list,
        default=(0.0,),
        metavar="S1,S2",
        help="Action-noise sigmas, one evaluation each (docs/benchmark.md). Default 0.",
    )
    parser.add_argument(
        "--episodes_per_task",
        type=int,
        default=d.episodes_per_task,
        metavar="N",
        help=f"{doc['episodes_per_task']} Default {d.episodes_per_task}.",
    )
    parser.add_argument("--out", required=True, metavar="FILE", help="Results JSON to write.")
    parser.add_argument(
        "--tasks", type=comma_list, default=None, metavar="T1,T2", help=doc["tasks"]
    )
    parser.add_argument("--n_envs", type=int, default=None, metavar="N", help=doc["n_envs"])
    parser.add_argument(
        "--workers", type=int, default=d.workers, help=f"{doc['workers']} Default {d.workers}."
    )
    parser.add_argument(
        "--n_action_steps", type=int, default=None, metavar="N", help=doc["n_action_steps"]
    )
    parser.add_argument("--max_steps", type=int, default=None, metavar="N", help=doc["max_steps"])
    parser.add_argument(
        "--image_size",
        type=int,
        default=None,
        metavar="S",
        help=f"{doc['image_size']} Default: the policy's, else {d.image_size}.",
    )
    parser.add_argument("--seed", type=int, default=d.seed, help=f"{doc['seed']} Default {d.seed}.")
    parser.add_argument(
        "--threads", type=int, default=None, metavar="N",
        help="CPU threads of PyTorch for the policy (default: the cores the load leaves free)",
    )  # fmt: skip
    parser.add_argument("--videos", type=int, default=0, metavar="K", help=doc["video_episodes"])
    parser.add_argument("--video_dir", default=None, metavar="DIR", help=doc["video_dir"])


def build_policy(args: argparse.Namespace) -> tuple[Any, str, int | None]:
    """The policy to evaluate, a name for it, and the image size it expects (None: any).

    With a checkpoint and no --suite, ``args.suite`` and ``args.tasks`` become those of the
    policy's training data.
    """
    if args.checkpoint is not None:
        from arfm.eval.loaders import load_checkpoint

        loaded = load_checkpoint(
            args.checkpoint, loader=args.loader, device=args.device, seed=args.seed
        )
        if args.suite is None:
            if loaded.suite is None:
                raise ValueError(
                    "--suite is needed: the checkpoint's training data does not say its suite"
                )
            args.suite = loaded.suite
            args.tasks = args.tasks or loaded.tasks
        return loaded.policy, str(args.checkpoint), loaded.image_size
    if args.suite is None:
        raise ValueError("--suite is needed with --policy")
    from arfm.eval.policies import ExpertPolicy, RandomPolicy

    if args.policy == "expert":
        return ExpertPolicy(), "expert", None
    return RandomPolicy(seed=args.seed), "random", None


def run(args: argparse.Namespace) -> int:
    from arfm.eval.runner import Runner
    from arfm.io import check_writable
    from arfm.locks import OutputBusyError, OutputLock
    from arfm.threads import configure_threads

    out = Path(args.out)
    try:
        configure_threads(args.threads)
        if out.is_dir():
            raise ValueError(f"--out {out} is a directory; give the path of a JSON file")
        policy, name, policy_image_size = build_policy(args)
        image_size = args.image_size or policy_image_size or RunnerConfig().image_size
        config = RunnerConfig(
            suite=args.suite,
            tasks=args.tasks,
            episodes_per_task=args.episodes_per_task,
            noise_std=args.noise[0],
            n_action_steps=args.n_action_steps,
            max_steps=args.max_steps,
            n_envs=args.n_envs,
            workers=args.workers,
            image_size=image_size,
            seed=args.seed,
            video_episodes=args.videos,
            video_dir=args.video_dir,
        )
        for sigma in args.noise:
            replace(config, noise_std=sigma)  # validate every sigma before the first run
        check_writable(out.parent, out.name)
        if args.video_dir:
            check_writable(args.video_dir, "videos")
        lock = OutputLock(out, "arfm eval", file=True).acquire()
    except (ValueError, FileNotFoundError, OutputBusyError) as err:
        print(f"arfm eval: error: {err}", file=sys.stderr)
        return 2
    runs = []
    with lock, Runner(config) as runner:
        for sigma in args.noise:
            result = runner.run(policy, noise_std=sigma)
            runs.append(result)
            _print_run(result)
            payload = {
                "arfm_version": __version__,
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "suite": args.suite,
                "policy": name,
                "noise": list(args.noise),
                "runs": runs,
            }
            # Rewritten after every noise level, so a long evaluation keeps what it finished.
            atomic_write_json(out, payload)
    print(f"wrote {out}")
    return 0


def _print_run(result: dict[str, Any]) -> None:
    lo, hi = result["eval/sr_ci95"]
    print(
        f"noise {result['eval/noise_std']:g}: SR {result['eval/sr']:.3f} [{lo:.3f}, {hi:.3f}] "
        f"over {result['eval/n_episodes']} episodes, mean length {result['eval/mean_length']:.1f}"
        f" ({result['eval/seconds']:.1f} s)"
    )
    for task, r in result["eval/tasks"].items():
        tlo, thi = r["sr_ci95"]
        print(
            f"  {task:<30} SR {r['sr']:.2f} [{tlo:.2f}, {thi:.2f}]  length {r['mean_length']:.1f}"
        )
