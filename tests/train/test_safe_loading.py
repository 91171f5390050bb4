"""Checkpoints run no code when loaded, in either checkpoint layout."""

import pickle
import random
from pathlib import Path

import numpy as np
import pytest
import torch

from arfm.train.checkpoint import (
    checkpoint_step,
    load_training_state,
    resolve_checkpoint,
    restore_rng,
)


class _Payload:
    """A pickle that runs code when unpickled: it writes a marker file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _crafted_checkpoint(root, marker, old_layout=False):
    """A run folder whose checkpoint's training state is a pickle that runs code, in today's
    layout (checkpoints/000010/{pretrained_model,training_state}, last a link) or the earlier
    one (checkpoints/step_00000010/, last a text file)."""
    checkpoints = root / "checkpoints"
    if old_layout:
        ckpt = state = checkpoints / "step_00000010"
        state.mkdir(parents=True)
        (checkpoints / "last").write_text("step_00000010\n")
    else:
        ckpt, state = (
            checkpoints / "000010" / "pretrained_model",
            checkpoints / "000010" / "training_state",
        )
        ckpt.mkdir(parents=True)
        state.mkdir()
        (checkpoints / "last").symlink_to("000010")
    (ckpt / "model.safetensors").write_bytes(b"")
    with open(state / "training_state.pt", "wb") as f:
        pickle.dump({"step": 10, "x": _Payload(marker)}, f)
    return ckpt


@pytest.mark.parametrize("old_layout", [False, True])
def test_a_crafted_training_state_is_refused_without_running(tmp_path, old_layout):
    marker = tmp_path / "pwned"
    ckpt = _crafted_checkpoint(tmp_path / "run", marker, old_layout)
    assert resolve_checkpoint(tmp_path / "run") == ckpt
    also = [] if old_layout else [ckpt.parent, tmp_path / "run" / "checkpoints" / "last"]
    for given in (ckpt, *also):
        with pytest.raises(ValueError, match="cannot be read safely"):
            load_training_state(given)
    assert not marker.exists()


def test_bench_dry_run_reads_no_checkpoint(tmp_path, capsys):
    from arfm.cli import main

    marker = tmp_path / "pwned"
    run = tmp_path / "bench" / "runs" / "tiny" / "fm" / "seed0"
    _crafted_checkpoint(run, marker)
    args = ["bench", "--protocol", "multitask", "--preset", "ci", "--seeds", "0"]
    assert main([*args, "--methods", "fm", "--out", str(tmp_path / "bench"), "--dry_run"]) == 0
    assert not marker.exists()
    assert "train tiny fm seed 0" in capsys.readouterr().out


def test_the_step_comes_from_the_folder_name(tmp_path):
    for name in ("000500", "000500/pretrained_model", "000500/training_state", "step_00000500"):
        assert checkpoint_step(tmp_path / name) == 500
    assert checkpoint_step(tmp_path / "1234567") == 1234567  # past six digits, as LeRobot's
    (tmp_path / "last").symlink_to("000500")  # nothing behind it: the link alone is read
    assert checkpoint_step(tmp_path / "last") == checkpoint_step(tmp_path / "last/pretrained_model")
    for name in ("pretrained_model", "run", "step_", "0x10", "٣"):
        with pytest.raises(ValueError, match="checkpoints/NNNNNN/pretrained_model"):
            checkpoint_step(tmp_path / name)


@pytest.mark.parametrize("target", ["../../elsewhere", str(Path("/tmp")), "..", "a/../../b"])
@pytest.mark.parametrize("kind", ["link", "text file"])
def test_a_last_that_leaves_the_run_is_never_followed(labelled_dataset, tmp_path, target, kind):
    """A ``last`` (a link, or the earlier layout's text file) naming anything but a checkpoint
    beside it is refused by every reader and by --resume, whatever it names."""
    from arfm.train.loop import Trainer, TrainingError
    from tests.train.conftest import tiny_config

    outside = tmp_path / "elsewhere" / "pretrained_model"
    outside.mkdir(parents=True)
    (outside / "model.safetensors").write_bytes(b"")
    run = tmp_path / "a" / "run"
    last = run / "checkpoints" / "last"
    last.parent.mkdir(parents=True)
    last.symlink_to(target) if kind == "link" else last.write_text(target + "\n")
    for given in (run, run / "checkpoints"):
        with pytest.raises(ValueError, match="not to a checkpoint beside it"):
            resolve_checkpoint(given)
    if kind == "link":
        with pytest.raises(ValueError, match="not to a checkpoint beside it"):
            checkpoint_step(last)
    with pytest.raises(TrainingError, match=r"--resume: .*not to a checkpoint beside it"):
        Trainer(tiny_config(labelled_dataset, run, method="fm"), resume=True, progress=False)


def test_rng_states_round_trip_in_the_safe_format_and_the_old_one(tmp_path):
    from arfm.train.checkpoint import _numpy_rng_state

    np.random.seed(5)
    random.seed(5)
    state = {
        "torch": torch.get_rng_state(),
        "numpy": _numpy_rng_state(),
        "python": random.getstate(),
    }
    expected = (np.random.rand(3), random.random(), torch.rand(2))
    for numpy_state in (state["numpy"], "legacy"):
        ckpt = tmp_path / f"step_{0 if numpy_state == 'legacy' else 1:08d}"
        ckpt.mkdir()
        np.random.seed(5)
        saved = dict(state, numpy=np.random.get_state() if numpy_state == "legacy" else numpy_state)
        torch.save({"step": 1, "rng": saved}, ckpt / "training_state.pt")
        np.random.seed(0), random.seed(0), torch.manual_seed(0)
        restore_rng(load_training_state(ckpt)["rng"])
        assert np.array_equal(np.random.rand(3), expected[0])
        assert random.random() == expected[1]
        assert torch.equal(torch.rand(2), expected[2])
