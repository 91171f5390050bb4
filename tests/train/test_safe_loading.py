"""Checkpoints run no code when loaded (issue: nothing executed), and old ones still load."""

import pickle
import random

import numpy as np
import pytest
import torch

from arfm.train.checkpoint import (
    checkpoint_step,
    load_training_state,
    restore_rng,
)


class _Payload:
    """A pickle that runs code when unpickled: it writes a marker file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _crafted_checkpoint(root, marker):
    ckpt = root / "checkpoints" / "step_00000010"
    ckpt.mkdir(parents=True)
    (root / "checkpoints" / "last").write_text("step_00000010\n")
    (ckpt / "model.safetensors").write_bytes(b"")
    with open(ckpt / "training_state.pt", "wb") as f:
        pickle.dump({"step": 10, "x": _Payload(marker)}, f)
    return ckpt


def test_a_crafted_training_state_is_refused_without_running(tmp_path):
    marker = tmp_path / "pwned"
    ckpt = _crafted_checkpoint(tmp_path / "run", marker)
    with pytest.raises(ValueError, match="cannot be read safely"):
        load_training_state(ckpt)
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
    assert checkpoint_step(tmp_path / "step_00000500") == 500
    with pytest.raises(ValueError, match="step_NNNNNNNN"):
        checkpoint_step(tmp_path / "pretrained_model")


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
