"""An evaluation that a bench's --out holds already is copied, not played again
(arfm.bench.scored)."""

import dataclasses
import json

import pytest

from arfm.bench import scored, stages
from arfm.bench.config import BenchConfig
from arfm.bench.protocols import pipeline_config
from arfm.bench.scored import COPIED_FROM, SCORED, Scores, checkpoint_digest


def _played(result):
    """What an evaluation played: everything but its timing and what it says about itself."""
    skip = ("eval/seconds", COPIED_FROM, "config")
    return {k: v for k, v in result.items() if k not in skip}


@pytest.mark.sim
def test_a_linked_run_copies_its_twins_evaluation_which_is_what_playing_it_gives(ci_bench_out):
    from arfm.bench.provenance import section

    out = ci_bench_out("scored")
    cfg = BenchConfig(protocol="fewshot", preset="ci", seeds=(0,), out=str(out), progress=False)
    # k = 2, with the bench preset's flat learning rate, so that the run can be lengthened
    settings = (("data.episodes_per_task", 2),)
    dc = dataclasses.replace(
        pipeline_config(cfg, "tiny", 0), preset="bench", train=settings, noise=(0.1,)
    )
    data = out / "data" / "tiny"
    first = out / "runs" / "probe" / "fm" / "seed0"
    assert stages.stage_train(dc, data, "fm", first)
    first_paths = {s: out / "eval" / "probe" / f"noise{s:g}.json" for s in dc.noise}
    played = stages.evaluate_run(dc, first, first_paths)
    digest = checkpoint_digest(first)
    assert digest.startswith("sha256:")
    for s, path in first_paths.items():
        result = json.loads(path.read_text())
        assert result[SCORED] == {"checkpoint": digest, "policy_seed": 0}
        assert COPIED_FROM not in result and result == played[f"{s:g}"]

    # the linked run holds the same checkpoint: its evaluation is a copy, named as such
    second = out / "runs" / "tiny" / "fm-k2" / "seed0"
    assert not stages.stage_train(dc, data, "fm", second)
    assert checkpoint_digest(second) == digest
    second_paths = {s: out / "eval" / "tiny" / f"noise{s:g}.json" for s in dc.noise}
    more_workers = dataclasses.replace(dc, workers=dc.workers + 1)  # who steps: not what is played
    copied = stages.evaluate_run(more_workers, second, second_paths)
    for s in dc.noise:
        assert copied[f"{s:g}"][COPIED_FROM] == f"eval/probe/noise{s:g}.json"
        assert _played(copied[f"{s:g}"]) == _played(played[f"{s:g}"])
    # ... and it is what playing that run gives, episode for episode
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Scores, "find", lambda *a, **k: None)
        again = stages.evaluate_run(dc, second, {0.1: out / "eval" / "again.json"})
    assert COPIED_FROM not in again["0.1"]
    assert _played(again["0.1"]) == _played(played["0.1"])
    assert again["0.1"]["eval/tasks"] and again["0.1"]["eval/n_episodes"] > 0

    # a copy of a copy names the evaluation that was played
    third = out / "eval" / "third.json"
    Scores(out).copy(second_paths[0.1], third)
    assert json.loads(third.read_text())[COPIED_FROM] == "eval/probe/noise0.1.json"

    # other settings, another policy seed or another checkpoint are other evaluations; of
    # those of the same, an evaluation that was played is found, not a copy
    scores = Scores(out)
    config = stages.runner_config(dc)
    found = scores.find(digest, 0, dataclasses.replace(config, noise_std=0.1))
    assert found in (first_paths[0.1], out / "eval" / "again.json")
    assert scores.find(digest, 0, dataclasses.replace(config, noise_std=0.2)) is None
    assert scores.find(digest, 1, dataclasses.replace(config, noise_std=0.1)) is None
    fewer = dataclasses.replace(config, noise_std=0.1, episodes_per_task=1)
    assert scores.find(digest, 0, fewer) is None
    assert scores.find("sha256:other", 0, dataclasses.replace(config, noise_std=0.1)) is None
    longer = dataclasses.replace(dc, steps=dc.steps + 2)
    assert stages.stage_train(longer, data, "fm", second)  # trained on here: its own checkpoint
    assert checkpoint_digest(second) != digest
    at = dataclasses.replace(config, noise_std=0.1)
    assert Scores(out).find(checkpoint_digest(second), 0, at) is None
    assert Scores(out).find(digest, 0, at) is not None

    # the report counts copies apart from the compute the evaluations took
    paths = [first_paths[0.1], out / "eval" / "again.json", second_paths[0.1], third]
    text = section(cfg, {}, [], paths)
    assert "2 evaluations, " in text and "and 2 copied from an evaluation" in text


def test_the_digest_is_the_policys_files_not_the_runs_configuration(tmp_path):
    from arfm.train.checkpoint import CONFIG_FILE

    def checkpoint(name, weights, config):
        folder = tmp_path / name / "pretrained_model"
        folder.mkdir(parents=True)
        (folder / "model.safetensors").write_bytes(weights)
        (folder / "config.json").write_text('{"policy": "pi0_mini"}')
        (folder / CONFIG_FILE).write_text(config)  # names the run's own folder
        return folder.parent

    a = checkpoint("a", b"\1\2", '{"run": {"out": "a"}}')
    b = checkpoint("b", b"\1\2", '{"run": {"out": "b"}}')
    c = checkpoint("c", b"\1\3", '{"run": {"out": "a"}}')
    assert checkpoint_digest(a) == checkpoint_digest(b) != checkpoint_digest(c)
    (b / "pretrained_model" / "config.json").write_text('{"policy": "reinbot"}')
    assert checkpoint_digest(a) != checkpoint_digest(b)
    # the names count: a file's bytes moved to another file is another checkpoint
    (c / "pretrained_model" / "config.json").unlink()
    (c / "pretrained_model" / "x.json").write_text('{"policy": "pi0_mini"}')
    (c / "pretrained_model" / "model.safetensors").write_bytes(b"\1\2")
    assert checkpoint_digest(a) != checkpoint_digest(c)
    assert checkpoint_digest(tmp_path / "none") is None
    assert scored.record(None, 0) is None
