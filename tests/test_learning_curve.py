"""benchmarks/learning_curve.py's method names and the runs they configure."""

from pathlib import Path
from types import SimpleNamespace

import pytest

from arfm.data.config import TARGET_SHARE
from tests.scripts import load_script


def _curve():
    return load_script("benchmarks/learning_curve.py")


def _args(**kw):
    base = dict(
        preset="bench",
        lr=None,
        ema=0.999,
        width=None,
        depth=None,
        n_action_steps=None,
        batch_size=None,
        dataset="d",
        temperature=0.5,
        lam=None,
        steps=(1000, 2000),
        threads=0,
    )
    return SimpleNamespace(**{**base, **kw})  # fmt: skip


def test_a_method_name_carries_the_sampler_it_trains_with():
    curve = _curve()
    assert curve.split_method("arfm") == ("arfm", False, None)
    assert curve.split_method("fm+adv") == ("fm", True, None)
    assert curve.split_method("fm_adv@0.15") == ("fm_adv", False, 0.15)
    for bad in ("fm@0.2", "fm_adv@0", "fm_adv@x", "fm+adv@0.2", "fm+x"):
        with pytest.raises(SystemExit, match=r"learning_curve\.py: error"):
            curve.split_method(bad)


def test_a_target_share_reaches_the_sampler_of_the_run():
    curve = _curve()
    shared = curve.train_config(_args(), "fm_adv@0.15", 1, 2000, Path("o"))
    assert (shared.data.sampling, shared.data.sampling_temperature) == ("advantage", "auto")
    assert shared.data.sampling_target_share == 0.15
    default = curve.train_config(_args(), "fm_adv", 1, 2000, Path("o"))
    assert default.data.sampling_target_share == TARGET_SHARE
    fixed = curve.train_config(_args(temperature=0.25), "fm+adv", 0, 1000, Path("o"))
    assert (fixed.data.sampling_temperature, fixed.data.sampling_unit) == (0.25, "episode")
    assert shared.optim.final_lr == shared.optim.lr  # flat: a checkpoint is a shorter run


def test_threads_reach_the_trainer():
    """The trainer chooses its own thread count from run.threads: --threads 1 must be that."""
    curve = _curve()
    assert curve.train_config(_args(threads=1), "fm", 0, 1000, Path("o")).run.threads == 1
    assert curve.train_config(_args(), "fm", 0, 1000, Path("o")).run.threads is None  # auto


def _cell(per_seed: dict) -> dict:
    return {"counts": {k: [s, 20] for k, s in per_seed.items()}}


def test_differences_pair_seeds_with_fm_and_are_left_out_without_another_method():
    curve = _curve()
    table = {"fm": {4000: _cell({0: 10, 1: 12})}, "fm_adv": {4000: _cell({0: 15, 1: 17})}}
    lines = curve.differences(table, [4000])
    row = next(line for line in lines if line.startswith("| fm_adv"))
    assert row.startswith("| fm_adv | +25.0 [")  # (15 - 10) / 20 and (17 - 12) / 20: +25 points
    unpaired = {**table, "rwr": {4000: _cell({0: 15})}}  # seed 1 missing: no paired difference
    assert "| rwr | – |" in curve.differences(unpaired, [4000])
    assert curve.differences({"fm": table["fm"]}, [4000]) == []
    assert curve.differences({"fm_adv": table["fm_adv"]}, [4000]) == []


def test_differences_are_taken_from_the_reference_method():
    curve = _curve()
    table = {
        "fm_adv@0.1": {4000: _cell({0: 18, 1: 16})},
        "fm_adv@0.3": {4000: _cell({0: 14, 1: 12})},
    }
    lines = curve.differences(table, [4000], ref="fm_adv@0.3")
    assert any(line.startswith("| fm_adv@0.1 | +20.0 [") for line in lines)
    assert "SR minus fm_adv@0.3's" in "".join(lines)
