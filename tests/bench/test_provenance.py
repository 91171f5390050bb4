"""The "How this was run" section of bench reports (arfm.bench.provenance) and the machine
record behind it (arfm.machine)."""

import argparse
import json
import shlex

import pytest

from arfm import config as cfg_io
from arfm.bench import provenance
from arfm.bench.config import BenchConfig
from arfm.machine import describe, machine_text


def _parsed(command: str) -> BenchConfig:
    from arfm.bench.cli import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    argv = shlex.split(command)
    assert argv[:2] == ["arfm", "bench"]
    return cfg_io.build(BenchConfig, parser.parse_args(argv[2:]))


@pytest.mark.parametrize(
    "cfg",
    [
        BenchConfig(protocol="sampling", preset="state-go4k", suite="object", seeds=(0, 1, 2),
                    out="results/sampling-object"),
        BenchConfig(protocol="perturbation", preset="state-go4k", seeds=(1,), out="o",
                    methods=("fm", "arfm"), lam=0.5, target_ess=0.6),
        BenchConfig(protocol="continual", preset="ci", seeds=(0,), out="c",
                    sequences=("G2>G1+O1",), lam="auto"),
    ],
)  # fmt: skip
def test_the_command_line_builds_the_configuration_it_was_written_from(cfg):
    command = provenance.command_line(cfg)
    assert _parsed(command) == cfg
    assert "--workers" not in command and "--progress" not in command  # not the run's settings


def test_the_command_line_leaves_out_the_defaults():
    cfg = BenchConfig(protocol="ablation", preset="state-go4k", seeds=(0, 1, 2), out="x")
    assert provenance.command_line(cfg) == (
        "arfm bench --protocol ablation --preset state-go4k --seeds 0,1,2 --out x"
    )
    chains = BenchConfig(protocol="continual", preset="ci", seeds=(0,), out="a b",
                         sequences=("G2>G1+O1",))  # fmt: skip
    # quoted for a shell: > would redirect
    assert provenance.command_line(chains) == (
        "arfm bench --protocol continual --preset ci --sequences 'G2>G1+O1' --seeds 0 --out 'a b'"
    )
    some = BenchConfig(protocol="sampling", preset="ci", seeds=(0,), out="s", arms=("fm", "fm_adv"))
    assert provenance.command_line(some).endswith("--seeds 0 --arms fm,fm_adv --out s")


def _summary(path, **fields):
    path.parent.mkdir(parents=True, exist_ok=True)
    record = {"steps": 100, "seconds_per_step_median": 0.5, "means": {}, **fields}
    path.write_text(json.dumps(record))
    return path


def test_the_section_counts_episodes_compute_and_machines_from_the_files(tmp_path):
    cfg = BenchConfig(protocol="sampling", preset="ci", seeds=(0, 1), out=str(tmp_path))
    pooled = {  # results.json's cells: 2 seeds of 10 episodes, one of 8 + 8
        "tiny": {
            "fm": {"0": {"successes": 3, "n": 20, "seed_srs": [0.1, 0.2]}},
            "arfm": {"0": {"successes": 5, "n": 16, "seed_srs": [0.25, 0.375]}},
        }
    }
    machine = {"cpu": "Some CPU", "cores": 2, "torch_threads": 1, "gpu": ""}
    summaries = [
        _summary(tmp_path / "a.json", train_seconds=3000.0, machine=machine),
        _summary(tmp_path / "b.json", train_seconds=1500.0, machine=machine),
        _summary(tmp_path / "c.json", steps=200),  # no sum, no machine: 200 × 0.5 s
    ]
    shared = [*summaries, _summary(tmp_path / "d.json", train_seconds=10.0, trained_in="runs/x")]
    evals = []
    for i, seconds in enumerate((100.0, 260.0)):
        evals.append(tmp_path / f"e{i}.json")
        evals[-1].write_text(json.dumps({"eval/seconds": seconds, "eval/tasks": {}}))
    text = provenance.section(cfg, pooled, summaries, evals)
    assert text.startswith("\n## How this was run\n\n    arfm bench --protocol sampling")
    assert "Seeds 0, 1; 16 to 20 evaluation episodes per cell" in text
    assert "8 to 10 per seed" in text
    # 3000 + 1500 + 200 * 0.5 = 4600 s = 1.3 h, an estimate since one run recorded no sum
    assert "3 trainings of 100 to 200 steps, about 1.3 h of training steps" in text
    assert "0.5 s per step" in text and "1 run(s) recorded no sum" in text
    assert "2 evaluations, 6 min" in text  # 360 s
    assert (
        "Machine: 2 cores of Some CPU, 1 torch thread, no GPU (2 trainings); not recorded (1 "
        in text
    )
    assert "of them another run's training" not in text
    linked = provenance.section(cfg, pooled, shared, evals)
    assert "4 trainings of 100 to 200 steps" in linked
    assert "), 1 of them (0 min) another run's training of the same configuration" in linked


def test_the_machine_record_says_what_the_process_runs_on():
    import torch

    record = describe()
    assert record["cores"] >= 1 and record["cpu"]
    assert record["torch_threads"] == torch.get_num_threads()
    assert (record["gpu"] != "") == torch.cuda.is_available()
    text = machine_text({"cpu": "X", "cores": 16, "torch_threads": 4, "gpu": "NVIDIA H100"})
    assert text == "16 cores of X, 4 torch threads, GPU NVIDIA H100"
    one = machine_text({"cpu": "X", "cores": 1, "torch_threads": None, "gpu": ""})
    assert one == "1 core of X, no GPU"  # torch not imported: no thread count


def test_a_summary_records_the_machine_only_for_training_done_in_its_process(tmp_path):
    from arfm.bench.protocols import summarise_run

    run = tmp_path / "run"
    run.mkdir()
    rows = [{"step": s, "time/step_s": 0.1 * s, "train/loss_mean": 1.0} for s in range(1, 11)]
    (run / "train_log.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    reused = summarise_run(run, tmp_path / "a.json")
    assert "machine" not in reused and reused["train_seconds"] == pytest.approx(5.5)
    assert (reused["steps"], reused["window"]) == (10, "steps 10-10")
    trained = summarise_run(run, tmp_path / "b.json", machine=True)
    assert trained["machine"] == describe()
    # written once: a later call reads it back, whatever it is asked
    assert summarise_run(run, tmp_path / "a.json", machine=True) == reused
    # the run folder's own record of its machine wins, and a linked run names its trainer
    from arfm.bench.twins import RECORD, TWIN_FILE

    there = {"cpu": "Elsewhere", "cores": 64, "torch_threads": 8, "gpu": ""}
    (run / RECORD).write_text(json.dumps({"machine": there, "dataset": "v2:x", "labels": None}))
    (run / TWIN_FILE).write_text(json.dumps({"run": "runs/goal/fm-k20/seed0"}))
    linked = summarise_run(run, tmp_path / "c.json", machine=True)
    assert linked["machine"] == there and linked["trained_in"] == "runs/goal/fm-k20/seed0"
    assert "trained_in" not in trained


def test_a_report_writes_no_summary_of_a_training_in_progress(tmp_path):
    from arfm.bench.protocols import summarise_run

    run = tmp_path / "run"

    def checkpoint(step: int) -> None:  # a checkpoint folder as arfm train writes it, and last
        folder = run / "checkpoints" / f"{step:06d}" / "pretrained_model"
        folder.mkdir(parents=True)
        (folder / "model.safetensors").write_bytes(b"")
        (run / "checkpoints" / "last").unlink(missing_ok=True)
        (run / "checkpoints" / "last").symlink_to(f"{step:06d}")

    checkpoint(5)
    rows = [{"step": s, "time/step_s": 0.1} for s in range(1, 7)]
    (run / "train_log.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    path = tmp_path / "summary.json"
    assert summarise_run(run, path, steps=10) is None  # 10 asked, the newest checkpoint at 5
    assert not path.exists()
    checkpoint(10)
    assert summarise_run(run, path, steps=10)["steps"] == 6 and path.is_file()


def test_the_section_says_what_a_cell_of_the_protocol_pools():
    pooled = {"s": {"m": {"0": {"successes": 1, "n": 4, "seed_srs": [0.25]}}}}
    chains = BenchConfig(protocol="continual", preset="ci", seeds=(0,), out="c")
    assert "(one method after one stage, on one suite, its seeds pooled" in provenance.section(
        chains, pooled, [], []
    )
    units = BenchConfig(protocol="fewshot", preset="ci", seeds=(0,), out="f")
    assert "(one method, suite and noise level, its" in provenance.section(units, pooled, [], [])


def test_the_plan_says_what_is_left_and_about_how_long_it_takes(tmp_path):
    items = [
        {"what": "collect tiny", "done": True},
        {"what": "train tiny fm seed 0", "done": True},
        {"what": "eval tiny fm seed 0 noise 0", "done": True},
        {"what": "train tiny arfm seed 0", "done": False},
        {"what": "train tiny fm-k2 seed 0 (= x: linked, not trained)", "done": False, "twin": "x"},
        {"what": "eval tiny arfm seed 0 noise 0", "done": False},
        {"what": "eval tiny arfm seed 0 noise 0.2", "done": False},
    ]
    assert provenance.remaining(tmp_path, items[:3], 100) is None  # nothing left
    text = provenance.remaining(tmp_path, items, 100)
    assert text == (
        "to do: 1 trainings of 100 steps and 2 evaluations (no finished run under --out to time "
        "them by)"
    )
    seed = tmp_path / "eval" / "tiny" / "fm" / "seed0"
    seed.mkdir(parents=True)
    for i, (per_step, seconds) in enumerate([(0.5, 60.0), (2.0, 600.0), (1.0, 120.0)]):
        _summary(seed.parent / f"seed{i}" / "train_summary.json", seconds_per_step_median=per_step)
        (seed.parent / f"seed{i}" / "noise0.json").write_text(json.dumps({"eval/seconds": seconds}))
    # the medians 1.0 s per step and 120 s: 100 steps + 2 x 120 s = 340 s, the twin free
    assert provenance.remaining(tmp_path, items, 100) == (
        "to do: 1 trainings of 100 steps and 2 evaluations: about 6 min one after another at the "
        "medians of what finished under --out (1 s per training step over 3 runs, 2 min per "
        "evaluation over 3)"
    )
