"""A checkpoint that cannot be written (a full disk) fails with the folder and the space it needs,
leaves no partial folder, and keeps the last checkpoint; leftovers of dead processes are cleared."""

from __future__ import annotations

import os
import subprocess
import sys
from collections import namedtuple

import pytest
import torch

from arfm.train import checkpoint as ckpt_io
from arfm.train.loop import Trainer
from tests.train.conftest import tiny_config

Usage = namedtuple("Usage", "total used free")


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_a_full_disk_is_named_cleaned_up_and_the_last_checkpoint_kept(
    labelled_dataset, tmp_path, monkeypatch
):
    out = tmp_path / "run"
    real_save, calls = torch.save, []

    def failing_save(obj, path, *args, **kwargs):
        calls.append(path)
        if len(calls) == 2:  # the second checkpoint: PyTorch's C++ writer on a full disk
            raise RuntimeError("basic_ios::clear: iostream error")
        return real_save(obj, path, *args, **kwargs)

    monkeypatch.setattr(ckpt_io.torch, "save", failing_save)
    monkeypatch.setattr(ckpt_io.shutil, "disk_usage", lambda path: Usage(10**9, 10**9, 4096))
    trainer = Trainer(tiny_config(labelled_dataset, out, steps=4, save_every=2), progress=False)
    with pytest.raises(ckpt_io.CheckpointWriteError) as err:
        trainer.fit()
    message = str(err.value)
    assert f"no space to save a checkpoint in {out / 'checkpoints'}" in message
    assert "MB, 0.0 MB are free" in message and "--resume" in message
    assert float(message.split("needs about ")[1].split(" MB")[0]) > 0
    left = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert left == ["000002", "last"]  # no .000004.tmp-PID folder
    assert os.readlink(out / "checkpoints" / "last") == "000002"


def test_another_write_error_is_named_without_blaming_the_disk(
    labelled_dataset, tmp_path, monkeypatch
):
    def failing_save(obj, path, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(ckpt_io.torch, "save", failing_save)
    trainer = Trainer(tiny_config(labelled_dataset, tmp_path / "run", steps=2), progress=False)
    with pytest.raises(ckpt_io.CheckpointWriteError, match=r"could not be written .*Permission"):
        trainer.fit()
    assert [p.name for p in (tmp_path / "run" / "checkpoints").iterdir()] == []


def test_checkpoint_bytes_counts_weights_ema_and_optimiser_moments():
    model = torch.nn.Linear(10, 3)  # 33 float32 parameters
    opt = torch.optim.AdamW(model.parameters())
    assert ckpt_io.checkpoint_bytes(model, opt, None) == 33 * 4
    model(torch.ones(1, 10)).sum().backward()
    opt.step()  # two moments per parameter, plus a step count per tensor
    moments = 2 * 33 * 4 + sum(
        s["step"].numel() * s["step"].element_size() for s in opt.state.values()
    )
    assert ckpt_io.checkpoint_bytes(model, opt, {}) == 2 * 33 * 4 + moments


def test_leftovers_of_dead_processes_are_cleared_and_a_set_aside_checkpoint_restored(tmp_path):
    root = tmp_path / "checkpoints"
    dead, mine = _dead_pid(), os.getpid()
    (root / f".000010.tmp-{dead}" / "training_state").mkdir(parents=True)
    (root / f".000020.old-{dead}").mkdir()
    (root / f".000020.old-{dead}" / "marker").write_text("the only copy")
    (root / f".000030.tmp-{mine}").mkdir()  # this process's own: kept
    os.symlink("000020", root / f".last.tmp-{dead}")
    (root / ".notes-x").write_text("not arfm's")  # not a pid: left alone
    ckpt_io.clear_stale(root)
    assert sorted(p.name for p in root.iterdir()) == [
        ".000030.tmp-" + str(mine),
        ".notes-x",
        "000020",
    ]
    assert (root / "000020" / "marker").read_text() == "the only copy"
