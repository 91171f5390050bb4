"""The training configuration a pipeline stage builds (no simulation)."""

from pathlib import Path

import pytest

from arfm.bench.stages import PipelineConfig, train_config
from arfm.train.presets import get_preset


def test_a_flat_schedule_is_kept_and_a_decaying_one_fitted_to_the_run():
    flat = train_config(PipelineConfig(preset="bench", steps=4000), Path("d"), "arfm", Path("o"))
    assert flat.optim == get_preset("bench").optim and flat.run.steps == 4000
    longer = train_config(PipelineConfig(preset="bench", steps=8000), Path("d"), "arfm", Path("o"))
    assert longer.optim == flat.optim  # a lengthened run resumes with the same configuration
    cosine = train_config(PipelineConfig(preset="demo", steps=700), Path("d"), "fm", Path("o"))
    assert cosine.optim.decay_steps == 700
    assert flat.objective.solver.lam == PipelineConfig().lam == 10.0
    assert train_config(PipelineConfig(), Path("d"), "fm_oracle", Path("o")).profiles == (
        "clean",
        "pauses",
    )


def test_a_units_dotted_settings_are_applied_last_and_nothing_else_changes():
    import dataclasses

    import pytest

    from arfm.bench.protocol import Unit

    base = PipelineConfig(lam=10.0, steps=300)
    plain = train_config(base, Path("d"), "arfm", Path("o"))
    preset = get_preset(base.preset)
    assert plain.data == dataclasses.replace(preset.data, dataset="d")  # no setting of its own
    assert plain.run == dataclasses.replace(preset.run, steps=300, seed=0, out="o")
    unit = Unit("arm", "arfm", (("objective.solver.lam", 0.5), ("data.episodes_per_task", 3)))
    assert unit.setting("objective.solver.lam") == 0.5 and unit.setting("run.seed") is None
    tuned = train_config(unit.configure(base), Path("d"), "arfm", Path("o"))
    assert tuned.objective.solver.lam == 0.5  # over the pipeline's lambda
    assert tuned.data.episodes_per_task == 3
    assert (
        dataclasses.replace(
            tuned,
            objective=plain.objective,
            data=dataclasses.replace(tuned.data, episodes_per_task=None),
        )
        == plain
    )  # and nothing else
    typo = Unit("bad", "fm", (("data.episodes_per_taks", 3),)).configure(base)
    with pytest.raises(ValueError, match=r"train setting 'data\.episodes_per_taks': no such"):
        train_config(typo, Path("d"), "fm", Path("o"))
    invalid = Unit("bad", "fm", (("data.episodes_per_task", 0),)).configure(base)
    with pytest.raises(ValueError, match="episodes_per_task must be >= 1"):
        train_config(invalid, Path("d"), "fm", Path("o"))


def test_lam_auto_reaches_the_training_config_from_demo_and_bench():
    from arfm.bench.config import BenchConfig
    from arfm.bench.demo import lam_text
    from arfm.bench.protocols import pipeline_config

    cfg = PipelineConfig(lam="auto", target_ess=0.37)
    solver = train_config(cfg, Path("data"), "arfm", Path("out")).objective.solver
    assert (solver.lam, solver.target_ess) == ("auto", 0.37)
    assert lam_text(cfg) == "auto (calibrated to an ESS fraction of 0.37)"
    assert lam_text(PipelineConfig()) == "10"
    bench = BenchConfig("perturbation", "state-go", (0,), "out", lam="auto", target_ess=0.6)
    piped = pipeline_config(bench, "goal", 0)
    assert (piped.lam, piped.target_ess) == ("auto", 0.6)
    assert (
        pipeline_config(BenchConfig("perturbation", "state-go", (0,), "out"), "goal", 0).lam == 10.0
    )


def test_a_suite_keeps_the_label_settings_its_runs_began_with(tmp_path, monkeypatch):
    """Labels are reused only when every label-deciding setting matches. A suite's runs train on
    the settings its record (eval/SUITE/labels.json, kept with the evaluations) says it began
    with, so an upgrade that changes the default reward does not mix old and new advantages in
    one table; a suite evaluated without a record, on labels of other settings, is refused."""
    import dataclasses
    import json

    import numpy as np
    import pytest

    from arfm.bench.stages import (
        PipelineConfig,
        StaleLabels,
        label_config,
        label_suite,
        record_labels,
        stage_label,
        stale_label_settings,
        suite_label_settings,
        wanted_label_settings,
    )
    from arfm.rewards import plots
    from arfm.rewards.config import RewardConfig
    from arfm.rewards.labeller import label_dataset
    from tests.data.builders import metaworld_episode, write_dataset

    monkeypatch.setattr(plots, "write_plots", lambda *a: {})  # what is labelled, not its plots
    rng = np.random.default_rng(0)
    episodes = [metaworld_episode(rng, "reach the goal", n, 16, 0.0, True) for n in (20, 24, 22)]
    data = write_dataset(tmp_path / "data" / "goal", episodes, fps=80)
    base = PipelineConfig(workers=1, progress=False)
    evaluated = tmp_path / "eval" / "goal"
    assert stale_label_settings(base, data) is None  # no labels yet
    old = dataclasses.replace(label_config(base), reward=RewardConfig(failed_last_frame_goal=True))
    label_dataset(data, old)
    assert stale_label_settings(base, data) == ["reward.failed_last_frame_goal"]
    assert suite_label_settings(base, data, evaluated) is None  # nothing finished: today's
    # the continual protocol's stages evaluate under eval/continual, and trained on the labels too
    stages_eval = tmp_path / "eval" / "continual" / "G2_G1+O1" / "fm" / "seed0" / "stage1"
    stages_eval.mkdir(parents=True)
    assert suite_label_settings(base, data, evaluated, [stages_eval.parents[3]]) is None
    (stages_eval / "goal.json").write_text("{}")
    with pytest.raises(StaleLabels, match=r"under .*eval/continual trained.*move .*runs/continual"):
        suite_label_settings(base, data, evaluated, [tmp_path / "eval" / "continual"])
    (evaluated / "fm" / "seed0").mkdir(parents=True)
    (evaluated / "fm" / "seed0" / "noise0.json").write_text("{}")
    with pytest.raises(StaleLabels, match=r"reward\.failed_last_frame_goal.*move .*eval/goal"):
        suite_label_settings(base, data, evaluated)  # finished on labels of unknown settings

    # With a record of the settings the runs began with, the suite keeps them.
    began = _settings(old)
    record_labels(base, evaluated, began)
    record = json.loads((evaluated / "labels.json").read_text())
    assert record["settings"]["reward"]["failed_last_frame_goal"] is True
    settings = suite_label_settings(base, data, evaluated)
    assert settings == began
    label_dataset(data, label_config(base))  # e.g. a fresh machine labels with today's default
    stage_label(base, data, settings)  # the suite's own settings win: labelled as it began
    assert stale_label_settings(base, data, settings) == []
    assert stale_label_settings(base, data) == ["reward.failed_last_frame_goal"]
    record_labels(base, evaluated, None)  # a record is written once
    assert json.loads((evaluated / "labels.json").read_text()) == record

    # label_suite (every protocol's way in) does both: labels as the record says, else today's
    # and records those.
    label_dataset(data, label_config(base))
    label_suite(base, data, evaluated)
    assert stale_label_settings(base, data, settings) == []
    assert json.loads((evaluated / "labels.json").read_text()) == record
    fresh = tmp_path / "eval" / "object"
    label_suite(base, data, fresh)
    assert stale_label_settings(base, data) == []
    assert json.loads((fresh / "labels.json").read_text())["settings"] == wanted_label_settings(
        base
    )


def _settings(label_cfg):
    from arfm.bench.stages import label_settings
    from arfm.config import to_dict

    return label_settings(to_dict(label_cfg))


def test_n_action_steps_reaches_the_evaluation_and_a_reused_evaluation_must_share_it(tmp_path):
    import json

    import pytest

    from arfm.bench.config import BenchConfig
    from arfm.bench.protocols import pipeline_config
    from arfm.bench.stages import evaluate_run, runner_config

    lgo = pipeline_config(BenchConfig("fewshot", "state-lgo", (0,), "out"), "long", 0)
    assert runner_config(lgo).n_action_steps == lgo.n_action_steps == 5
    go = pipeline_config(BenchConfig("perturbation", "state-go", (0,), "out"), "goal", 0)
    assert runner_config(go).n_action_steps is None  # the policy's own (10): the committed runs
    with pytest.raises(ValueError, match="n_action_steps"):
        PipelineConfig(n_action_steps=0)

    # an evaluation written at n_action_steps 10 is not reused by a run evaluated at 5 ...
    cfg = PipelineConfig(
        suite="tiny", tasks=(), eval_episodes_per_task=2, noise=(0.0,), n_action_steps=None
    )
    recorded = {"eval/sr": 0.5, "eval/tasks": {"reach-v3": {"successes": [True, False]}}}
    recorded["config"] = {**vars(runner_config(cfg)), "n_action_steps": 10}
    recorded["config"]["tasks"] = None
    path = tmp_path / "noise0.json"
    path.write_text(json.dumps(recorded))
    with pytest.raises(ValueError, match="n_action_steps 10 there, None now"):
        evaluate_run(cfg, tmp_path / "no-run", {0.0: path})
    assert json.loads(path.read_text()) == recorded  # and it is left as it was
    # ... but is, without loading the run, where the settings agree
    same = PipelineConfig(**{**vars(cfg), "n_action_steps": 10})
    assert evaluate_run(same, tmp_path / "no-run", {0.0: path}) == {"0": recorded}


def test_eval_max_steps_reaches_the_evaluation_and_a_reused_evaluation_must_share_it(tmp_path):
    import json

    import pytest

    from arfm.bench.config import BenchConfig
    from arfm.bench.protocols import pipeline_config
    from arfm.bench.stages import evaluate_run, runner_config

    ci = pipeline_config(BenchConfig("multitask", "ci", (0,), "out"), "tiny", 0)
    assert runner_config(ci).max_steps == ci.eval_max_steps == 40
    lgo = pipeline_config(BenchConfig("fewshot", "state-lgo", (0,), "out"), "long", 0)
    assert runner_config(lgo).max_steps is None  # each task's own limit
    with pytest.raises(ValueError, match="eval_max_steps"):
        PipelineConfig(eval_max_steps=0)
    # an evaluation at the tasks' own limits is not reused by a run with a 40-step limit
    cfg = PipelineConfig(suite="tiny", tasks=(), eval_episodes_per_task=2, noise=(0.0,))
    recorded = {"eval/sr": 0.5, "eval/tasks": {"reach-v3": {"successes": [True, False]}}}
    recorded["config"] = {**vars(runner_config(cfg)), "tasks": None}
    path = tmp_path / "noise0.json"
    path.write_text(json.dumps(recorded))
    short = PipelineConfig(**{**vars(cfg), "eval_max_steps": 40})
    with pytest.raises(ValueError, match="max_steps None there, 40 now"):
        evaluate_run(short, tmp_path / "no-run", {0.0: path})


def _collection(data: Path, **record) -> None:
    """A collection record as `arfm collect` writes it, with the fields check_collection reads."""
    import json

    from arfm.data.episodes import COLLECTION_FILE

    fields = {
        "suite": "tiny", "tasks": [{"name": "reach-v3"}, {"name": "coffee-button-v3"}],
        "episodes_per_task": 3, "seeds": {"seed": 0}, "image_size": 32, **record,
    }  # fmt: skip
    (data / COLLECTION_FILE).parent.mkdir(parents=True)
    (data / COLLECTION_FILE).write_text(json.dumps(fields))


def test_a_collection_of_other_settings_is_refused_not_reused(tmp_path, monkeypatch):
    import pytest

    from arfm.bench import demo, stages
    from arfm.envs import collect

    monkeypatch.setattr(collect, "collect", lambda *a: pytest.fail("collected again"))
    cfg = PipelineConfig(suite="tiny", tasks=(), episodes_per_task=3, image_size=32)
    _collection(tmp_path / "same")
    stages.stage_collect(cfg, tmp_path / "same")  # the same settings: reused
    _collection(tmp_path / "other", episodes_per_task=30, tasks=[{"name": "reach-v3"}])
    with pytest.raises(ValueError) as err:
        stages.stage_collect(cfg, tmp_path / "other")
    assert "episodes per task 30 (asked: 3)" in str(err.value)
    assert "tasks ['reach-v3'] (asked: ['reach-v3', 'coffee-button-v3'])" in str(err.value)
    assert "suite" not in str(err.value).split("settings: ")[1]  # only what differs is named
    # the demo refuses it before writing anything
    _collection(tmp_path / "demo" / "data", seeds={"seed": 1})
    with pytest.raises(ValueError, match=r"seed 1 \(asked: 0\)"):
        demo.run_demo(PipelineConfig(**{**vars(cfg), "out": str(tmp_path / "demo")}))
    assert sorted(p.name for p in (tmp_path / "demo").iterdir()) == ["data"]


@pytest.mark.sim
def test_a_pixels_run_is_evaluated_at_its_policys_camera_size(ci_bench_out):
    """The bench renders a pixels policy's cameras at its own size (32 px here; the runner's
    default is 64, which this policy refuses), records it, and a state policy's evaluation keeps
    the runner's default."""
    import dataclasses
    import json

    from arfm.bench import stages
    from arfm.bench.config import BenchConfig
    from arfm.bench.protocols import pipeline_config
    from arfm.eval.config import RunnerConfig

    out = ci_bench_out("pixels")
    cfg = BenchConfig(protocol="multitask", preset="ci", seeds=(0,), out=str(out), progress=False)
    pixels = (("policy.obs_mode", "pixels"), ("policy.image_size", 32), ("policy.patch_size", 8))
    dc = dataclasses.replace(pipeline_config(cfg, "tiny", 0), train=pixels, noise=(0.0,))
    run = out / "runs" / "tiny" / "fm" / "seed0"
    assert stages.stage_train(dc, out / "data" / "tiny", "fm", run)
    assert stages.policy_image_size(run) == 32 and RunnerConfig().image_size == 64
    path = out / "eval" / "tiny" / "fm" / "seed0" / "noise0.json"
    result = stages.evaluate_run(dc, run, {0.0: path})["0"]
    assert result["eval/n_episodes"] > 0
    assert json.loads(path.read_text())["config"]["image_size"] == 32
    # A reused evaluation must have been rendered at that size.
    recorded = json.loads(path.read_text())
    recorded["config"]["image_size"] = 64
    path.write_text(json.dumps(recorded))
    with pytest.raises(ValueError, match="image_size 64 there, 32 now"):
        stages.evaluate_run(dc, run, {0.0: path})
    assert stages.policy_image_size(out / "runs" / "none") is None  # not trained yet
