"""A training that a bench's --out holds already is linked, not trained again (arfm.bench.twins)."""

import dataclasses
import json
import os
import shutil

import pytest

from arfm.bench import stages
from arfm.bench.config import BenchConfig
from arfm.bench.protocols import pipeline_config, summarise_run
from arfm.bench.twins import TWIN_FILE, find_twin, link_twin


def _files(folder):
    return sorted(p.relative_to(folder) for p in folder.rglob("*") if p.is_file())


@pytest.mark.sim
def test_a_training_that_the_out_holds_is_linked_and_the_link_resumes_apart(ci_bench_out, capsys):
    from arfm.cli import main
    from arfm.train.checkpoint import CHECKPOINTS, checkpoint_step, resolve_checkpoint
    from arfm.train.loop import Trainer

    out = ci_bench_out("twins")
    cfg = BenchConfig(protocol="fewshot", preset="ci", seeds=(0,), out=str(out), progress=False)
    dc = dataclasses.replace(
        pipeline_config(cfg, "tiny", 0), train=(("data.episodes_per_task", 2),)
    )
    data = out / "data" / "tiny"
    # a run of the few-shot protocol's fm-k2 settings, in a folder of another name
    first = out / "runs" / "probe" / "fm" / "seed0"
    assert stages.stage_train(dc, data, "fm", first)
    machine = json.loads((first / stages.MACHINE_FILE).read_text())
    # the plan says which trainings it will link instead of training
    dry = ["bench", "--protocol", "fewshot", "--preset", "ci", "--seeds", "0", "--methods",
           "fm,arfm", "--out", str(out), "--dry_run", "true"]  # fmt: skip
    assert main(dry) == 0
    printed = capsys.readouterr().out
    assert f"  [link] train tiny fm-k2 seed 0 (= {first}: linked, not trained)\n" in printed
    assert "  [todo] train tiny fm-k1 seed 0\n" in printed
    assert "  [todo] train tiny arfm-k2 seed 0\n" in printed
    assert "; 1 trainings to link from finished runs of the same training" in printed
    second = out / "runs" / "tiny" / "fm-k2" / "seed0"
    second.mkdir(parents=True)
    (second / "train_log.jsonl").write_text("")  # a start cut short before its first checkpoint
    assert not stages.stage_train(dc, data, "fm", second)
    assert json.loads((second / TWIN_FILE).read_text()) == {"run": str(first)}
    assert checkpoint_step(resolve_checkpoint(second)) == dc.steps
    for rel in _files(first / CHECKPOINTS):  # the checkpoints: the same files, linked
        assert (
            os.stat(second / CHECKPOINTS / rel).st_ino == os.stat(first / CHECKPOINTS / rel).st_ino
        )
    for name in ("train_config.json", "train_log.jsonl"):  # the top-level files: copies
        assert (second / name).read_bytes() == (first / name).read_bytes()
        assert os.stat(second / name).st_ino != os.stat(first / name).st_ino
    summary = summarise_run(second, out / "eval" / "s.json")
    assert summary["trained_in"] == str(first) and summary["machine"] == machine
    assert not list(second.parent.glob(".*"))  # nothing left of the linking
    with pytest.raises(ValueError, match="holds a run already"):
        link_twin(first, second)
    assert main(dry) == 0
    assert "  [done] train tiny fm-k2 seed 0\n" in capsys.readouterr().out

    config = stages.train_config(dc, data, "fm", out / "runs" / "other")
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
    # the same data in another folder is the same training; other data in the same one is not
    shutil.copytree(data, out / "data" / "copy")
    moved = dataclasses.replace(
        config, data=dataclasses.replace(config.data, dataset=str(out / "data" / "copy"))
    )
    assert find_twin(out, moved) is not None
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("arfm.data.labels.dataset_fingerprint", lambda *a, **k: "v2:rewritten")
        assert find_twin(out, config) is None

    # A twin still training (its last checkpoint before its last step) is not one.
    elsewhere = out.parent / "elsewhere"
    short = elsewhere / "runs" / "tiny" / "fm-k2" / "seed0"
    Trainer(
        dataclasses.replace(config, run=dataclasses.replace(config.run, steps=3, out=str(short)))
    ).fit()
    saved = json.loads((short / "train_config.json").read_text())
    saved["run"]["steps"] = dc.steps  # begun for 6 steps, at step 3 now
    (short / "train_config.json").write_text(json.dumps(saved))
    assert checkpoint_step(resolve_checkpoint(short)) == 3
    assert find_twin(elsewhere, config) is None

    # The linked run resumes without touching its twin.
    before = {p: (first / p).read_bytes() for p in _files(first)}
    longer = stages.train_config(dc, data, "fm", second)
    longer = dataclasses.replace(longer, run=dataclasses.replace(longer.run, steps=dc.steps + 3))
    Trainer(longer, resume=True).fit()
    assert checkpoint_step(resolve_checkpoint(second)) == dc.steps + 3
    assert {p: (first / p).read_bytes() for p in _files(first)} == before
    assert checkpoint_step(resolve_checkpoint(first)) == dc.steps
