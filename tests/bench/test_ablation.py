"""The ablation protocol: its grid, its plan, and a tiny run end to end."""

import pytest

from arfm.bench import ablation
from arfm.bench.protocols import BenchConfig, plan, run_bench


def test_the_plan_lists_every_grid_point():
    cfg = BenchConfig(protocol="ablation", preset="ci", seeds=(0, 1), out="nowhere")
    names = {a.name for a in ablation.arms()}
    assert names == {
        "fm", "rwr", *(f"arfm-lam{lam:g}" for lam in (5e-5, 5e-4, 5e-3, 5e-2, 5e-1, 5)),
        "arfm-auto0.6", "arfm-auto0.8", "arfm-auto0.9", "arfm-M1", "arfm-M5", "arfm-M10", "arfm-M20",
    }  # fmt: skip
    items = [i["what"] for i in plan(cfg)]
    for name in names:
        for seed in (0, 1):
            assert f"train tiny {name} seed {seed}" in items
            for sigma in ("0", "0.2"):
                assert f"eval tiny {name} seed {seed} noise {sigma}" in items
    assert cfg.suites == ("tiny",) and cfg.noise == (0.0, 0.2)


def test_an_arm_sets_only_its_own_solver_setting():
    from arfm.bench.stages import PipelineConfig, train_config

    base = PipelineConfig(lam=10.0)
    by_name = {a.name: a for a in ablation.arms()}

    def solver(name):
        return train_config(
            ablation.arm_config(base, by_name[name]), "d", "arfm", "o"
        ).objective.solver

    assert (solver("arfm-lam0.005").lam, solver("arfm-lam0.005").iters) == (5e-3, 20)
    assert (solver("arfm-auto0.6").lam, solver("arfm-auto0.6").target_ess) == ("auto", 0.6)
    assert (solver("arfm-M5").lam, solver("arfm-M5").iters) == (10.0, 5)


@pytest.mark.slow
@pytest.mark.sim
def test_a_small_ablation_runs_and_reports(tmp_path, monkeypatch, ci_bench_out):
    monkeypatch.setattr(ablation, "LAMBDAS", (5e-4, 5.0))
    monkeypatch.setattr(ablation, "TARGETS", (0.8,))
    monkeypatch.setattr(ablation, "ITERS", (1, 20))
    cfg = BenchConfig(
        protocol="ablation", preset="ci", seeds=(0,), out=str(ci_bench_out("a")), progress=False
    )
    text = run_bench(cfg).read_text()
    for arm in ("fm", "rwr", "arfm-lam0.0005", "arfm-lam5", "arfm-auto0.8", "arfm-M1", "arfm-M20"):
        assert f"| {arm} |" in text
    assert "λ = auto, target ESS 0.8" in text and "M = 1 (λ = 1)" in text
    assert (tmp_path / "a" / "ablation_lambda.png").stat().st_size > 0
    assert (tmp_path / "a" / "ablation_iters.png").stat().st_size > 0
    assert all(item["done"] for item in plan(cfg))
