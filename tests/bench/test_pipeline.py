"""The demo and the bench end to end at a CI-sized setting (real Meta-World, tiny suite)."""

import json
import os
import shutil
from dataclasses import replace

import pytest

from arfm.bench.config import BenchConfig
from arfm.bench.demo import run_demo
from arfm.bench.protocols import plan, run_bench
from arfm.bench.stages import PipelineConfig
from arfm.objectives.registry import PAPER_METHODS

pytestmark = [pytest.mark.slow, pytest.mark.sim]


def test_demo_runs_end_to_end_and_reports_every_method_and_noise(tmp_path, _ci_tiny_data):
    # The demo's collection and labelling are the bench's (stages.stage_collect, stage_label),
    # which the session's `ci` dataset went through: the demo reuses a copy of it.
    shutil.copytree(_ci_tiny_data, tmp_path / "demo" / "data")
    cfg = PipelineConfig(
        out=str(tmp_path / "demo"), suite="tiny", tasks=(), episodes_per_task=3, image_size=32,
        preset="tiny", steps=4, noise=(0.0, 0.2), eval_episodes_per_task=2, progress=False,
        eval_max_steps=40,  # a 4-step policy fails: its episodes would run to the task's limit
        jobs=2,  # trainings and evaluations two at a time, in processes of their own
    )  # fmt: skip
    report = run_demo(cfg)
    text = report.read_text()
    assert cfg.methods == ("fm", "fm_oracle", "fm_adv", "arfm")  # the demo's default
    lead = text.split("| method |")[0]
    assert "- **fm_adv** " in lead and "- **arfm** " in lead and "against fm " in lead
    assert "Resolved: " in lead or "Not resolved:" in lead
    table = text.split("| method |")[1].split("\n\n")[0]
    for method in ("fm", "fm_adv", "arfm"):
        assert f"| {method} |" in table
    assert "| fm_oracle (oracle filter) |" in table
    assert "σ = 0 " in table and "σ = 0.2" in table
    per_task = text.split("Per task, pooled over σ:")[1].split("\n\n")[1]
    assert per_task.startswith("| method | reach-v3 | coffee-button-v3 |")
    assert "fm_adv T = " in text  # the temperature the sampler chose
    assert "Reward preset `default`" in text and "mean over tasks: rho_rank" in text
    for name in ("sr_vs_noise.png", "training.png", "results.json"):
        assert (report.parent / name).stat().st_size > 0
    # Re-running reuses every finished stage: no file is rewritten.
    marks = {p: p.stat().st_mtime_ns for p in (tmp_path / "demo" / "eval").rglob("*.json")}
    assert len(marks) == 2 * len(cfg.methods) == 8
    run_demo(cfg)
    assert {p: p.stat().st_mtime_ns for p in marks} == marks
    # `arfm eval` needs only the checkpoint: suite and tasks come from its training data.
    from arfm.cli import main

    out = tmp_path / "evaluated"
    run = tmp_path / "demo" / "runs" / "arfm"
    assert (
        main(
            [
                "eval",
                "--checkpoint",
                str(run),
                "--episodes_per_task",
                "1",
                "--max_steps",
                "5",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    result = json.loads((out / "eval.json").read_text())
    assert result["suite"] == "tiny"
    assert set(result["runs"][0]["eval/tasks"]) == {"reach-v3", "coffee-button-v3"}


def test_bench_skips_finished_runs_and_dry_run_reports_them(tmp_path, capsys, ci_bench_out):
    cfg = BenchConfig(
        protocol="multitask", preset="ci", seeds=(0,), out=str(ci_bench_out("b")),
        progress=False, methods=PAPER_METHODS,  # the others train as these do (tests/train)
    )  # fmt: skip
    done = [item["what"] for item in plan(cfg) if item["done"]]
    assert done == ["collect tiny", "label tiny"]  # the session's dataset, nothing trained
    tables = run_bench(cfg)
    assert all(item["done"] for item in plan(cfg))
    assert "| arfm |" in tables.read_text() and "| reinbot |" in tables.read_text()
    ckpts = sorted((tmp_path / "b" / "runs").rglob("model.safetensors"))
    marks = {p: os.stat(p).st_mtime_ns for p in ckpts}
    run_bench(cfg)
    assert {p: os.stat(p).st_mtime_ns for p in ckpts} == marks
    # The tables can be rebuilt from the evaluation files alone, and say what a partial run lacks.
    from arfm.bench.protocols import write_tables

    next((tmp_path / "b" / "eval" / "tiny" / "fm").rglob("noise*.json")).unlink()
    text = write_tables(cfg, None).read_text()
    assert "Partial run**: evaluations missing for 1 unit(s)" in text
    assert "tiny fm seed 0." in text
    assert "Wall time" not in text
    # Each run leaves a summary of its training log beside its evaluations, and the tables show it.
    summary = json.loads(next((tmp_path / "b" / "eval").rglob("train_summary.json")).read_text())
    assert summary["steps"] == 6 and "train/loss_mean" in summary["means"]
    assert "## Training diagnostics" in text and "| tiny | arfm | 1 |" in text


def test_keep_holds_every_finished_unit_while_the_bench_runs(tmp_path, ci_bench_out, monkeypatch):
    # With --keep, each unit's evaluations reach the kept folder as it finishes: a bench that
    # stops half way (here its second unit fails) leaves the first there, and a fresh --out
    # seeded from that folder has only the second to do.
    from arfm.bench import protocols

    out, keep = ci_bench_out("b"), tmp_path / "kept"
    cfg = BenchConfig(
        protocol="multitask", preset="ci", seeds=(0,), out=str(out), progress=False,
        methods=("fm", "rwr"), jobs=1,
    )  # fmt: skip
    real = protocols.run_unit

    def rwr_fails(dc, data, method, *rest):
        if method == "rwr":
            raise RuntimeError("the machine went away")
        return real(dc, data, method, *rest)

    monkeypatch.setattr(protocols, "run_unit", rwr_fails)
    with pytest.raises(RuntimeError, match="went away"):
        run_bench(cfg, keep)
    monkeypatch.undo()
    made = sorted(p.relative_to(out) for p in (out / "eval").rglob("*.json"))
    assert sorted(p.relative_to(keep) for p in keep.rglob("*.json")) == made
    assert any("fm" in p.parts and p.name.startswith("noise") for p in made)
    assert not any("rwr" in p.parts for p in made)
    assert not (keep / "tables.md").exists()  # tables are written when the bench finishes
    fresh = ci_bench_out("fresh")
    shutil.copytree(keep / "eval", fresh / "eval")
    todo = [i["what"] for i in plan(replace(cfg, out=str(fresh))) if not i["done"]]
    assert todo and all(" rwr " in what for what in todo)
    run_bench(replace(cfg, out=str(fresh)), keep)
    assert any("rwr" in p.parts for p in keep.rglob("noise*.json"))
    assert not (fresh / "runs" / "tiny" / "fm").exists()  # fm was not trained again
