"""pi0_mini and its ReinboT variant reproduce their stored numbers (tests/objectives/golden)."""

import json

import pytest

from tests.objectives.golden.make_golden import GOLDEN, compute

# Float32 on one thread: what differs between machines is the last bits of a few reductions.
RTOL, ATOL = 1e-5, 1e-7


@pytest.fixture(scope="module")
def now():
    return compute()


@pytest.fixture(scope="module")
def stored():
    return json.loads(GOLDEN.read_text())


def test_every_case_and_objective_is_stored(now, stored):
    assert {k: sorted(v) for k, v in now.items()} == {k: sorted(v) for k, v in stored.items()}


@pytest.mark.parametrize("case", ["pi0_mini_state", "pi0_mini_pixels", "reinbot_state"])
def test_losses_weights_and_gradients_match_the_golden_numbers(now, stored, case):
    for objective, want in stored[case].items():
        got = now[case][objective]
        where = f"{case}/{objective}"
        assert got["per_sample"] == pytest.approx(want["per_sample"], rel=RTOL, abs=ATOL), where
        assert got["weights"] == pytest.approx(want["weights"], rel=RTOL, abs=ATOL), where
        assert got["loss"] == pytest.approx(want["loss"], rel=RTOL, abs=ATOL), where
        for module, norm in want["grad_norm"].items():
            assert got["grad_norm"][module] == pytest.approx(norm, rel=1e-4, abs=ATOL), (
                where,
                module,
            )
        for key in ("alpha", "aux_loss"):
            if key in want:
                assert got[key] == pytest.approx(want[key], rel=RTOL, abs=ATOL), (where, key)


def test_the_golden_cases_exercise_what_they_claim(stored):
    # Interior alpha* (the solver's numerics matter), non-uniform weights, a real aux loss.
    state = stored["pi0_mini_state"]
    assert 0.01 < state["arfm"]["alpha"] < 5.0
    assert max(state["rwr"]["weights"]) > 1.5 * min(state["rwr"]["weights"])
    assert state["fm"]["weights"] == [pytest.approx(1 / 6)] * 6
    assert stored["reinbot_state"]["reinbot"]["aux_loss"] > 0
