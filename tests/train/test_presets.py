"""The preset a run starts from when --preset is not given, and LeRobot's lambda."""

from __future__ import annotations

import argparse

import pytest

from arfm.core.settings import LEROBOT_SOLVER


def config_of(*argv):
    from arfm.train.cli import add_arguments, build_config

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return build_config(parser.parse_args(list(argv)))


@pytest.mark.lerobot
def test_a_lerobot_policy_without_preset_fine_tunes_with_lam_auto():
    c = config_of("--policy.type", "lerobot:pi0")
    assert c.preset == "finetune"
    assert (c.data.batch_size, c.run.steps, c.run.save_every) == (8, 100_000, 20_000)
    assert c.objective.method == "arfm" and c.objective.solver == LEROBOT_SOLVER
    # LeRobot's optimiser preset for pi0 on top (its 30k-step decay fits inside 100k steps).
    assert (c.optim.lr, c.optim.weight_decay, c.optim.grad_clip) == (2.5e-5, 0.01, 1.0)
    assert (c.optim.warmup_steps, c.optim.decay_steps) == (1000, 30000)


@pytest.mark.lerobot
def test_lerobots_lambda_whatever_the_preset_and_the_options_still_win():
    assert (
        config_of("--policy.type", "lerobot:smolvla", "--preset", "paper").objective.solver.lam
        == "auto"
    )
    assert (
        config_of("--policy.type", "lerobot:pi0", "--preset", "tiny").objective.solver.lam == "auto"
    )
    given = config_of("--policy.type", "lerobot:pi05", "--lam", "0.5", "--batch_size", "32")
    assert given.preset == "finetune" and given.objective.solver.lam == 0.5
    assert given.data.batch_size == 32


def test_pi0_mini_keeps_demo_and_its_presets_lambda():
    c = config_of()
    assert c.preset == "demo" and c.data.batch_size == 64 and c.run.steps == 2000
    assert c.objective.solver.lam == 5e-4
    assert config_of("--preset", "paper").objective.solver.lam == 5e-4
    assert config_of("--policy.type", "pi0_mini", "--lam", "10").objective.solver.lam == 10


@pytest.mark.lerobot
def test_arfm_train_says_which_preset_it_used(tmp_path, capsys):
    from arfm.cli import main

    missing = str(tmp_path / "nothing")
    assert main(["train", "--policy.type", "lerobot:pi0", "--lerobot.tiny", "true",
                 "--dataset", missing, "--out", str(tmp_path / "o")]) == 2  # fmt: skip
    assert "arfm train: preset finetune (the default for lerobot:pi0)" in capsys.readouterr().err
    assert main(["train", "--preset", "tiny", "--dataset", missing]) == 2
    assert "arfm train: preset tiny (--preset)" in capsys.readouterr().err
