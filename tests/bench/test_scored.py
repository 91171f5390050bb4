"""An evaluation that a bench's --out holds already is copied, not played again
(arfm.bench.scored)."""

import dataclasses
import json
import shutil

import pytest

from arfm.bench import scored, stages
from arfm.bench.config import BenchConfig
from arfm.bench.protocols import pipeline_config
from arfm.bench.scored import COPIED_FROM, SCORED, Scores, checkpoint_digest, settings_key
from arfm.eval.config import RunnerConfig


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
    probe = out / "eval" / "probe" / "noise0.1.json"
    played = stages.evaluate_run(dc, first, {0.1: probe})["0.1"]
    digest = checkpoint_digest(first)
    assert digest.startswith("sha256:")
    assert played[SCORED] == {"checkpoint": digest, "policy_seed": 0, "software": scored.software()}
    assert played[SCORED]["software"]["mujoco"] and COPIED_FROM not in played

    # the linked run holds the same checkpoint: its evaluation is a copy, named as such
    second = out / "runs" / "tiny" / "fm-k2" / "seed0"
    assert not stages.stage_train(dc, data, "fm", second)
    assert checkpoint_digest(second) == digest
    copy = out / "eval" / "tiny" / "noise0.1.json"
    more_workers = dataclasses.replace(dc, workers=dc.workers + 1)  # who steps: not what is played
    copied = stages.evaluate_run(more_workers, second, {0.1: copy})["0.1"]
    assert copied[COPIED_FROM] == "eval/probe/noise0.1.json"
    # ... and it is what playing that run gives, episode for episode, with either worker count
    again = out / "eval" / "again.json"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Scores, "copy", lambda *a, **k: None)
        replayed = stages.evaluate_run(more_workers, second, {0.1: again})["0.1"]
    assert COPIED_FROM not in replayed
    assert _played(replayed) == _played(copied)
    assert replayed["eval/n_episodes"] > 0 and replayed["eval/tasks"]

    # other settings, another policy seed or another checkpoint are other evaluations
    scores = Scores(out)
    at = dataclasses.replace(stages.runner_config(dc), noise_std=0.1)
    assert scores.find(digest, 0, at) in (probe, again)  # played ones, never the copy
    assert scores.find(digest, 0, dataclasses.replace(at, noise_std=0.2)) is None
    assert scores.find(digest, 1, at) is None
    assert scores.find(digest, 0, dataclasses.replace(at, episodes_per_task=1)) is None
    assert scores.find("sha256:other", 0, at) is None
    # a copy stands for nothing: with the evaluations played moved away, the next one plays
    for path in (probe, again):
        path.rename(path.with_suffix(".away"))
    assert Scores(out).find(digest, 0, at) is None
    for path in (probe, again):
        path.with_suffix(".away").rename(path)
    longer = dataclasses.replace(dc, steps=dc.steps + 2)
    assert stages.stage_train(longer, data, "fm", second)  # trained on here: its own checkpoint
    assert checkpoint_digest(second) != digest
    assert Scores(out).find(checkpoint_digest(second), 0, at) is None

    # the report counts copies apart from the compute the evaluations took
    text = section(cfg, {}, [], [probe, again, copy])
    assert "2 evaluations, " in text and "and 1 copied from an evaluation" in text


def _evaluation(config, **scored_):
    """An evaluation JSON's content as the bench writes it (runner results abridged)."""
    record = {"checkpoint": "sha256:a", "policy_seed": 0, "software": scored.software()}
    return {
        "eval/sr": 0.5,
        "config": json.loads(json.dumps(dataclasses.asdict(config))),
        SCORED: {**record, **scored_},
    }


def test_what_an_evaluation_must_share_to_be_copied(tmp_path):
    config = RunnerConfig(suite="tiny", tasks=("reach-v3",), episodes_per_task=2, noise_std=0.1)
    # a RunnerConfig and a JSON's config (lists for tuples) are the same settings, and so is a
    # JSON written before a field existed (read at its default), or with other worker counts
    written = json.loads(json.dumps(dataclasses.asdict(config)))
    assert isinstance(written["tasks"], list)
    assert settings_key(written) == settings_key(config)
    assert settings_key({k: v for k, v in written.items() if k != "video_size"}) == (
        settings_key(config)
    )
    assert settings_key({**written, "workers": 7}) == settings_key(config)
    assert settings_key({**written, "n_envs": 7}) != settings_key(config)

    folder = tmp_path / "eval" / "goal"
    folder.mkdir(parents=True)
    (folder / "a.json").write_text(json.dumps(_evaluation(config)))
    (folder / "broken.json").write_text('{"eval/sr": ')  # cut short: not an evaluation
    (folder / "list.json").write_text("[1, 2]")
    (folder / "old.json").write_text(json.dumps({**_evaluation(config), SCORED: None}))
    (folder / "train_summary.json").write_text(json.dumps(_evaluation(config)))
    scores = Scores(tmp_path)
    assert scores.find("sha256:a", 0, config) == folder / "a.json"
    assert list(scores.index().values()) == [folder / "a.json"]
    # played under other software: not this evaluation
    (folder / "a.json").write_text(json.dumps(_evaluation(config, software={"mujoco": "0"})))
    assert Scores(tmp_path).find("sha256:a", 0, config) is None

    # the evaluation found is read again before it is copied: one rewritten or moved away
    # since the index read it is not copied, and nothing is written
    (folder / "a.json").write_text(json.dumps(_evaluation(config)))
    scores = Scores(tmp_path)
    assert scores.find("sha256:a", 0, config) is not None
    target = tmp_path / "eval" / "other" / "noise0.1.json"
    (folder / "a.json").write_text(json.dumps(_evaluation(config, policy_seed=3)))
    assert scores.copy(target, "sha256:a", 0, config) is None
    (folder / "a.json").unlink()
    assert scores.copy(target, "sha256:a", 0, config) is None
    assert not target.exists()
    (folder / "a.json").write_text(json.dumps(_evaluation(config)))
    assert Scores(tmp_path).copy(target, "sha256:a", 0, config) == folder / "a.json"
    assert json.loads(target.read_text())[COPIED_FROM] == "eval/goal/a.json"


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
    shutil.rmtree(c)
    c = checkpoint("c", b"\1\2", '{"run": {"out": "a"}}')
    (c / "pretrained_model" / "config.json").rename(c / "pretrained_model" / "x.json")
    assert checkpoint_digest(a) != checkpoint_digest(c)
    assert checkpoint_digest(tmp_path / "none") is None
    assert scored.record(None, 0) is None


def test_continuals_first_stage_is_evaluated_as_fewshot_evaluates_its_run():
    """The settings that let continual's first stage (on G20) copy few-shot's METHOD-k20
    evaluation at sigma 0.1, at state-go4k (the campaign's preset)."""
    from arfm.bench import continual
    from arfm.bench.registry import PROTOCOLS

    fewshot = BenchConfig(protocol="fewshot", preset="state-go4k", seeds=(1,), out="out")
    chains = BenchConfig(protocol="continual", preset="state-go4k", seeds=(1,), out="out")
    spec = PROTOCOLS["continual"].spec(chains)
    first = continual.parse_sequence(spec.sequences[0])[0]
    assert first.parts == (("goal", 20),) and 20 in fewshot.scale.fewshot_k
    shot = pipeline_config(fewshot, "goal", 1)
    stage = continual.eval_config(spec, "goal", 1)
    assert stages.runner_config(stage) == stages.runner_config(shot)
    assert stage.seed == shot.seed == 1 and continual.NOISE in shot.noise
