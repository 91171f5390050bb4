"""``arfm eval``: success rates of a policy on a suite at one or more action-noise levels.

    arfm eval --suite SUITE (--reference expert|random | --checkpoint CKPT) --noise 0,0.1,0.2
              --episodes_per_task 50 --out DIR [--n_envs 10] [--workers 1]
              [--n_action_steps N] [--video_episodes K]

``--out`` is a folder, as everywhere in arfm (and lerobot-eval's --output_dir): the results go
to ``OUT/eval.json``, one runner result per noise level (see :mod:`arfm.eval.runner`), written
atomically (a temporary file renamed into place) after every level; videos to ``OUT/videos``
unless --video_dir says otherwise.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

from arfm import __version__
from arfm import config as cfg_io
from arfm.envs.suites import SUITES
from arfm.eval.config import RunnerConfig
from arfm.io import atomic_write_json

POLICIES = ("expert", "random")
RESULTS_FILE = "eval.json"
"""The results file in --out."""


@dataclass(frozen=True)
class EvalOptions:
    """What ``arfm eval`` evaluates and where it writes (the runner's settings are RunnerConfig's)."""

    out: str = ""
    """Output folder: the results in OUT/eval.json, videos (--video_episodes) in OUT/videos unless --video_dir is given."""
    reference: Literal[POLICIES] | None = None
    """A reference policy to evaluate: the scripted expert, or random (or give --checkpoint)."""
    checkpoint: str | None = None
    """A trained policy (pi0_mini, reinbot, lerobot:pi0|pi05|smolvla): the --out folder of `arfm train` (its newest checkpoint), a checkpoint folder (OUT/checkpoints/NNNNNN) or its pretrained_model; also a lerobot-train run or checkpoint."""
    device: str = "auto"
    """Torch device of a learned policy (auto: cuda when there is one, else cpu)."""
    noise: tuple[float, ...] = (0.0,)
    """Action-noise sigmas, comma-separated, one evaluation each (docs/benchmark.md)."""
    threads: int | None = None
    """CPU threads of PyTorch for the policy (none: the cores the load leaves free)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    cfg_io.add_arguments(parser, EvalOptions, EvalOptions(), required=("out",))
    cfg_io.add_arguments(
        parser,
        RunnerConfig,
        RunnerConfig(),
        skip={"noise_std"},  # --noise: one evaluation per sigma
        extra_help={
            "suite": f"One of: {', '.join(SUITES)}. Needed with --reference; default with "
            "--checkpoint: the suite (and tasks) the policy was trained on.",
            "image_size": "Default with --checkpoint: the policy's.",
            "video_dir": "Default: OUT/videos.",
        },
        no_default=("suite", "video_dir"),
    )


def build_policy(opts: EvalOptions, args: argparse.Namespace) -> tuple[Any, str, int | None]:
    """The policy to evaluate, a name for it, and the image size it expects (None: any).

    With a checkpoint and no --suite, ``args.suite`` and ``args.tasks`` become those of the
    policy's training data.
    """
    if (opts.reference is None) == (opts.checkpoint is None):
        both = " (not both)" if opts.reference is not None else ""
        raise ValueError(f"give either --reference expert|random or --checkpoint CKPT{both}")
    seed = getattr(args, "seed", RunnerConfig().seed)
    if opts.checkpoint is not None:
        from arfm.eval.loaders import load_checkpoint

        loaded = load_checkpoint(
            opts.checkpoint, device=opts.device, seed=seed,
            n_action_steps=getattr(args, "n_action_steps", None),
        )  # fmt: skip
        if not hasattr(args, "suite"):
            if loaded.suite is None:
                raise ValueError(
                    "--suite is needed: the checkpoint's training data does not say its suite"
                )
            args.suite = loaded.suite
            if getattr(args, "tasks", None) is None:
                args.tasks = loaded.tasks
        return loaded.policy, str(opts.checkpoint), loaded.image_size
    if not hasattr(args, "suite"):
        raise ValueError("--suite is needed with --reference")
    from arfm.eval.policies import ExpertPolicy, RandomPolicy

    if opts.reference == "expert":
        return ExpertPolicy(), "expert", None
    return RandomPolicy(seed=seed), "random", None


def run(args: argparse.Namespace) -> int:
    from arfm.eval.runner import Runner
    from arfm.io import check_writable
    from arfm.locks import OutputBusyError, OutputLock
    from arfm.threads import configure_threads

    try:
        opts = cfg_io.build(EvalOptions, args)
        if not opts.noise:
            raise ValueError("--noise needs at least one sigma, e.g. --noise 0,0.1")
        folder = Path(opts.out)
        if folder.suffix == ".json" or folder.is_file():
            raise ValueError(
                f"--out {folder}: --out is the output folder; the results are written to "
                f"OUT/{RESULTS_FILE} (give e.g. --out {folder.with_suffix('')})"
            )
        out = folder / RESULTS_FILE
        configure_threads(opts.threads)
        policy, name, policy_image_size = build_policy(opts, args)
        image_size = RunnerConfig().image_size if policy_image_size is None else policy_image_size
        config = cfg_io.build(
            RunnerConfig, args,
            {"noise_std": opts.noise[0], "image_size": image_size, "video_dir": str(folder / "videos")},
        )  # fmt: skip
        for sigma in opts.noise:
            replace(config, noise_std=sigma)  # validate every sigma before the first run
        check_writable(folder, out.name)
        if config.video_episodes:
            check_writable(config.video_dir, "videos")
        lock = OutputLock(out, "arfm eval", file=True).acquire()
    except (ValueError, FileNotFoundError, OutputBusyError) as err:
        print(f"arfm eval: error: {err}", file=sys.stderr)
        return 2
    runs = []
    with lock, Runner(config) as runner:
        for sigma in opts.noise:
            result = runner.run(policy, noise_std=sigma)
            runs.append(result)
            _print_run(result)
            payload = {
                "arfm_version": __version__,
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "suite": config.suite,
                "policy": name,
                "noise": list(opts.noise),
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
