"""Experiment trackers: Weights & Biases (--wandb.*) and TensorBoard (--run.tensorboard) receive
train_log.jsonl's rows, and a missing package stops the run before any work."""

import dataclasses
import importlib.machinery
import json
import sys
import types

import pytest

from arfm.train.loop import Trainer, TrainingError
from arfm.train.tracking import WandbConfig
from tests.train.conftest import tiny_config


def _log(out):
    return [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]


def _with(cfg, wandb=None, **run):
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, **run))
    return dataclasses.replace(cfg, wandb=wandb) if wandb is not None else cfg


@pytest.mark.parametrize(
    ("package", "options", "message"),
    [
        ("wandb", {"wandb": WandbConfig(enable=True)}, "--wandb.enable true needs the wandb"),
        ("tensorboard", {"tensorboard": True}, "--run.tensorboard true needs the tensorboard"),
    ],
)
def test_a_missing_tracker_package_stops_the_run_before_work(
    labelled_dataset, tmp_path, monkeypatch, package, options, message
):
    monkeypatch.setitem(sys.modules, package, None)  # not importable, installed or not
    out = tmp_path / "run"
    cfg = _with(tiny_config(labelled_dataset, out, method="fm", steps=2), **options)
    with pytest.raises(TrainingError, match=rf"{message} package.*pip install {package}"):
        Trainer(cfg, progress=False)
    assert not out.exists()


def test_wandb_disabled_needs_no_package(labelled_dataset, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "wandb", None)
    off = WandbConfig(enable=True, mode="disabled")
    cfg = _with(tiny_config(labelled_dataset, tmp_path, method="fm", steps=1), off)
    Trainer(cfg, progress=False).fit()
    assert [r["step"] for r in _log(tmp_path)] == [1]


class _FakeRun:
    def __init__(self, kwargs):
        self.kwargs, self.id, self.rows, self.finished = kwargs, kwargs["id"] or "run-1", [], False

    def log(self, row, step):
        self.rows.append((step, row))

    def finish(self):
        self.finished = True


@pytest.fixture
def fake_wandb(monkeypatch):
    """A stand-in ``wandb`` module that records what the trainer hands it."""
    module = types.ModuleType("wandb")
    module.__spec__ = importlib.machinery.ModuleSpec("wandb", None)
    module.runs = []

    def init(**kwargs):
        module.runs.append(_FakeRun(kwargs))
        return module.runs[-1]

    module.init = init
    monkeypatch.setitem(sys.modules, "wandb", module)
    return module


def test_wandb_gets_every_logged_row_the_config_and_the_folder(
    labelled_dataset, tmp_path, fake_wandb
):
    out = tmp_path / "run"
    on = WandbConfig(enable=True, project="p", mode="offline")
    cfg = _with(tiny_config(labelled_dataset, out, method="arfm", steps=4, save_every=2), on)
    Trainer(_with(cfg, steps=2), progress=False).fit()
    (first,) = fake_wandb.runs
    assert first.finished
    kw = first.kwargs
    assert (kw["project"], kw["mode"], kw["dir"], kw["id"]) == ("p", "offline", str(out), None)
    saved = json.loads((out / "train_config.json").read_text())
    assert kw["config"] == {**saved, "out": str(out)}
    rows = _log(out)
    assert first.rows == [(r["step"], {k: v for k, v in r.items() if k != "step"}) for r in rows]
    assert {"train/loss", "train/alpha", "train/ess_frac"} <= first.rows[0][1].keys()
    # --resume continues the same wandb run, with the rows after the checkpoint.
    Trainer(cfg, resume=True, progress=False).fit()
    second = fake_wandb.runs[1]
    assert (second.kwargs["id"], second.kwargs["resume"]) == ("run-1", "allow")
    assert [step for step, _ in second.rows] == [3, 4]
    assert second.rows == [
        (r["step"], {k: v for k, v in r.items() if k != "step"}) for r in _log(out)[2:]
    ]


def test_the_wandb_settings_may_change_on_resume(labelled_dataset, tmp_path, fake_wandb):
    out = tmp_path / "run"
    cfg = tiny_config(labelled_dataset, out, method="fm", steps=2, save_every=1)
    Trainer(_with(cfg, steps=1), progress=False).fit()
    Trainer(_with(cfg, WandbConfig(enable=True, mode="offline")), resume=True, progress=False).fit()
    assert [step for step, _ in fake_wandb.runs[0].rows] == [2]


def test_wandb_offline_writes_its_run_files(labelled_dataset, tmp_path, monkeypatch):
    pytest.importorskip("wandb")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_DIR", str(tmp_path / "elsewhere"))
    monkeypatch.setenv("WANDB_SILENT", "true")
    out = tmp_path / "run"
    cfg = _with(tiny_config(labelled_dataset, out, method="fm", steps=2), WandbConfig(enable=True))
    Trainer(cfg, progress=False).fit()
    runs = list((out / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and json.loads((out / "wandb_run.json").read_text())["id"] in runs[0].name


def test_tensorboard_gets_every_logged_row(labelled_dataset, tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "run"
    cfg = _with(tiny_config(labelled_dataset, out, method="fm", steps=3), tensorboard=True)
    Trainer(cfg, progress=False).fit()
    events = EventAccumulator(str(out / "tensorboard"))
    events.Reload()
    scalars, rows = events.Scalars("train/loss"), _log(out)
    assert [e.step for e in scalars] == [r["step"] for r in rows] == [1, 2, 3]
    assert [e.value for e in scalars] == pytest.approx([r["train/loss"] for r in rows])  # float32
