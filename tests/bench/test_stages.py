"""The training configuration a pipeline stage builds (no simulation)."""

from pathlib import Path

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


def test_lam_auto_reaches_the_training_config_from_demo_and_bench():
    from arfm.bench.demo import lam_text
    from arfm.bench.protocols import BenchConfig, pipeline_config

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


def test_a_resumed_bench_refuses_to_relabel_under_finished_runs(tmp_path):
    """Labels are reused only when every label-deciding setting matches; a bench whose finished
    runs trained on other labels (an earlier default reward) stops with the fix instead of
    relabelling and mixing old and new advantages in one table."""
    import dataclasses

    import numpy as np
    import pytest

    from arfm.bench.protocols import StaleLabels, check_labels_unchanged
    from arfm.bench.stages import PipelineConfig, label_config, stale_label_settings
    from arfm.rewards.config import RewardConfig
    from arfm.rewards.labeller import label_dataset
    from tests.data.builders import metaworld_episode, write_dataset

    rng = np.random.default_rng(0)
    episodes = [metaworld_episode(rng, "reach the goal", n, 16, 0.0, True) for n in (20, 24, 22)]
    data = write_dataset(tmp_path / "data" / "goal", episodes, fps=80)
    base = PipelineConfig(workers=1, progress=False)
    evaluated = tmp_path / "eval" / "goal"
    assert stale_label_settings(base, data) is None  # no labels yet
    old = dataclasses.replace(label_config(base), reward=RewardConfig(failed_last_frame_goal=True))
    label_dataset(data, old)
    assert stale_label_settings(base, data) == ["reward.failed_last_frame_goal"]
    check_labels_unchanged(base, data, evaluated)  # nothing finished: relabelling is safe
    (evaluated / "fm" / "seed0").mkdir(parents=True)
    (evaluated / "fm" / "seed0" / "noise0.json").write_text("{}")
    with pytest.raises(StaleLabels, match=r"reward\.failed_last_frame_goal.*move .*eval/goal"):
        check_labels_unchanged(base, data, evaluated)
    label_dataset(data, label_config(base))
    assert stale_label_settings(base, data) == []
    check_labels_unchanged(base, data, evaluated)  # today's labels: resume as before
