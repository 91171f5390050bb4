"""A training that a bench's --out holds already is linked, not trained again (arfm.bench.twins)."""

import dataclasses
import json
import os
import shutil

import pytest

from arfm.bench import stages, twins
from arfm.bench.config import BenchConfig
from arfm.bench.protocols import pipeline_config, summarise_run
from arfm.bench.twins import RECORD, TWIN_FILE, find_twin, link_twin


def _files(folder):
    return sorted(p.relative_to(folder) for p in folder.rglob("*") if p.is_file())


def _log_steps(run):
    return [json.loads(line)["step"] for line in (run / "train_log.jsonl").read_text().splitlines()]


@pytest.mark.sim
def test_a_training_that_the_out_holds_is_linked_and_the_link_resumes_apart(ci_bench_out):
    from arfm.train.checkpoint import CHECKPOINTS, checkpoint_step, load_config, resolve_checkpoint
    from arfm.train.resume import as_saved

    out = ci_bench_out("twins")
    cfg = BenchConfig(protocol="fewshot", preset="ci", seeds=(0,), out=str(out), progress=False)
    # k = 2, with the bench preset's flat learning rate, so that the run can be lengthened
    settings = (("data.episodes_per_task", 2),)
    dc = dataclasses.replace(pipeline_config(cfg, "tiny", 0), preset="bench", train=settings)
    data = out / "data" / "tiny"
    # a run of these settings, then the few-shot protocol's folder of them
    first = out / "runs" / "probe" / "fm" / "seed0"
    assert stages.stage_train(dc, data, "fm", first)
    record = twins.read_record(first)
    assert record["labels"] == twins.labels_digest(data) and record["dataset"].startswith("v2:")

    second = out / "runs" / "tiny" / "fm-k2" / "seed0"
    assert not stages.stage_train(dc, data, "fm", second)
    assert json.loads((second / TWIN_FILE).read_text()) == {"run": "runs/probe/fm/seed0"}
    assert checkpoint_step(resolve_checkpoint(second)) == dc.steps
    for rel in _files(first / CHECKPOINTS):  # the checkpoints: the same files, linked
        assert (
            os.stat(second / CHECKPOINTS / rel).st_ino == os.stat(first / CHECKPOINTS / rel).st_ino
        )
    assert (second / "train_log.jsonl").read_bytes() == (first / "train_log.jsonl").read_bytes()
    assert os.stat(second / "train_log.jsonl").st_ino != os.stat(first / "train_log.jsonl").st_ino
    saved = load_config(second / "train_config.json")  # its own, as training it would save it
    assert saved.run.out == str(second.resolve())
    assert as_saved(load_config(first / "train_config.json"), saved, {}) == saved
    summary = summarise_run(second, out / "eval" / "s.json")
    assert summary["trained_in"] == "runs/probe/fm/seed0"
    assert summary["machine"] == record["machine"]
    assert not list(second.parent.glob(".*"))  # nothing left of the linking
    config = stages.train_config(dc, data, "fm", out / "runs" / "other")
    with pytest.raises(ValueError, match="is not empty"):
        link_twin(first, second, config, out)

    # Only an absent or empty folder is made from a twin: anything else is trained as it is.
    (out / "runs" / "empty").mkdir()
    (out / "runs" / "started").mkdir()
    (out / "runs" / "started" / "train_log.jsonl").write_text("")
    assert twins.linkable(out / "runs" / "none") and twins.linkable(out / "runs" / "empty")
    assert not twins.linkable(out / "runs" / "started")

    assert find_twin(out, config) in (first, second)
    differ = {  # any other setting is another training
        "lr": dataclasses.replace(config, optim=dataclasses.replace(config.optim, lr=5e-4)),
        "steps": dataclasses.replace(config, run=dataclasses.replace(config.run, steps=7)),
        "seed": dataclasses.replace(config, run=dataclasses.replace(config.run, seed=1)),
        "k": dataclasses.replace(
            config, data=dataclasses.replace(config.data, episodes_per_task=1)
        ),
        "method": stages.train_config(dc, data, "arfm", out / "runs" / "other"),
    }
    for what, other in differ.items():
        assert find_twin(out, other) is None, what
    # the same data in another folder is the same training; other data or labels are not
    shutil.copytree(data, out / "data" / "copy")
    moved = dataclasses.replace(
        config, data=dataclasses.replace(config.data, dataset=str(out / "data" / "copy"))
    )
    assert find_twin(out, moved) is not None
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("arfm.data.labels.dataset_fingerprint", lambda *a, **k: "v2:rewritten")
        assert find_twin(out, config) is None
    labels = out / "data" / "copy" / "arfm_labels.parquet"
    labels.write_bytes(labels.read_bytes() + b"\0")  # relabelled: the same frames, other labels
    assert find_twin(out, moved) is None
    # a run without the bench's record (trained elsewhere, or before it wrote one) is no twin
    for run in (first, second):
        (run / RECORD).rename(run / "record.away")
    assert find_twin(out, config) is None
    for run in (first, second):
        (run / "record.away").rename(run / RECORD)

    # Lengthening the linked run trains into it alone: its twin stays byte for byte.
    before = {p: (first / p).read_bytes() for p in _files(first)}
    longer = dataclasses.replace(dc, steps=dc.steps + 3)
    assert stages.stage_train(longer, data, "fm", second)
    assert checkpoint_step(resolve_checkpoint(second)) == dc.steps + 3
    assert not (second / TWIN_FILE).exists()  # partly trained here: no longer another's run
    assert {p: (first / p).read_bytes() for p in _files(first)} == before
    assert checkpoint_step(resolve_checkpoint(first)) == dc.steps
    # A twin with checkpoints beyond the step asked for gives those up to that step.
    third = out / "runs" / "third"
    dead = out / "runs" / ".third.linking-999999999"  # a linking whose process died
    dead.mkdir()
    link_twin(second, third, config, out)
    assert not dead.exists()
    assert sorted(p.name for p in (third / CHECKPOINTS).iterdir()) == ["000006", "last"]
    assert checkpoint_step(resolve_checkpoint(third)) == dc.steps
    assert _log_steps(third) == list(range(1, dc.steps + 1))
    assert load_config(third / "train_config.json").run.steps == dc.steps
    assert json.loads((third / TWIN_FILE).read_text()) == {"run": "runs/tiny/fm-k2/seed0"}


@pytest.mark.sim
def test_the_plan_lists_the_trainings_it_will_link_and_the_evaluations_it_will_copy(
    ci_bench_out, capsys
):
    from arfm.cli import main

    out = ci_bench_out("plan")
    cfg = BenchConfig(protocol="fewshot", preset="ci", seeds=(0,), out=str(out), progress=False)
    dc = dataclasses.replace(
        pipeline_config(cfg, "tiny", 0), train=(("data.episodes_per_task", 2),)
    )
    first = out / "runs" / "probe" / "fm" / "seed0"  # fm-k2's training under another name
    assert stages.stage_train(dc, out / "data" / "tiny", "fm", first)
    probe = out / "eval" / "probe" / "noise0.1.json"  # and its evaluation at one sigma
    stages.evaluate_run(dc, first, {0.1: probe})
    dry = ["bench", "--protocol", "fewshot", "--preset", "ci", "--seeds", "0", "--methods",
           "fm,arfm", "--out", str(out), "--dry_run", "true"]  # fmt: skip
    assert main(dry) == 0
    printed = capsys.readouterr().out
    assert f"  [link] train tiny fm-k2 seed 0 (= {first}: linked, not trained)\n" in printed
    assert "  [todo] train tiny fm-k1 seed 0\n" in printed
    assert "  [todo] train tiny arfm-k2 seed 0\n" in printed
    assert "; 1 trainings to link from finished runs of the same training" in printed
    assert f"  [copy] eval tiny fm-k2 seed 0 noise 0.1 (= {probe}: copied, not played)\n" in printed
    assert "  [todo] eval tiny fm-k2 seed 0 noise 0.15\n" in printed
    assert "  [todo] eval tiny fm-k1 seed 0 noise 0.1\n" in printed
    assert "  [todo] eval tiny arfm-k2 seed 0 noise 0.1\n" in printed
    assert "; 1 evaluations to copy from evaluations of the same checkpoint" in printed
    # the estimate counts what is left to compute: 3 trainings (of 4: one linked) and
    # 11 evaluations (of 12: one copied)
    assert "to do: 3 trainings of 6 steps and 11 evaluations" in printed
    started = out / "runs" / "tiny" / "fm-k2" / "seed0"
    started.mkdir(parents=True)
    (started / "train_log.jsonl").write_text("")  # a start cut short: trained as it is
    main(dry)
    assert "  [todo] train tiny fm-k2 seed 0\n" in capsys.readouterr().out
    shutil.rmtree(started)
    assert not stages.stage_train(dc, out / "data" / "tiny", "fm", started)
    main(dry)
    printed = capsys.readouterr().out
    assert "  [done] train tiny fm-k2 seed 0\n" in printed
    # linked now: its evaluation is still the probe's
    assert f"  [copy] eval tiny fm-k2 seed 0 noise 0.1 (= {probe}: copied, not played)\n" in printed
