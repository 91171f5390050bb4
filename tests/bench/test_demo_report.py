"""The demo report's lead: the recipe against fm, pooled over noise levels, with its verdict."""

import pytest

from arfm.bench.demo import lead_lines
from arfm.bench.report import Cell
from arfm.eval.metrics import newcombe_interval, wilson_interval


def _cells(fm: tuple[int, int], recipe: tuple[int, int]) -> dict:
    """Two noise levels per method, the successes split between them."""
    return {
        "fm": {"0": Cell(fm[0], 50), "0.2": Cell(fm[1], 50)},
        "fm_adv": {"0": Cell(recipe[0], 50), "0.2": Cell(recipe[1], 50)},
    }


def test_lead_pools_the_noise_levels_and_gives_newcombe_difference():
    lines = lead_lines(_cells(fm=(20, 10), recipe=(40, 30)))
    (row,) = [line for line in lines if line.startswith("- **fm_adv**")]
    lo, hi = newcombe_interval(70, 100, 30, 100)
    (wl, wh), (fl, fh) = wilson_interval(70, 100), wilson_interval(30, 100)
    assert (
        f"70.0 [{100 * wl:.1f}, {100 * wh:.1f}] against fm 30.0 [{100 * fl:.1f}, {100 * fh:.1f}]"
        in row
    )
    assert row.endswith(f"+40.0 points [{100 * lo:+.1f}, {100 * hi:+.1f}]")
    assert lines[-1].startswith("**Resolved: fm_adv above fm**")


@pytest.mark.parametrize(
    ("fm", "recipe", "verdict"),
    [
        ((25, 20), (20, 18), "**Not resolved:**"),  # 45 vs 38 of 100: overlapping intervals
        ((40, 35), (10, 5), "**Resolved: fm above fm_adv**"),
    ],
)
def test_lead_says_when_the_intervals_overlap_or_point_the_other_way(fm, recipe, verdict):
    assert lead_lines(_cells(fm, recipe))[-1].startswith(verdict)


def test_lead_needs_fm_and_leaves_the_verdict_out_without_the_recipe():
    assert lead_lines({"arfm": {"0": Cell(5, 10)}}) == []
    lines = lead_lines({"fm": {"0": Cell(5, 10)}, "arfm": {"0": Cell(7, 10)}})
    assert lines[1].startswith("- **arfm** 70.0 [")
    assert not any("esolved" in line for line in lines)
