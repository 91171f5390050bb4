"""The "How this was run" section of a bench report: the command that makes the folder, the
seeds and episodes behind each cell, the compute the runs took and the machine they ran on,
all read from the folder's own files (results.json's cells, the training summaries, the
evaluation JSONs), so that a report rebuilt from a results/ copy says the same."""

from __future__ import annotations

import shlex
import statistics
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from arfm.bench.scored import copied_from
from arfm.io import read_json_object
from arfm.machine import machine_text

if TYPE_CHECKING:
    from arfm.bench.config import BenchConfig


def command_line(cfg: BenchConfig) -> str:
    """The `arfm bench` command that runs (or resumes) this configuration, with the options
    that differ from their defaults."""
    parts = ["arfm bench", f"--protocol {cfg.protocol}", f"--preset {cfg.preset}"]
    if cfg.suite:
        parts.append(f"--suite {cfg.suite}")
    if cfg.sequences:
        parts.append(f"--sequences {shlex.quote(','.join(cfg.sequences))}")
    parts.append(f"--seeds {','.join(map(str, cfg.seeds))}")
    if tuple(cfg.methods) != tuple(cfg.definition.default_methods()):
        parts.append(f"--methods {','.join(cfg.methods)}")
    if cfg.lam is not None:
        parts.append(f"--lam {cfg.lam:g}" if isinstance(cfg.lam, float) else f"--lam {cfg.lam}")
    if cfg.target_ess not in (None, cfg.scale.target_ess):
        parts.append(f"--target_ess {cfg.target_ess:g}")
    if cfg.arms:
        parts.append(f"--arms {','.join(cfg.arms)}")
    parts.append(f"--out {shlex.quote(cfg.out)}")
    return " ".join(parts)


def cells(pooled: Mapping) -> Iterator[Mapping]:
    """Every cell of results.json's ``pooled`` (a nested mapping whose leaves hold ``n``
    episodes and ``seed_srs``)."""
    for value in pooled.values():
        if isinstance(value, Mapping):
            if "n" in value and "seed_srs" in value:
                yield value
            else:
                yield from cells(value)


def _span(values: Sequence[int]) -> str:
    lo, hi = min(values), max(values)
    return f"{lo}" if lo == hi else f"{lo} to {hi}"


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min"


def section(
    cfg: BenchConfig, pooled: Mapping, summaries: Sequence[Path], evaluations: Sequence[Path]
) -> str:
    """The report's "How this was run" section (see the module docstring)."""
    found = [c for c in cells(pooled) if c["n"]]
    lines = [f"Seed{'s' if len(cfg.seeds) > 1 else ''} {', '.join(map(str, cfg.seeds))}"]
    if found:
        per_seed = [c["n"] // max(1, len(c["seed_srs"])) for c in found]
        lines[0] += (
            f"; {_span([c['n'] for c in found])} evaluation episodes per cell "
            f"({cfg.definition.cell}, its seeds pooled; {_span(per_seed)} per seed)"
        )
    records = [read_json_object(p) for p in summaries]
    if records:
        steps = [r["steps"] for r in records]
        estimated = [r for r in records if "train_seconds" not in r]
        seconds = sum(
            r.get("train_seconds", r["seconds_per_step_median"] * r["steps"]) for r in records
        )
        medians = sorted(r["seconds_per_step_median"] for r in records)
        text = (
            f"{len(records)} trainings of {_span(steps)} steps, "
            f"{'about ' if estimated else ''}{_hours(seconds)} of training steps "
            f"({medians[len(medians) // 2]:.3g} s per step, the median run's median"
        )
        if estimated:
            text += f"; {len(estimated)} run(s) recorded no sum: their steps × their median"
        text += ")"
        shared = [r for r in records if "trained_in" in r]
        if shared:
            hours = _hours(sum(r.get("train_seconds", 0.0) for r in shared))
            text += (
                f", {len(shared)} of them ({hours}) another run's training of the same "
                "configuration under the same --out, trained once for both (`trained_in` in "
                "their summaries)"
            )
        lines.append(text)
    evals = [read_json_object(p) for p in evaluations]
    played = [e for e in evals if not copied_from(e)]
    timed = [e["eval/seconds"] for e in played if "eval/seconds" in e]
    copies = len(evals) - len(played)
    if timed or copies:
        text = f"{len(timed)} evaluations, {_hours(sum(timed))}"
        if copies:
            text += (
                f", and {copies} copied from an evaluation of the same checkpoint with the same "
                "settings under the same --out (`evaluated_in` in their JSONs)"
            )
        lines.append(text)
    text = lines[0] + "."
    if len(lines) > 1:
        text += (
            " Compute, summed over the runs (those run side by side with --jobs overlapped in wall "
            "time): " + "; ".join(lines[1:]) + "."
        )
    if records:
        machines = Counter(machine_text(r["machine"]) if "machine" in r else "" for r in records)
        named = [f"{m} ({k} trainings)" for m, k in machines.items() if m]
        if machines.get(""):
            named.append(f"not recorded ({machines['']} trainings)")
        text += " Machine: " + "; ".join(named) + "."
    return f"\n## How this was run\n\n    {command_line(cfg)}\n\n{text}\n"


def remaining(root: Path, items: Sequence[dict], steps: int) -> str | None:
    """What a plan (``--dry_run``'s items) has left to compute, and about how long that takes one
    after another at the medians of the runs finished under ``root`` (their training summaries'
    seconds per step, their evaluations' seconds: as fast as those ran, side by side or not);
    None when nothing is left to train or evaluate. A training to be linked and an evaluation
    to be copied cost nothing."""
    trainings = sum(
        1 for i in items if not i["done"] and "twin" not in i and i["what"].startswith("train ")
    )
    evaluations = sum(
        1 for i in items if not i["done"] and "copy" not in i and i["what"].startswith("eval ")
    )
    if not trainings and not evaluations:
        return None
    per_step, per_eval = [], []
    for path in sorted(root.glob("eval/**/*.json")):
        try:
            record = read_json_object(path)
        except (OSError, ValueError):
            continue
        if not isinstance(record, dict):
            continue
        if path.name == "train_summary.json" and "seconds_per_step_median" in record:
            per_step.append(record["seconds_per_step_median"])
        elif "eval/seconds" in record and not copied_from(record):
            per_eval.append(record["eval/seconds"])
    text = f"to do: {trainings} trainings of {steps} steps and {evaluations} evaluations"
    if not per_step or not per_eval:
        return text + " (no finished run under --out to time them by)"
    step, evaluation = statistics.median_high(per_step), statistics.median_high(per_eval)
    total = trainings * steps * step + evaluations * evaluation
    return (
        f"{text}: about {_hours(total)} one after another at the medians of what finished under "
        f"--out ({step:.3g} s per training step over {len(per_step)} runs, "
        f"{_hours(evaluation)} per evaluation over {len(per_eval)})"
    )
