"""One writer per run folder, resume that survives moves and names what differs, clean logs."""

import dataclasses
import json
import os
import shutil

import pytest

from arfm.train.loop import Trainer, TrainingError
from tests.lock_holder import held_by_another_process
from tests.synthetic import make_metaworld_like
from tests.train.conftest import tiny_config


def _log(out):
    return [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]


def test_a_second_writer_meets_the_lock_and_a_killed_holder_leaves_none(labelled_dataset, tmp_path):
    out = tmp_path / "run"
    with held_by_another_process(out, "arfm train (holder)") as pid:
        with pytest.raises(TrainingError, match=rf"pid {pid} .*another output folder"):
            Trainer(tiny_config(labelled_dataset, out, method="fm", steps=2), progress=False)
        assert not (out / "train_config.json").exists()  # nothing written by the refused run
    # kill -9 released the lock with the process: the folder is usable at once.
    Trainer(tiny_config(labelled_dataset, out, method="fm", steps=2), progress=False).fit()
    assert [r["step"] for r in _log(out)] == [1, 2]


@pytest.mark.slow
def test_a_moved_run_with_a_moved_dataset_resumes_and_a_changed_one_is_named(tmp_path, monkeypatch):
    data = make_metaworld_like(tmp_path / "data", episodes=4, length=16)
    cfg = tiny_config(data, tmp_path / "run", method="fm", steps=4, save_every=2)
    Trainer(
        dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, steps=2)), progress=False
    ).fit()
    shutil.move(tmp_path / "run", tmp_path / "moved")
    shutil.move(data, tmp_path / "data2")
    moved = dataclasses.replace(
        cfg,
        data=dataclasses.replace(cfg.data, dataset=str(tmp_path / "data2")),
        run=dataclasses.replace(cfg.run, out=str(tmp_path / "moved")),
    )
    Trainer(moved, resume=True, progress=False).fit()
    assert [r["step"] for r in _log(tmp_path / "moved")] == [1, 2, 3, 4]

    # A relative spelling of the same folder is the same dataset.
    monkeypatch.chdir(tmp_path)
    relative = dataclasses.replace(
        moved,
        data=dataclasses.replace(moved.data, dataset="data2"),
        run=dataclasses.replace(moved.run, steps=5),
    )
    Trainer(relative, resume=True, progress=False).fit()
    # Another dataset, and another option: both named in the refusal.
    other = make_metaworld_like(tmp_path / "other", episodes=5, length=16)
    changed = dataclasses.replace(
        relative,
        data=dataclasses.replace(relative.data, dataset=str(other), batch_size=4),
        run=dataclasses.replace(relative.run, steps=6),
    )
    with pytest.raises(
        TrainingError, match=r"--data\.dataset .*--data\.batch_size \(8 in the run, 4 now\)"
    ):
        Trainer(changed, resume=True, progress=False)


def test_resume_below_the_checkpoint_step_is_refused(labelled_dataset, tmp_path):
    out = tmp_path / "run"
    Trainer(tiny_config(labelled_dataset, out, method="fm", steps=3), progress=False).fit()
    with pytest.raises(TrainingError, match="at step 3 already; --steps 2 is below it"):
        Trainer(
            tiny_config(labelled_dataset, out, method="fm", steps=2), resume=True, progress=False
        )


def test_a_fresh_run_after_an_early_kill_starts_a_clean_log(labelled_dataset, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    stale = [{"step": s, "train/loss": 9.0} for s in range(1, 11)]  # killed before any checkpoint
    (out / "train_log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in stale))
    Trainer(tiny_config(labelled_dataset, out, method="fm", steps=3), progress=False).fit()
    assert [r["step"] for r in _log(out)] == [1, 2, 3]


def test_an_output_that_is_a_file_or_read_only_is_refused_before_work(labelled_dataset, tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("mine")
    with pytest.raises(TrainingError, match="is a file"):
        Trainer(tiny_config(labelled_dataset, target, method="fm"), progress=False)
    assert target.read_text() == "mine"
    # A folder that cannot be made (its parent is a file; root ignores read-only modes).
    with pytest.raises(TrainingError, match="cannot write into --out"):
        Trainer(tiny_config(labelled_dataset, target / "run", method="fm"), progress=False)
    if os.geteuid() != 0:
        locked = tmp_path / "ro"
        locked.mkdir()
        locked.chmod(0o500)
        try:
            with pytest.raises(TrainingError, match="cannot write into --out"):
                Trainer(tiny_config(labelled_dataset, locked / "run", method="fm"), progress=False)
        finally:
            locked.chmod(0o700)


def test_a_resumed_run_keeps_the_thread_count_it_started_with(labelled_dataset, tmp_path):
    import torch

    out = tmp_path / "run"
    cfg = tiny_config(labelled_dataset, out, method="fm", steps=2)
    first = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, threads=1))
    before = torch.get_num_threads()
    try:
        Trainer(first, progress=False).fit()
        longer = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, steps=3))
        torch.set_num_threads(2)
        resumed = Trainer(longer, resume=True, progress=False)  # threads not given: the run's
        assert resumed.threads == 1 and torch.get_num_threads() == 1
        resumed.fit()
    finally:
        torch.set_num_threads(before)


def test_resume_with_another_number_of_processes_is_refused(labelled_dataset, tmp_path):
    import torch

    from arfm.train.checkpoint import TRAINING_STATE, checkpoint_at

    out = tmp_path / "run"
    cfg = tiny_config(labelled_dataset, out, method="fm", steps=2)
    Trainer(cfg, progress=False).fit()
    path = checkpoint_at(out, 2).parent / "training_state" / TRAINING_STATE
    state = torch.load(path, weights_only=True)
    assert state["processes"] == 1  # the number of processes of this run
    state["processes"] = 2  # as a run launched on two GPUs records it
    torch.save(state, path)
    longer = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, steps=3))
    with pytest.raises(TrainingError, match=r"trained with 2 process\(es\), this one has 1"):
        Trainer(longer, resume=True, progress=False)
    assert checkpoint_at(out, 2).is_dir()  # a refused resume removes nothing of the run


def test_a_nan_loss_says_whether_a_checkpoint_exists(labelled_dataset, tmp_path, monkeypatch):
    from arfm.policies.pi0_mini import Pi0Mini
    from arfm.policies.protocol import FlowLoss

    original, calls = Pi0Mini.forward, []

    def nan_from(step):
        def forward(self, *args, **kwargs):
            calls.append(1)
            out = original(self, *args, **kwargs)
            if len(calls) >= step:
                return FlowLoss(out.per_sample * float("nan"), out.extras)
            return out

        return forward

    monkeypatch.setattr(Pi0Mini, "forward", nan_from(1))
    with pytest.raises(TrainingError, match=r"loss is nan at step 1.*no checkpoint was written"):
        Trainer(
            tiny_config(labelled_dataset, tmp_path / "a", method="fm", steps=3), progress=False
        ).fit()
    calls.clear()
    monkeypatch.setattr(Pi0Mini, "forward", nan_from(3))
    cfg = tiny_config(labelled_dataset, tmp_path / "b", method="fm", steps=4, save_every=1)
    with pytest.raises(TrainingError, match=r"at step 3.*the checkpoint of step 2 is intact"):
        Trainer(cfg, progress=False).fit()


def test_a_log_planted_as_a_link_is_refused_and_its_target_untouched(labelled_dataset, tmp_path):
    from arfm.cli import main

    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    out = tmp_path / "run"
    out.mkdir()
    (out / "train_log.jsonl").symlink_to(victim)
    argv = ["train", "--preset", "tiny", "--dataset", str(labelled_dataset), "--method", "fm"]
    assert main([*argv, "--steps", "2", "--out", str(out), "--progress", "false"]) == 2
    assert victim.read_text() == "precious\n"


def test_resume_refuses_a_dataset_collected_again_in_place(tmp_path):
    data = make_metaworld_like(tmp_path / "data", episodes=4, length=16)
    cfg = tiny_config(data, tmp_path / "run", method="fm", steps=4, save_every=2)
    Trainer(
        dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, steps=2)), progress=False
    ).fit()
    shutil.rmtree(data)
    make_metaworld_like(data, episodes=5, length=16, seed=3)  # the same path, other data
    with pytest.raises(TrainingError, match="changed since the run began"):
        Trainer(cfg, resume=True, progress=False)


def test_a_torn_last_log_line_is_dropped_on_resume_and_a_broken_one_named(
    labelled_dataset, tmp_path
):
    out = tmp_path / "run"
    cfg = tiny_config(labelled_dataset, out, method="fm", steps=4, save_every=2)
    Trainer(
        dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, steps=3)), progress=False
    ).fit()
    log = out / "train_log.jsonl"
    with log.open("a") as f:
        f.write('{"step": 4, "train/lo')  # a run killed while writing its next row
    Trainer(cfg, resume=True, progress=False).fit()
    assert [r["step"] for r in _log(out)] == [1, 2, 3, 4]
    lines = log.read_text().splitlines()
    log.write_text("\n".join([lines[0], "not json", *lines[1:]]) + "\n")
    longer = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, steps=6))
    with pytest.raises(TrainingError, match=r"train_log\.jsonl line 2 is not a training log row"):
        Trainer(longer, resume=True, progress=False).fit()


def test_no_checkpoint_is_written_of_nan_weights(labelled_dataset, tmp_path):
    from arfm.train.checkpoint import checkpoint_step, resolve_checkpoint

    out = tmp_path / "run"
    cfg = tiny_config(labelled_dataset, out, method="fm", steps=6, save_every=2, log_every=50)
    trainer = Trainer(cfg, progress=False)
    original = trainer.train_step

    def poisoned(step):  # after the first checkpoint, the weights go NaN (an lr of 1e6 does so)
        metrics = original(step)
        if step == 2:
            with __import__("torch").no_grad():
                next(trainer.policy.parameters()).fill_(float("nan"))
        return metrics

    trainer.train_step = poisoned
    with pytest.raises(TrainingError, match=r"NaN or inf at step 4.*step 2 \(finite\) is kept"):
        trainer.fit()
    assert checkpoint_step(resolve_checkpoint(out)) == 2
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["000002", "last"]


@pytest.mark.slow  # two `arfm train` processes, each importing torch and LeRobot
def test_ctrl_c_prints_a_line_not_a_traceback_and_the_run_resumes(labelled_dataset, tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "arfm", "train", "--preset", "tiny", "--progress", "false"]
    cmd += ["--dataset", str(labelled_dataset), "--out", str(out), "--run.save_every", "3"]
    # SIGINT at its default in the child: a shell without job control (CI started in the
    # background) hands its children SIGINT ignored, and Python keeps it so.
    proc = subprocess.Popen(
        [*cmd, "--steps", "100000"],
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 120
        while not (out / "checkpoints" / "last").exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:  # a run that did not stop must not train on after the test
        proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert not list((out / "checkpoints").glob(".*tmp*"))  # no half-written checkpoint
    step = json.loads(
        (out / "checkpoints" / "last" / "training_state" / "training_step.json").read_text()
    )["step"]
    resumed = subprocess.run(
        [*cmd, "--steps", str(step + 3), "--resume"], capture_output=True, text=True, timeout=300
    )
    assert resumed.returncode == 0, resumed.stderr


def test_an_output_inside_the_dataset_is_refused(labelled_dataset, tmp_path):
    with pytest.raises(TrainingError, match="is inside the dataset"):
        Trainer(tiny_config(labelled_dataset, labelled_dataset / "runs" / "a"), progress=False)
    assert not (labelled_dataset / "runs").exists()


def test_a_refused_run_leaves_no_folders_it_made(labelled_dataset, tmp_path):
    """Refused after its lock made OUT (and the missing parents): all of them go, and a parent
    that existed before stays."""
    out = tmp_path / "a" / "b" / "run"
    config = tiny_config(labelled_dataset, out)
    bad = dataclasses.replace(config, run=dataclasses.replace(config.run, init_from=str(tmp_path)))
    with pytest.raises(TrainingError):
        Trainer(bad, progress=False)
    assert not (tmp_path / "a").exists() and tmp_path.is_dir()
