"""The ablation protocol: its grid, its plan, and a tiny run end to end."""

import pytest

from arfm.bench import ablation
from arfm.bench.config import BenchConfig
from arfm.bench.protocols import plan, run_bench


def test_the_plan_lists_every_grid_point():
    from arfm.bench.presets import BENCH_PRESETS

    names = {a.name for a in ablation.arms(BENCH_PRESETS["state-lgo"])}  # the default grid
    assert names == {
        "fm", "rwr", *(f"arfm-lam{lam:g}" for lam in (5e-5, 5e-4, 5e-3, 5e-2, 5e-1, 5)),
        "arfm-auto0.6", "arfm-auto0.8", "arfm-auto0.9", "arfm-M1", "arfm-M5", "arfm-M10", "arfm-M20",
    }  # fmt: skip
    assert {a.name for a in ablation.arms(BENCH_PRESETS["state-go4k"])} == {
        "fm", "rwr", "arfm-lam1", "arfm-lam10", "arfm-lam100", "arfm-auto0.37", "arfm-auto0.8",
        "arfm-M1", "arfm-M5", "arfm-M20",
    }  # fmt: skip
    cfg = BenchConfig(protocol="ablation", preset="ci", seeds=(0, 1), out="nowhere")
    names = {a.name for a in ablation.arms(cfg.scale)}
    assert names == {
        "fm", "rwr", "arfm-lam0.0005", "arfm-lam5", "arfm-auto0.8", "arfm-M1", "arfm-M20",
    }  # fmt: skip
    items = [i["what"] for i in plan(cfg)]
    for name in names:
        for seed in (0, 1):
            assert f"train tiny {name} seed {seed}" in items
            for sigma in ("0", "0.2"):
                assert f"eval tiny {name} seed {seed} noise {sigma}" in items
    assert cfg.suites == ("tiny",) and cfg.noise == (0.0, 0.2)


def test_an_arm_sets_only_its_own_solver_setting():
    from arfm.bench.presets import BENCH_PRESETS
    from arfm.bench.stages import PipelineConfig, train_config

    base = PipelineConfig(lam=10.0)
    by_name = {a.name: a for a in ablation.arms(BENCH_PRESETS["state-lgo"])}

    def solver(name):
        return train_config(by_name[name].configure(base), "d", "arfm", "o").objective.solver

    assert (solver("arfm-lam0.005").lam, solver("arfm-lam0.005").iters) == (5e-3, 20)
    assert (solver("arfm-auto0.6").lam, solver("arfm-auto0.6").target_ess) == ("auto", 0.6)
    assert (solver("arfm-M5").lam, solver("arfm-M5").iters) == (10.0, 5)


@pytest.mark.slow
@pytest.mark.sim
def test_a_small_ablation_runs_and_reports(tmp_path, ci_bench_out):
    cfg = BenchConfig(
        protocol="ablation", preset="ci", seeds=(0,), out=str(ci_bench_out("a")), progress=False
    )
    text = run_bench(cfg).read_text()
    for arm in ("fm", "rwr", "arfm-lam0.0005", "arfm-lam5", "arfm-auto0.8", "arfm-M1", "arfm-M20"):
        assert f"| {arm} |" in text
    assert "λ = auto, target ESS 0.8" in text and "M = 1 (λ = 1)" in text
    assert "| Δ vs fm |" in text
    # the seed-aware differences: every arm against fm
    assert "## Differences (tiny)" in text
    for arm in ("rwr", "arfm-lam5", "arfm-auto0.8", "arfm-M1", "arfm-M20"):
        assert f"| σ ∈ {{0, 0.2}} | {arm} − fm |" in text
    # and every other arfm arm against the preset's (λ = 1, M = 20), which against rwr
    for arm in ("arfm-lam0.0005", "arfm-lam5", "arfm-auto0.8", "arfm-M1"):
        assert f"| σ ∈ {{0, 0.2}} | {arm} − arfm-M20 |" in text
    assert "| σ ∈ {0, 0.2} | arfm-M20 − rwr |" in text
    assert (tmp_path / "a" / "ablation_lambda.png").stat().st_size > 0
    assert (tmp_path / "a" / "ablation_iters.png").stat().st_size > 0
    assert all(item["done"] for item in plan(cfg))


def _result(successes: int, n: int = 10) -> dict:
    """One evaluation JSON's episodes: ``successes`` of ``n`` on one task."""
    return {"eval/tasks": {"t": {"successes": [1] * successes + [0] * (n - successes)}}}


def test_the_difference_to_fm_pairs_seed_k_with_seed_k_over_both_noise_levels():
    # fm seed 0: 2+4 of 20, seed 1: 6+6 of 20; the arm seed 0: 5+5, seed 1: 6+8, seed 2 (fm has
    # no seed 2): 10+10, which must not enter
    results = {
        "fm": {"0": {0: _result(2), 1: _result(6)}, "0.2": {0: _result(4), 1: _result(6)}},
        "arm": {
            "0": {0: _result(5), 1: _result(6), 2: _result(10)},
            "0.2": {0: _result(5), 1: _result(8), 2: _result(10)},
        },
    }
    mean, per_seed = ablation.paired_difference(results, "arm")
    assert per_seed == pytest.approx([10 / 20 - 6 / 20, 14 / 20 - 12 / 20])
    assert mean == pytest.approx((0.2 + 0.1) / 2)
    assert ablation.difference_text((mean, per_seed)) == "+15.0 (+20.0 / +10.0)"
    # a seed evaluated at one noise level only is not a pair
    del results["arm"]["0.2"][1]
    assert ablation.paired_difference(results, "arm")[1] == pytest.approx([0.2])
    assert ablation.paired_difference(results, "missing") is None
    assert ablation.difference_text(None) == "–"


def test_differences_print_halves_away_from_zero():
    from arfm.bench.report import points

    assert [points(d) for d in (1 / 80, -1 / 80, -0.1375, 0.0, -1e-9, 0.2)] == [
        "+1.3", "-1.3", "-13.8", "+0.0", "+0.0", "+20.0",
    ]  # fmt: skip


def test_arms_of_one_configuration_share_one_run():
    """At the bench setting λ = 10 is both the λ grid's middle point and the M grid's M = 20:
    one training serves both rows."""
    cfg = BenchConfig(protocol="ablation", preset="state-go4k", seeds=(0, 1, 2), out="nowhere")
    grid = {a.name: a for a in ablation.shared_arms(cfg)}
    assert grid["arfm-M20"].same_as == "arfm-lam10" and grid["arfm-M20"].run == "arfm-lam10"
    assert [a for a in grid.values() if a.same_as] == [grid["arfm-M20"]]
    items = [i["what"] for i in plan(cfg)]
    assert "train goal arfm-lam10 seed 0" in items
    assert not any("arfm-M20" in what for what in items)
    # the arm that trains arfm as the preset does, the other arms' reference
    assert ablation.preset_arm(cfg, list(grid.values())) == "arfm-lam10"
    # with another λ (--lam 5) the two are different runs again, and M = 20 is the preset's
    other = BenchConfig(protocol="ablation", preset="state-go4k", seeds=(0,), out="x", lam=5.0)
    assert not any(a.same_as for a in ablation.shared_arms(other))
    assert ablation.preset_arm(other, ablation.shared_arms(other)) == "arfm-M20"
    lgo = BenchConfig(protocol="ablation", preset="state-lgo", seeds=(0,), out="x")
    assert not any(a.same_as for a in ablation.shared_arms(lgo))  # no two alike there
    assert ablation.preset_arm(lgo, ablation.shared_arms(lgo)) == "arfm-M20"
    no_m20 = [a for a in ablation.shared_arms(lgo) if a.name != "arfm-M20"]
    assert ablation.preset_arm(lgo, no_m20) is None
    # the table gives the shared run in both rows, named as such
    hits = {"eval/tasks": {"t": {"successes": [1, 1, 0, 0]}}}
    results = {"arfm-lam10": {"0": {0: hits}, "0.2": {0: hits}}}
    from arfm.bench.protocols import pipeline_config

    base = pipeline_config(cfg, "goal", 0)
    rows = {r[0]: r for r in ablation.ablation_rows(base, list(grid.values()), results, {})}
    shared = rows["arfm-M20 (the run of arfm-lam10)"]
    assert shared[2:4] == rows["arfm-lam10"][2:4] and "50.0" in shared[2]
    assert rows["arfm-M5"][2] == "–"
