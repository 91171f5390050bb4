"""What `--lam auto` does on real advantages: training diagnostics of arfm at fixed and auto lambda.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/lam_auto.py \
        --dataset runs/bench12/data/goal --out runs/lamauto \
        --settings 10,auto:0.3679,auto:0.8 --steps 1000

Trains arfm (preset ``bench``, seed 0) once per setting — a fixed lambda (``10``) or auto with a
target ESS fraction (``auto:0.8``) — and summarises the training log over the second half of the
run: mean alpha*, measured ESS/B, lambda, sigma_L^2, sigma_R, and the fraction of steps with
alpha* at a clip. Training diagnostics only: nothing is evaluated, so whatever is decided from it
is not decided on evaluation episodes. A setting whose run is complete is summarised again
without training.

Outputs (``--results``, default results/lam_auto): ``diagnostics.json`` and ``diagnostics.md``.
The target is the ESS of Gaussian advantages (e^{-x}); the measured ESS shows how far real,
non-Gaussian advantages and a finite batch move it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path


def parse_setting(text: str) -> dict:
    """``10`` -> fixed lambda 10; ``auto:0.8`` -> auto with target ESS 0.8."""
    if text.startswith("auto"):
        _, _, target = text.partition(":")
        return {"lam": "auto", "target_ess": float(target or 0.8)}
    return {"lam": float(text)}


def setting_name(s: dict) -> str:
    return f"auto:{s['target_ess']:g}" if s["lam"] == "auto" else f"{s['lam']:g}"


def train_config(dataset: str, setting: dict, steps: int, out: Path):
    from arfm.train.presets import get_preset

    base = get_preset("bench")
    solver = dataclasses.replace(base.objective.solver, **setting)
    return dataclasses.replace(
        base,
        data=dataclasses.replace(base.data, dataset=dataset),
        objective=dataclasses.replace(base.objective, method="arfm", solver=solver),
        run=dataclasses.replace(base.run, steps=steps, seed=0, out=str(out)),
    )


def summarise(log: Path, first: int, last: int, solver) -> dict:
    rows = [json.loads(line) for line in log.read_text().splitlines() if line]
    window = [r for r in rows if first < r["step"] <= last]
    mean = lambda k: sum(r[k] for r in window) / len(window)  # noqa: E731
    out = {
        "window": f"steps {first + 1}-{last}",
        "alpha": mean("train/alpha"),
        "ess_frac": mean("train/ess_frac"),
        "sigma_l2": mean("train/sigma_l2"),
        "sigma_r": mean("train/sigma_r"),
        "at_clip": sum(
            r["train/alpha"] <= solver.alpha_min * (1 + 1e-4)
            or r["train/alpha"] >= solver.alpha_max * (1 - 1e-4)
            for r in window
        )
        / len(window),
    }
    if "train/lam" in window[0]:
        out["lam"] = mean("train/lam")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dataset", required=True, help="labelled LeRobotDataset root")
    parser.add_argument("--out", default="runs/lamauto", help="run folders")
    parser.add_argument("--settings", default="10,auto:0.3679,auto:0.8")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--results", default="results/lam_auto")
    parser.add_argument("--no_progress", action="store_true")
    args = parser.parse_args()

    from arfm.io import atomic_write_json, atomic_write_text
    from arfm.train.checkpoint import checkpoint_step, resolve_checkpoint
    from arfm.train.loop import LOG_FILE, Trainer

    results = {}
    for text in args.settings.split(","):
        setting = parse_setting(text.strip())
        name = setting_name(setting)
        out = Path(args.out) / f"arfm-{name.replace(':', '')}"
        cfg = train_config(args.dataset, setting, args.steps, out)
        try:
            done = checkpoint_step(resolve_checkpoint(out)) == args.steps
        except FileNotFoundError:
            done = False
        if not done:
            resume = (out / "checkpoints").exists()
            Trainer(cfg, resume=resume, progress=not args.no_progress).fit()
        summary = summarise(out / LOG_FILE, args.steps // 2, args.steps, cfg.objective.solver)
        if setting["lam"] == "auto":
            summary["gaussian_ess"] = setting["target_ess"]
        results[name] = summary
        print(name, {k: round(v, 4) if isinstance(v, float) else v for k, v in summary.items()})

    root = Path(args.results)
    root.mkdir(parents=True, exist_ok=True)
    payload = {"dataset": args.dataset, "steps": args.steps, "seed": 0, "preset": "bench"}
    atomic_write_json(root / "diagnostics.json", {**payload, "settings": results})
    lines = [
        f"arfm, preset bench, seed 0, {args.steps} steps on {args.dataset}; means over "
        f"{next(iter(results.values()))['window']}.",
        "",
        "| λ | mean λ_t | alpha* | ESS/B measured | Gaussian ESS e^{-x} | σ_L² | at a clip |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in results.items():
        gauss = math.exp(-((r["alpha"] * r["sigma_r"]) ** 2))
        lam = f"{r['lam']:.3g}" if "lam" in r else "—"
        lines.append(
            f"| {name} | {lam} | {r['alpha']:.3f} | {r['ess_frac']:.3f} | {gauss:.3f} | "
            f"{r['sigma_l2']:.3f} | {r['at_clip']:.0%} |"
        )
    atomic_write_text(root / "diagnostics.md", "\n".join(lines) + "\n")
    print(f"wrote {root}/diagnostics.json and diagnostics.md")


if __name__ == "__main__":
    main()
