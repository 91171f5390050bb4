"""Checkpoints in LeRobot's layout (checkpoints/NNNNNN/{pretrained_model,training_state}, last a
relative link): what a run writes, that every reader follows it, that writing it is atomic, and
what is kept of the earlier layout (checkpoints/step_NNNNNNNN/)."""

import dataclasses
import json
import os
import shutil

import pytest
import torch
from safetensors.torch import load_file

from arfm.eval.loaders import load_checkpoint
from arfm.train import checkpoint as ckpt_io
from arfm.train.checkpoint import (
    checkpoint_at,
    checkpoint_step,
    load_policy,
    load_training_state,
    resolve_checkpoint,
)
from arfm.train.loop import Trainer, TrainingError
from tests.train.conftest import tiny_config


def _with_ema(cfg):
    return dataclasses.replace(cfg, optim=dataclasses.replace(cfg.optim, ema_decay=0.9))


def _equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def ema_run(labelled_dataset, tmp_path_factory):
    """A 4-step pi0_mini run keeping an EMA, with checkpoints at steps 2 and 4."""
    out = tmp_path_factory.mktemp("layout") / "run"
    cfg = _with_ema(tiny_config(labelled_dataset, out, method="fm", steps=4, save_every=2))
    Trainer(cfg, progress=False).fit()
    return out


def test_a_run_writes_lerobots_layout(ema_run):
    root = ema_run / "checkpoints"
    assert sorted(os.listdir(root)) == ["000002", "000004", "last"]  # no temporary left
    assert root.joinpath("last").is_symlink() and os.readlink(root / "last") == "000004"
    for step in (2, 4):
        ckpt = root / f"{step:06d}"
        assert {p.name for p in (ckpt / "pretrained_model").iterdir()} == {
            "config.json", "model.safetensors", "train_config.json",
        }  # fmt: skip
        assert {p.name for p in (ckpt / "training_state").iterdir()} == {
            "training_state.pt", "training_step.json", "training_weights.safetensors",
        }  # fmt: skip
        assert json.loads((ckpt / "training_state" / "training_step.json").read_text()) == {
            "step": step
        }
        assert load_training_state(ckpt / "pretrained_model")["step"] == step


def test_the_pretrained_model_holds_the_weights_evaluated_with(ema_run):
    """With an EMA, pretrained_model/model.safetensors is the EMA (what arfm eval and any LeRobot
    loader read); the raw weights being trained are in training_state/ for --resume."""
    ckpt = ema_run / "checkpoints" / "000004"
    pretrained = load_file(ckpt / "pretrained_model" / "model.safetensors")
    raw = load_file(ckpt / "training_state" / "training_weights.safetensors")
    assert not _equal(pretrained, raw)
    evaluated, _ = load_policy(ema_run)
    assert _equal(evaluated.state_dict(), pretrained)
    trained, _ = load_policy(ema_run, prefer_ema=False)
    assert _equal(trained.state_dict(), raw)


def test_every_reader_finds_the_checkpoint_by_any_of_its_names(ema_run):
    root = ema_run / "checkpoints"
    newest = root / "000004" / "pretrained_model"
    given = [ema_run, root, root / "000004", newest, root / "last", root / "last/pretrained_model"]
    for path in given:
        assert resolve_checkpoint(path) == newest, path  # the link resolved: one checkpoint
    for path in given[2:]:
        assert checkpoint_step(path) == 4, path
    assert checkpoint_at(ema_run, 2) == root / "000002" / "pretrained_model"
    with pytest.raises(FileNotFoundError, match="no checkpoint of step 3"):
        checkpoint_at(ema_run, 3)
    # arfm eval --checkpoint: a run, a checkpoint folder, or a pretrained_model folder.
    weights = load_file(newest / "model.safetensors")
    for path in (ema_run, root / "000004", newest):
        loaded = load_checkpoint(path)
        assert _equal(loaded.policy.policy.state_dict(), weights)


def test_init_from_a_pretrained_model_folder_starts_from_its_weights(ema_run, labelled_dataset):
    pretrained = ema_run / "checkpoints" / "000002" / "pretrained_model"
    cfg = tiny_config(
        labelled_dataset, ema_run.parent / "tuned", method="fm", steps=2, init_from=str(pretrained)
    )
    trainer = Trainer(cfg, progress=False)
    start = {k: v.detach() for k, v in trainer.policy.state_dict().items()}
    trainer.close()
    assert _equal(start, load_file(pretrained / "model.safetensors"))


def _tiny_policy_and_optimizer(dataset):
    from arfm.train.optim import build_optimizer
    from arfm.train.policy import build_policy

    cfg = tiny_config(dataset, "unused", method="fm")
    policy = build_policy(cfg)
    return cfg, policy, build_optimizer(policy.parameters(), cfg.optim)


def test_saving_replaces_last_and_never_writes_through_it(labelled_dataset, tmp_path):
    cfg, policy, optimizer = _tiny_policy_and_optimizer(labelled_dataset)
    victim = tmp_path / "victim.txt"
    victim.write_text("mine")
    root = tmp_path / "run" / "checkpoints"
    root.mkdir(parents=True)
    (root / "last").symlink_to(victim)  # planted: a writer following it would clobber it
    ckpt_io.save_checkpoint(tmp_path / "run", 3, policy, cfg, optimizer, None)
    assert victim.read_text() == "mine"
    assert os.readlink(root / "last") == "000003"
    (root / "last").unlink()
    (root / "last").write_text("step_00000001\n")  # the earlier layout's text file
    ckpt_io.save_checkpoint(tmp_path / "run", 5, policy, cfg, optimizer, None)
    assert os.readlink(root / "last") == "000005"


def test_an_interrupted_save_leaves_the_previous_checkpoint_and_last(
    labelled_dataset, tmp_path, monkeypatch
):
    cfg, policy, optimizer = _tiny_policy_and_optimizer(labelled_dataset)
    out = tmp_path / "run"
    ckpt_io.save_checkpoint(out, 2, policy, cfg, optimizer, None)

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", killed)
    with pytest.raises(KeyboardInterrupt):
        ckpt_io.save_checkpoint(out, 4, policy, cfg, optimizer, None)
    assert os.readlink(out / "checkpoints" / "last") == "000002"
    visible = [p for p in os.listdir(out / "checkpoints") if not p.startswith(".")]
    assert sorted(visible) == ["000002", "last"]
    assert checkpoint_step(resolve_checkpoint(out)) == 2


def _as_old_layout(run, step):
    """Rewrite a run's newest checkpoint into the earlier layout, as an earlier arfm wrote it:
    the raw weights as model.safetensors, the EMA beside them, last a text file."""
    new = run / "checkpoints" / f"{step:06d}"
    old = run / "checkpoints" / f"step_{step:08d}"
    shutil.copytree(new / "pretrained_model", old)
    os.replace(old / "model.safetensors", old / "ema.safetensors")
    shutil.copy(new / "training_state" / "training_weights.safetensors", old / "model.safetensors")
    shutil.copy(new / "training_state" / "training_state.pt", old / "training_state.pt")
    shutil.rmtree(new)
    (run / "checkpoints" / "last").unlink()
    (run / "checkpoints" / "last").write_text(old.name + "\n")
    return old


def test_an_old_layout_run_evaluates_and_fine_tunes_but_does_not_resume(labelled_dataset, tmp_path):
    out = tmp_path / "run"
    cfg = _with_ema(tiny_config(labelled_dataset, out, method="fm", steps=2))
    Trainer(cfg, progress=False).fit()
    ema = load_file(out / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors")
    old = _as_old_layout(out, 2)
    assert resolve_checkpoint(out) == old and checkpoint_step(old) == 2
    assert checkpoint_at(out, 2) == old
    evaluated, config = load_policy(out)
    assert _equal(evaluated.state_dict(), ema) and config.run.steps == 2  # its EMA, as before
    tuned = tiny_config(labelled_dataset, tmp_path / "tuned", method="fm", init_from=str(out))
    trainer = Trainer(tuned, progress=False)
    assert _equal({k: v.detach() for k, v in trainer.policy.state_dict().items()}, ema)
    trainer.close()
    longer = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, steps=4))
    with pytest.raises(TrainingError, match=r"earlier layout \(step_00000002\).*new --out"):
        Trainer(longer, resume=True, progress=False)
