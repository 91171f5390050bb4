"""arfm demo and arfm bench check every option before the first stage and leave nothing behind."""

import pytest

from arfm.cli import main


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--preset", "bogus"], "unknown preset 'bogus'"),
        (["--suite", "tiny"], "give --tasks of suite 'tiny'"),
        (["--lam", "nan"], "lam must be a finite number > 0"),
        (["--lam", "auto", "--target_ess", "1.5"], "target_ess must be in (0, 1)"),
        (["--noise", "0,2"], "noise must be sigmas in [0, 1]"),
        (["--eval_episodes_per_task", "0"], "eval_episodes_per_task must be >= 1"),
        (["--jobs", "-1"], "jobs must be >= 0 (0: one per core)"),
        (["--methods", "fm,fm"], "methods: fm is given twice"),
        (["--n_action_steps", "999"], "--n_action_steps 999 exceeds the horizon of preset"),
    ],
)
def test_demo_refuses_a_bad_option_before_any_work(tmp_path, capsys, args, message):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), *args]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--methods", "fm,bogus"], "--methods: bogus; the methods are fm, fm_oracle"),
        (["--seeds", "a,b"], "'a,b' is not a comma-separated list of int values, e.g. 0,1,2"),
        (["--protocol", "fewshots"], "'fewshots' is not one of multitask, perturbation"),
        (["--preset", "tiny"], "'tiny' is not one of ci, state-goal4"),
        (["--seeds", ""], "--seeds needs at least one seed"),
        (["--lam", "-1"], "lam must be a finite number > 0"),
        (["--jobs", "-2"], "--jobs must be >= 0 (0: one per core)"),
        (["--seeds", "1,1"], "--seeds: 1 is given twice"),
        (["--methods", "fm,fm"], "--methods: fm is given twice"),
    ],
)
@pytest.mark.parametrize("mode", [["--dry_run"], []])
def test_bench_refuses_a_bad_option_before_any_work(tmp_path, capsys, args, message, mode):
    out = tmp_path / "bench"
    base = ["bench", "--protocol", "multitask", "--preset", "ci", "--out", str(out)]
    try:
        code = main([*base, *args, *mode])
    except SystemExit as exit_:  # refused by the option parser, which exits with 2
        code = exit_.code
    assert code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_a_bench_refuses_evaluations_of_runs_of_another_length(tmp_path):
    """A unit counts as done when its evaluations exist; after the preset's length changed, its
    old evaluations must not stand in the tables for runs of the new length."""
    import json

    import pytest

    from arfm.bench.config import BenchConfig
    from arfm.bench.layout import summary_path
    from arfm.bench.presets import BENCH_PRESETS
    from arfm.bench.protocols import check_run_lengths

    cfg = BenchConfig(protocol="multitask", preset="ci", seeds=(0, 1), out=str(tmp_path))
    steps = BENCH_PRESETS["ci"].steps
    check_run_lengths(cfg)  # nothing evaluated yet
    for seed, trained in ((0, steps), (1, steps)):
        path = summary_path(tmp_path, "tiny", "fm", seed)
        path.parent.mkdir(parents=True)
        path.write_text(json.dumps({"steps": trained}))
    check_run_lengths(cfg)  # the preset's length
    summary_path(tmp_path, "tiny", "fm", 1).write_text(json.dumps({"steps": steps + 1}))
    with pytest.raises(ValueError, match=rf"1 evaluated run.*tiny fm seed 1: {steps + 1}.*move"):
        check_run_lengths(cfg)


def test_a_continual_stage_trained_to_another_length_is_refused(tmp_path):
    import json

    import pytest

    from arfm.bench.config import BenchConfig
    from arfm.bench.continual import summary_path
    from arfm.bench.presets import BENCH_PRESETS
    from arfm.bench.protocols import check_run_lengths

    cfg = BenchConfig(protocol="continual", preset="ci", seeds=(0,), out=str(tmp_path))
    steps = BENCH_PRESETS["ci"].steps
    for i, trained in ((0, steps), (1, steps + 1)):
        path = summary_path(tmp_path, "G2>G1+O1", "fm", 0, i)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"steps": trained}))
    with pytest.raises(
        ValueError, match=rf"1 evaluated run.*G2>G1\+O1 fm seed 0 stage 2: {steps + 1}"
    ):
        check_run_lengths(cfg)
    summary_path(tmp_path, "G2>G1+O1", "fm", 0, 1).write_text(json.dumps({"steps": steps}))
    check_run_lengths(cfg)  # every stage at the preset's length
