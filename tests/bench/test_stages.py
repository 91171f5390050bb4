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
