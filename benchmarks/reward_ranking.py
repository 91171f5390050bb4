"""How well each reward preset's advantages rank demonstrations (docs/rewards.md), per suite.

``measure`` labels a collected dataset with the ``paper`` preset, then with the ``default``
preset (leaving the default labels in place, as ``arfm bench`` uses them), and keeps the
ranking section of each run's ``arfm_labels.json`` under ``results/rewards/``. ``table`` prints
the table of docs/rewards.md from those files alone::

    .venv/bin/python benchmarks/reward_ranking.py measure --dataset runs/bench12/data/goal --suite goal
    .venv/bin/python benchmarks/reward_ranking.py table

Figures: the means over a suite's tasks of rho_rank (Spearman of the episode mean standardised
advantage against the corruption profile's quality rank; negative = right), AUC_success
(successful above failed) and rho(length | success) (negative = shorter ranks higher).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

RESULTS = Path(__file__).resolve().parent.parent / "results" / "rewards"
PRESETS = ("paper", "default")
SUITES = ("goal", "object", "long", "mt10")
TARGETS = {"rho_rank": -0.6, "auc_success": 0.9, "rho_length_success": -0.6}


def measure(dataset: Path, suite: str, workers: int, presets: tuple[str, ...] = PRESETS) -> None:
    from arfm.rewards.config import LabelConfig, RewardConfig
    from arfm.rewards.labeller import label_dataset

    RESULTS.mkdir(parents=True, exist_ok=True)
    for preset in (p for p in PRESETS if p in presets):  # the default last: its labels stay
        cfg = LabelConfig(workers=workers, progress=False, reward=RewardConfig(preset=preset))
        s = label_dataset(dataset, cfg).summary
        record = {
            "suite": suite,
            "preset": preset,
            "dataset": str(dataset),
            "fingerprint": s["fingerprint"],
            "n_episodes": s["n_episodes"],
            "n_frames": s["n_frames"],
            "fps": s["fps"],
            "preset_summary": s["preset"],
            "ranking": s["ranking"],
        }
        path = RESULTS / f"{suite}_{preset}.json"
        path.write_text(json.dumps(record, indent=1, allow_nan=False) + "\n")
        print(f"{suite} {preset}: {_cells(record['ranking']['mean'])} -> {path}")


def _cells(mean: dict) -> str:
    def shown(key: str) -> str:
        v = mean.get(key)
        return "n/a" if v is None else f"{v:+.2f}" if key != "auc_success" else f"{v:.2f}"

    return " / ".join(shown(k) for k in TARGETS)


def _meets(mean: dict) -> bool:
    rho, auc, length = (mean.get(k) for k in TARGETS)
    return (
        rho is not None
        and rho <= TARGETS["rho_rank"]
        and (auc is None or auc >= TARGETS["auc_success"])
        and length is not None
        and length <= TARGETS["rho_length_success"]
    )


# The columns of the table: a results file's stem suffix and its heading. ``default_before_e``:
# the default as it was before (e) (``--reward.failed_last_frame_goal true``), measured then.
COLUMNS = {"paper": "`paper`", "default_before_e": "`default` before (e)", "default": "`default`"}


def table() -> str:
    rows = [
        f"| suite | episodes | {' | '.join(COLUMNS.values())} | default meets the targets |",
        "|---|---|" + "---|" * len(COLUMNS) + "---|",
    ]
    for suite in SUITES:
        records = {}
        for column in COLUMNS:
            path = RESULTS / f"{suite}_{column}.json"
            if path.is_file():
                records[column] = json.loads(path.read_text())
        if not records:
            continue
        n = next(iter(records.values()))["n_episodes"]
        cells = [_cells(records[c]["ranking"]["mean"]) if c in records else "–" for c in COLUMNS]
        ok = "default" in records and _meets(records["default"]["ranking"]["mean"])
        rows.append(f"| `{suite}` | {n} | {' | '.join(cells)} | {'yes' if ok else 'no'} |")
    rows.append("")
    rows.append(
        "Cells: mean over the suite's tasks of rho_rank / AUC_success / rho(length | success), "
        "from the episode means of the standardised advantage; targets <= -0.6 / >= 0.9 / <= -0.6."
    )
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    m = sub.add_parser("measure", help="label a dataset with both presets, keep the rankings")
    m.add_argument("--dataset", type=Path, required=True)
    m.add_argument("--suite", required=True)
    m.add_argument("--workers", type=int, default=2)
    m.add_argument(
        "--presets",
        nargs="+",
        choices=PRESETS,
        default=list(PRESETS),
        help="the presets to label with (the paper preset is pinned by golden labels: when only "
        "the default changed, --presets default keeps the paper's stored ranking)",
    )
    sub.add_parser("table", help="the markdown table from results/rewards/")
    args = parser.parse_args()
    if args.command == "measure":
        measure(args.dataset, args.suite, args.workers, tuple(args.presets))
    else:
        print(table())


if __name__ == "__main__":
    main()
