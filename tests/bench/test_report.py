import json

import pytest

from arfm.bench.config import BenchConfig
from arfm.bench.layout import eval_path
from arfm.bench.protocols import load_results
from arfm.bench.report import Cell, grid_table, pool, pool_seeds, read_result


def _result(successes_per_task):
    return {"eval/tasks": {t: {"successes": s} for t, s in successes_per_task.items()}}


def test_pool_sums_episodes_over_seeds_and_keeps_per_seed_rates():
    a = _result({"reach": [True, True, False, True], "push": [False, False, True, False]})
    b = _result({"reach": [True, True, True, True], "push": [True, False, True, False]})
    cell = pool([a, b])
    assert (cell.successes, cell.n) == (10, 16)
    assert cell.seed_srs == (0.5, 0.75)
    assert cell.seed_std == pytest.approx(0.1767766953, rel=1e-9)


def test_cell_text_is_percent_with_the_wilson_interval():
    # Wilson 95% interval of 8/10: [0.4902, 0.9433] (computed by hand: z = 1.959964).
    assert Cell(8, 10).text() == "80.0 [49.0, 94.3]"
    assert Cell(8, 10, (0.7, 0.9)).text() == "80.0 [49.0, 94.3] ±14.1"
    assert Cell(0, 0).text() == "–"


def test_pool_seeds_averages_each_seed_over_its_results():
    s0 = [_result({"t": [True, False]}), _result({"t": [False, False]})]
    s1 = [_result({"t": [True, True]}), _result({"t": [True, False]})]
    cell = pool_seeds([s0, s1])
    assert (cell.successes, cell.n, cell.seed_srs) == (4, 8, (0.25, 0.75))


def test_the_average_columns_spread_pairs_each_seed_with_itself():
    # Column y lists its seeds the other way round: seed 0 averages 0.2 and 0.4, and so does
    # seed 1, so the seeds do not differ (lined up by place they would: 0.2 and 0.4).
    a = Cell(6, 20, (0.2, 0.4), (0, 1))
    b = Cell(6, 20, (0.2, 0.4), (1, 0))
    row = grid_table({"fm": {"x": a, "y": b}}, ["x", "y"], average="average").splitlines()[-1]
    assert row.endswith("| 30.0 [18.1, 45.4] ±0.0 |")
    same = {"fm": {"x": a, "y": Cell(6, 20, (0.2, 0.4), (0, 1))}}
    row = grid_table(same, ["x", "y"], average="average").splitlines()[-1]
    assert row.endswith("| 30.0 [18.1, 45.4] ±14.1 |")
    other = {"fm": {"x": a, "y": Cell(6, 20, (0.2, 0.4), (0, 2))}}  # other seeds: no spread
    row = grid_table(other, ["x", "y"], average="average").splitlines()[-1]
    assert row.endswith("| 30.0 [18.1, 45.4] |")
    assert pool_seeds([[_result({"t": [True]})]], seeds=[3]).seeds == (3,)


def test_a_result_without_episodes_is_refused(tmp_path):
    path = tmp_path / "noise0.json"
    path.write_text(json.dumps(_result({"reach": [], "push": []})))
    with pytest.raises(ValueError, match="holds no episode"):
        read_result(path)


def test_grid_table_layout_on_fixed_inputs():
    cells = {
        "fm": {"goal": Cell(5, 10), "long": Cell(2, 10)},
        "arfm": {"goal": Cell(7, 10)},
    }
    text = grid_table(cells, ["goal", "long"], average="average")
    assert text == (
        "| method | goal | long | average |\n"
        "|---|---|---|---|\n"
        "| fm | 50.0 [23.7, 76.3] | 20.0 [5.7, 51.0] | 35.0 [18.1, 56.7] |\n"
        "| arfm | 70.0 [39.7, 89.2] | – | – |\n"  # no average of a row that lacks a column
    )


def _sr(k, n=10):
    """A result with k successes out of n episodes (one task)."""
    return _result({"t": [True] * k + [False] * (n - k)})


def test_gap_closed_on_hand_made_results_and_seeds_paired_across_noise():
    from arfm.bench.multitask import gap_closed
    from arfm.bench.report import paired_seeds

    # fm 2/10 and 4/10, oracle 8/10 and 8/10, arfm 5/10 and 6/10 at sigma 0, seeds 0 and 1.
    by = {
        "fm": {"0": {0: _sr(2), 1: _sr(4)}},
        "fm_oracle": {"0": {0: _sr(8), 1: _sr(8)}},
        "arfm": {"0": {0: _sr(5), 1: _sr(6)}},
    }
    (pooled, per_seed) = gap_closed({"goal": by}, ["goal"], ("fm", "fm_oracle", "arfm"), ["0"])[
        ("goal", "arfm")
    ]
    assert pooled == pytest.approx((0.55 - 0.3) / (0.8 - 0.3))
    assert per_seed == pytest.approx([(0.5 - 0.2) / 0.6, (0.6 - 0.4) / 0.4])
    # A seed missing at one noise level is left out of everything that averages over noise.
    noisy = {"0.1": {0: _sr(1), 2: _sr(3)}, "0.2": {0: _sr(1), 1: _sr(2), 2: _sr(3)}}
    assert paired_seeds(noisy, ["0.1", "0.2"]) == [0, 2]


def test_a_malformed_evaluation_file_is_named_by_the_tables(tmp_path):
    """bench --report_only reads every evaluation JSON: a truncated one or one without the
    per-episode successes is named with what to do, not a KeyError."""
    cfg = BenchConfig(protocol="multitask", preset="ci", seeds=(0,), out=str(tmp_path))
    good = _result({"reach-v3": [True, False]})
    paths = [
        eval_path(tmp_path, s, m, 0, sigma)
        for s in cfg.suites
        for m in cfg.names
        for sigma in cfg.noise
    ]
    for path in paths:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(good))
    assert read_result(paths[0]) == good
    paths[-1].write_text(json.dumps({"success_rate": 0.5}))
    with pytest.raises(ValueError, match=rf"{paths[-1].name} is not an evaluation result"):
        load_results(cfg)
    paths[-1].write_text('{"eval/tasks": {"reach-v3": {"succ')
    with pytest.raises(ValueError, match=rf"{paths[-1].name} is not valid JSON .*move it away"):
        load_results(cfg)


def test_the_difference_table_pools_suites_and_pairs_the_seeds_both_methods_have():
    from arfm.bench.report import comparisons, difference_table, points
    from arfm.eval.metrics import newcombe_interval, seed_bootstrap_difference

    assert comparisons(("fm", "rwr", "arfm")) == [("rwr", "fm"), ("arfm", "fm"), ("arfm", "rwr")]
    assert comparisons(("rwr", "arfm")) == [("arfm", "rwr")]
    results = {  # seed 2 of arfm has no fm partner: left out
        "goal": {"fm": {"0": {0: _sr(2), 1: _sr(4)}}, "arfm": {"0": {0: _sr(5), 1: _sr(6), 2: _sr(9)}}},
        "object": {"fm": {"0": {0: _sr(1), 1: _sr(3)}}, "arfm": {"0": {0: _sr(4), 1: _sr(4), 2: _sr(9)}}},
    }  # fmt: skip
    text = difference_table(
        results, ["goal", "object"], comparisons(("fm", "arfm")), {"σ = 0": ["0"]}
    )
    row = next(line for line in text.splitlines() if line.startswith("| σ = 0 | arfm − fm"))
    # seeds 0, 1 over both suites: arfm 19/40, fm 10/40
    low, high = newcombe_interval(19, 40, 10, 40)
    _, b_low, b_high = seed_bootstrap_difference([(9, 20), (10, 20)], [(3, 20), (7, 20)])
    # paired over seeds and states: per seed, goal's 10 episodes then object's, state by state
    from arfm.eval.metrics import paired_state_bootstrap_difference

    def outcomes(goal, obj):
        return [
            [1] * k + [0] * (10 - k) + [1] * j + [0] * (10 - j)
            for k, j in zip(goal, obj, strict=True)
        ]

    _, p_low, p_high = paired_state_bootstrap_difference(
        outcomes((5, 6), (4, 4)), outcomes((2, 4), (1, 3))
    )
    want = (
        f"| +22.5 | [{points(low)}, {points(high)}] | [{points(b_low)}, {points(b_high)}] | "
        f"[{points(p_low)}, {points(p_high)}] | 2 |"
    )
    assert row.endswith(want), row
