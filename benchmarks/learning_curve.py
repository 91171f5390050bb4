"""Learning curve of pi0_mini: success rate at sigma = 0 against training steps, per method.

    .venv/bin/python benchmarks/learning_curve.py --dataset runs/bench12/data/goal --suite goal \
        --methods fm,fm_oracle,rwr,arfm,fm+adv --seeds 0,1,2 --steps 1000,2000,4000 --out runs/lc

A method is a registry name (fm, fm_oracle, rwr, arfm, fm_adv, reinbot, ...), optionally with
``+adv``: the same objective on batches drawn by advantage sampling (``--data.sampling
advantage``, episode unit, temperature ``--temperature``), or with ``@SHARE``: a sampler method
(fm_adv, arfm_adv) at another target share of the frames (``--data.sampling_target_share``), e.g.
``fm_adv@0.15``. ``--lam`` is ARFM's lambda (10: the bench presets'), ``--n_action_steps`` the
actions executed per predicted chunk.

What it is for: choosing the bench's training length, pi0_mini's state-mode settings and the
sampler's target share on evaluation states the bench does not use, i.e. a length at which
``fm`` has stopped improving and the oracle (``fm_oracle``: fm on the clean and pauses demonstrations only) is well
above it, with the spread between training seeds shown.

How: one run per (method, seed), trained with a flat learning rate after the warm-up and an EMA
of the weights, so that the checkpoint at step s *is* a run of s steps with these settings (with a
cosine schedule over the longest run, an early checkpoint would be a different run from a short
one). Runs grow stage by stage: every (method, seed) to the first length, each evaluated, then
to the next, so a partial run already gives the early points. Everything resumes: a run goes on
from its checkpoint, an evaluation whose JSON exists is not repeated.

Evaluation states: the runner's seed 1 (``--eval_seed``), i.e. initial states disjoint from the
demonstrations *and* from the seed-0 states on which ``arfm bench`` compares methods: settings
chosen here are never chosen on the bench's evaluation episodes.

Outputs (``--results``, default results/learning_curve): ``curve.json`` (per method, length and
seed: SR, episodes; pooled SR with its 95% Wilson interval), ``curve.md`` (the table, and each
method's SR minus that of ``--reference``, fm unless told, with paired seed intervals) and
``curve.png`` (mean SR against steps, one line per method, a band for the min-max over seeds
and a dot per seed).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch


def parse_list(text: str, kind=str) -> tuple:
    try:
        return tuple(kind(x) for x in text.split(",") if x.strip())
    except ValueError as err:
        raise SystemExit(f"learning_curve.py: error: cannot read {text!r}: {err}") from err


def split_method(name: str) -> tuple[str, bool, float | None]:
    """(registry method, whether its batches are drawn by advantage sampling at --temperature,
    its sampler's target share or None)."""
    name, at, share = name.partition("@")
    method, plus, rest = name.partition("+")
    if plus and rest != "adv":
        raise SystemExit(f"learning_curve.py: error: {name!r}: the only suffix is +adv")
    if not at:
        return method, bool(plus), None
    try:
        value = float(share)
    except ValueError:
        value = 0.0
    from arfm.objectives.registry import get_method

    sampler = dict(get_method(method).data).get("sampling_temperature") == "auto"
    if plus or not sampler or not 0 < value <= 1:
        raise SystemExit(
            f"learning_curve.py: error: {name}@{share}: @SHARE takes a share in (0, 1] and a "
            "sampler method whose temperature comes from it (fm_adv, arfm_adv), not +adv"
        )
    return method, False, value


def train_config(args, name: str, seed: int, steps: int, out: Path):
    from arfm.train.presets import get_preset

    method, advantage_sampling, share = split_method(name)
    base = get_preset(args.preset)
    optim = dataclasses.replace(
        base.optim,
        lr=args.lr or base.optim.lr,
        final_lr=args.lr or base.optim.lr,  # flat after the warm-up: see the module docstring
        ema_decay=args.ema,
    )
    policy = base.policy
    if args.width:
        policy = dataclasses.replace(policy, width=args.width, expert_width=args.width)
    if args.depth:
        policy = dataclasses.replace(policy, depth=args.depth)
    if args.n_action_steps:
        policy = dataclasses.replace(policy, n_action_steps=args.n_action_steps)
    data = dataclasses.replace(
        base.data, dataset=args.dataset, batch_size=args.batch_size or base.data.batch_size
    )
    if advantage_sampling:
        data = dataclasses.replace(
            data,
            sampling="advantage",
            sampling_unit="episode",
            sampling_temperature=args.temperature,
        )
    if share is not None:
        data = dataclasses.replace(data, sampling_target_share=share)
    objective = dataclasses.replace(base.objective, method=method)
    if args.lam is not None:
        objective = dataclasses.replace(
            objective, solver=dataclasses.replace(objective.solver, lam=args.lam)
        )
    return dataclasses.replace(
        base,
        policy=policy,
        data=data,
        optim=optim,
        objective=objective,
        run=dataclasses.replace(
            base.run,
            steps=steps,
            seed=seed,
            out=str(out),
            save_every=min(args.steps),
            # the trainer sets its own thread count: --threads must reach it, or a run started
            # beside an idle machine takes every core and slows the process beside it
            threads=args.threads or base.run.threads,
        ),
    )


def trained_to(run: Path) -> int:
    """The step of the run's last checkpoint, 0 without one."""
    from arfm.train.checkpoint import checkpoint_step, resolve_checkpoint

    try:
        return checkpoint_step(resolve_checkpoint(run))
    except FileNotFoundError:
        return 0


def checkpoint_at(run: Path, step: int) -> Path:
    from arfm.train.checkpoint import checkpoint_at as saved_at

    return saved_at(run, step)


def evaluate(args, ckpt: Path, path: Path) -> dict:
    from arfm.eval.learned import load_adapter
    from arfm.eval.runner import Runner, RunnerConfig
    from arfm.io import atomic_write_json

    if path.is_file():
        return json.loads(path.read_text())
    adapter, _ = load_adapter(ckpt, seed=0)
    cfg = RunnerConfig(
        suite=args.suite,
        tasks=args.tasks or None,
        episodes_per_task=args.eval_episodes,
        n_envs=40,
        workers=args.workers,
        seed=args.eval_seed,
    )
    with Runner(cfg) as runner:
        result = runner.run(adapter, noise_std=0.0)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, result)
    return result


def run_all(args) -> None:
    from arfm.train.loop import Trainer

    out = Path(args.out)
    for steps in sorted(args.steps):
        for method in args.methods:
            for seed in args.seeds:
                run = out / "runs" / method / f"seed{seed}"
                done = trained_to(run)
                if done < steps:
                    print(f"[lc] train {method} seed {seed} to {steps} steps", flush=True)
                    Trainer(
                        train_config(args, method, seed, steps, run),
                        resume=done > 0,
                        progress=not args.no_progress,
                    ).fit()
                ckpt = checkpoint_at(run, steps)
                path = out / "eval" / method / f"seed{seed}" / f"step{steps}.json"
                if not path.is_file():
                    print(f"[lc] eval {method} seed {seed} at {steps} steps", flush=True)
                r = evaluate(args, ckpt, path)
                print(f"[lc] {method} seed {seed} step {steps}: SR {100 * r['eval/sr']:.1f}%")


def collect(args) -> dict:
    """method -> steps -> {per_seed: {seed: sr}, pooled SR and interval} from the eval JSONs."""
    from arfm.bench.report import pool

    out = Path(args.out)
    table: dict = {}
    for method in args.methods:
        for steps in sorted(args.steps):
            found = {}
            for seed in args.seeds:
                path = out / "eval" / method / f"seed{seed}" / f"step{steps}.json"
                if path.is_file():
                    found[seed] = json.loads(path.read_text())
            if not found:
                continue
            cell = pool(list(found.values()))
            srs = np.array(cell.seed_srs)
            table.setdefault(method, {})[steps] = {
                "per_seed": dict(zip(found, cell.seed_srs, strict=True)),
                "counts": {  # seed -> (successes, episodes), for the paired differences
                    seed: [c.successes, c.n]
                    for seed, c in ((k, pool([r])) for k, r in found.items())
                },
                "n_episodes": cell.n,
                "sr": cell.sr,
                "sr_ci95": list(cell.ci),
                "seed_mean": float(srs.mean()),
                "seed_std": cell.seed_std,
                "seed_min": float(srs.min()),
                "seed_max": float(srs.max()),
            }
    return table


def differences(table: dict, lengths: list[int], ref: str = "fm") -> list[str]:
    """Markdown lines: each method's SR minus ``ref``'s at every length where both have the same
    training seeds, with the 95% paired seed bootstrap (arfm.eval.metrics), in points; none where
    no method but ``ref`` was run (a table of headers alone says nothing)."""
    from arfm.bench.report import method_label
    from arfm.eval.metrics import seed_bootstrap_difference

    if ref not in table:
        return []
    rows = []
    for method, by in table.items():
        if method == ref:
            continue
        cells = []
        for s in lengths:
            mine, theirs = by.get(s, {}).get("counts", {}), table[ref].get(s, {}).get("counts", {})
            if not mine or set(mine) != set(theirs):
                cells.append("–")
                continue
            seeds = sorted(mine)
            d, lo, hi = seed_bootstrap_difference(
                [tuple(mine[k]) for k in seeds], [tuple(theirs[k]) for k in seeds]
            )
            cells.append(f"{100 * d:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]")
        rows.append(f"| {method_label(method)} | " + " | ".join(cells) + " |")
    if not rows:
        return []
    return [
        f"\nSR minus {ref}'s (points) at each length, training seed k against {ref}'s seed k, "
        "with the 95% interval of the paired two-level bootstrap over training seeds and episodes "
        "(arfm.eval.metrics.seed_bootstrap_difference); – where the seeds differ\n",
        "| method | " + " | ".join(f"{s} steps" for s in lengths) + " |",
        "|---" * (len(lengths) + 1) + "|",
        *rows,
    ]


def write_report(args, table: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    from arfm.bench.report import method_label, method_style
    from arfm.io import atomic_write_json

    res = Path(args.results)
    res.mkdir(parents=True, exist_ok=True)
    settings = {k: v for k, v in vars(args).items() if k not in ("func",)}
    atomic_write_json(res / "curve.json", {"settings": settings, "curve": table})
    lengths = sorted({s for by in table.values() for s in by})
    lines = [
        f"SR (%) at σ = 0 on suite {args.suite}, {args.eval_episodes} episodes per task and seed "
        f"(evaluation seed {args.eval_seed}); cell: pooled SR [95% Wilson] ± std between "
        "training seeds (per-seed SRs)\n",
        "| method | " + " | ".join(f"{s} steps" for s in lengths) + " |",
        "|---" * (len(lengths) + 1) + "|",
    ]
    for method, by in table.items():
        cells = []
        for s in lengths:
            c = by.get(s)
            if c is None:
                cells.append("–")
                continue
            std = f" ±{100 * c['seed_std']:.1f}" if c["seed_std"] is not None else ""
            seeds = "/".join(f"{100 * v:.0f}" for v in c["per_seed"].values())
            cells.append(
                f"{100 * c['sr']:.1f} [{100 * c['sr_ci95'][0]:.1f}, {100 * c['sr_ci95'][1]:.1f}]"
                f"{std} ({seeds})"
            )
        lines.append(f"| {method_label(method)} | " + " | ".join(cells) + " |")
    lines += differences(table, lengths, args.reference)
    (res / "curve.md").write_text("\n".join(lines) + "\n")
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, (method, by) in enumerate(table.items()):
        xs = sorted(by)
        color = f"C{i}"
        ax.plot(
            xs,
            [100 * by[s]["seed_mean"] for s in xs],
            marker="o",
            linestyle=method_style(method),
            color=color,
            label=method_label(method),
        )
        ax.fill_between(
            xs,
            [100 * by[s]["seed_min"] for s in xs],
            [100 * by[s]["seed_max"] for s in xs],
            color=color,
            alpha=0.15,
        )
        for s in xs:
            vals = [100 * v for v in by[s]["per_seed"].values()]
            ax.scatter([s] * len(vals), vals, color=color, s=8, alpha=0.6)
    ax.set_xscale("log")
    ax.set_xticks(lengths, [str(s) for s in lengths])
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("training steps")
    ax.set_ylabel("success rate (%) at σ = 0")
    ax.set_title(f"pi0_mini learning curve, suite {args.suite}")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(res / "curve.png", dpi=120)
    plt.close(fig)
    print((res / "curve.md").read_text())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--dataset", required=True, help="collected dataset (profiles recorded)")
    p.add_argument("--suite", required=True, help="its suite (for the evaluation)")
    p.add_argument("--tasks", default="", help="evaluate these tasks only (comma-separated)")
    p.add_argument("--methods", default="fm,fm_oracle", help="methods (comma-separated)")
    p.add_argument("--seeds", default="0,1,2", help="training seeds (comma-separated)")
    p.add_argument("--steps", default="500,1000,2000,4000,8000", help="lengths evaluated")
    p.add_argument("--preset", default="demo", help="training preset (bench-pixels: pixels)")
    p.add_argument("--lr", type=float, default=None, help="flat learning rate (preset's peak)")
    p.add_argument("--ema", type=float, default=0.999, help="EMA decay of the evaluated weights")
    p.add_argument("--batch_size", type=int, default=None, help="batch (preset's)")
    p.add_argument("--width", type=int, default=None, help="pi0_mini width (preset's)")
    p.add_argument("--depth", type=int, default=None, help="pi0_mini depth (preset's)")
    p.add_argument("--n_action_steps", type=int, default=None, help="actions run per chunk")
    p.add_argument("--lam", type=float, default=None, help="ARFM's lambda (preset's)")
    p.add_argument(
        "--reference", default="fm", help="method the others' differences are taken from"
    )
    p.add_argument("--temperature", type=float, default=0.5, help="+adv sampling temperature")
    p.add_argument("--eval_episodes", type=int, default=20, help="episodes per task")
    p.add_argument("--eval_seed", type=int, default=1, help="evaluation seed (bench uses 0)")
    p.add_argument("--workers", type=int, default=1, help="evaluation processes")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: PyTorch's default)")
    p.add_argument("--out", default="runs/learning_curve", help="runs and evaluations")
    p.add_argument("--results", default="results/learning_curve", help="table, plot, JSON")
    p.add_argument("--report_only", action="store_true", help="only rebuild the report")
    p.add_argument("--no_progress", action="store_true", help="no progress bars")
    args = p.parse_args(argv)
    args.methods = parse_list(args.methods)
    args.seeds = parse_list(args.seeds, int)
    args.steps = parse_list(args.steps, int)
    args.tasks = parse_list(args.tasks)
    if args.threads:
        torch.set_num_threads(args.threads)
    if not args.report_only:
        run_all(args)
    write_report(args, collect(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
