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
