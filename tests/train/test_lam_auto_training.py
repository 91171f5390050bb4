"""lam auto in a training run: logged, checkpointed, resumed bit for bit, set from the CLI."""

import argparse
import dataclasses
import json

import pytest
import torch
from safetensors.torch import load_file

from arfm.train import cli as train_cli
from arfm.train.checkpoint import load_training_state, resolve_checkpoint
from arfm.train.loop import Trainer
from tests.train.conftest import tiny_config


def _auto(cfg, out, steps):
    solver = dataclasses.replace(cfg.objective.solver, lam="auto", target_ess=0.7)
    return dataclasses.replace(
        cfg,
        objective=dataclasses.replace(cfg.objective, solver=solver),
        run=dataclasses.replace(cfg.run, out=str(out), steps=steps),
    )


def _log(out):
    return [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_a_resumed_auto_run_is_bit_identical_and_logs_lambda(labelled_dataset, tmp_path):
    cfg = tiny_config(labelled_dataset, tmp_path, steps=8, save_every=4)
    Trainer(_auto(cfg, tmp_path / "straight", 8), progress=False).fit()
    Trainer(_auto(cfg, tmp_path / "resumed", 4), progress=False).fit()
    Trainer(_auto(cfg, tmp_path / "resumed", 8), resume=True, progress=False).fit()

    a, b = _log(tmp_path / "straight"), _log(tmp_path / "resumed")
    assert [r["train/lam"] for r in a] == [r["train/lam"] for r in b]
    assert [r["train/alpha"] for r in a] == [r["train/alpha"] for r in b]
    assert len({r["train/lam"] for r in a}) > 1  # lambda follows the batches
    wa = load_file(str(resolve_checkpoint(tmp_path / "straight") / "model.safetensors"))
    wb = load_file(str(resolve_checkpoint(tmp_path / "resumed") / "model.safetensors"))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    state = load_training_state(resolve_checkpoint(tmp_path / "straight"))["objective"]
    assert set(state) == {"sum_l2", "sum_r", "weight"} and float(state["weight"]) > 0


def test_the_command_line_takes_lam_auto_and_a_number():
    parser = argparse.ArgumentParser()
    train_cli.add_arguments(parser)
    auto = train_cli.build_config(
        parser.parse_args(["--lam", "auto", "--objective.solver.target_ess", "0.6"])
    )
    assert auto.objective.solver.lam == "auto" and auto.objective.solver.target_ess == 0.6
    fixed = train_cli.build_config(parser.parse_args(["--lam", "0.5"]))
    assert fixed.objective.solver.lam == 0.5
    with pytest.raises(SystemExit):
        parser.parse_args(["--lam", "big"])
