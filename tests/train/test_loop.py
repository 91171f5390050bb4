import dataclasses
import json
import shutil

import pyarrow as pa
import pytest
import torch
from safetensors.torch import load_file

from arfm.data.labels import LABELS_FILE, dataset_fingerprint, write_labels
from arfm.train.checkpoint import checkpoint_at, load_policy, resolve_checkpoint
from arfm.train.loop import Trainer, TrainingError
from arfm.train.sampling import EpochSampler
from tests.synthetic import make_metaworld_like
from tests.train.conftest import tiny_config


def _weights(out):
    """The weights of the newest checkpoint's pretrained_model: the EMA's when the run keeps one."""
    return load_file(str(resolve_checkpoint(out) / "model.safetensors"))


def _training_weights(out):
    """The raw weights being trained, which a run that keeps an EMA saves for --resume."""
    ckpt = resolve_checkpoint(out).parent
    return load_file(str(ckpt / "training_state" / "training_weights.safetensors"))


def _log(out):
    return [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_interrupted_and_resumed_run_is_bit_identical(labelled_dataset, tmp_path):
    straight = tmp_path / "straight"
    cfg = tiny_config(labelled_dataset, straight, steps=12, save_every=6)
    cfg = dataclasses.replace(cfg, optim=dataclasses.replace(cfg.optim, ema_decay=0.9))
    Trainer(cfg, progress=False).fit()

    resumed = tmp_path / "resumed"
    first = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, out=str(resumed), steps=6))
    Trainer(first, progress=False).fit()
    # The second half, asked for with a longer --steps, as a user resuming would.
    second = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, out=str(resumed)))
    Trainer(second, resume=True, progress=False).fit()

    a, b = _training_weights(straight), _training_weights(resumed)
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    ema_a, ema_b = _weights(straight), _weights(resumed)
    assert ema_a.keys() == ema_b.keys()
    assert all(torch.equal(ema_a[k], ema_b[k]) for k in ema_a)
    assert any(not torch.equal(ema_a[k], a[k]) for k in a)  # two different sets of weights
    assert [r["step"] for r in _log(resumed)] == list(range(1, 13))
    assert [r["train/loss"] for r in _log(resumed)] == [r["train/loss"] for r in _log(straight)]


@pytest.mark.slow
def test_arfm_with_equal_advantages_trains_exactly_like_fm(tmp_path):
    root = make_metaworld_like(tmp_path / "ds", episodes=4, length=16)
    from arfm.data.episodes import open_dataset, read_columns

    cols = read_columns(open_dataset(root), ["episode_index"])
    n = len(cols["index"])
    table = pa.table({"index": cols["index"], "advantage": [0.7] * n, "rtg": [1.0] * n})
    write_labels(root, table, {"fingerprint": dataset_fingerprint(root)})
    Trainer(tiny_config(root, tmp_path / "fm", method="fm", steps=8), progress=False).fit()
    Trainer(tiny_config(root, tmp_path / "arfm", method="arfm", steps=8), progress=False).fit()
    a, b = _weights(tmp_path / "fm"), _weights(tmp_path / "arfm")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert all(r["train/ess_frac"] == pytest.approx(1.0) for r in _log(tmp_path / "arfm"))


@pytest.mark.slow
def test_a_tiny_dataset_is_overfit(tmp_path):
    root = make_metaworld_like(tmp_path / "ds", episodes=1, length=8)
    cfg = tiny_config(root, tmp_path / "run", method="fm", steps=400, save_every=400)
    cfg = dataclasses.replace(
        cfg,
        policy=dataclasses.replace(cfg.policy, width=64, expert_width=64),
        data=dataclasses.replace(cfg.data, batch_size=16),
        optim=dataclasses.replace(
            cfg.optim, lr=2e-3, final_lr=2e-4, warmup_steps=10, decay_steps=400
        ),
    )
    Trainer(cfg, progress=False).fit()
    losses = [r["train/loss"] for r in _log(tmp_path / "run")]
    first, last = sum(losses[:10]) / 10, sum(losses[-10:]) / 10
    assert last < first / 10, (first, last)


def test_every_method_logs_its_diagnostics(labelled_dataset, tmp_path):
    for method in ("fm", "rwr", "arfm"):
        out = tmp_path / method
        Trainer(tiny_config(labelled_dataset, out, method=method, steps=3), progress=False).fit()
        row = _log(out)[-1]
        for key in (
            "train/loss",
            "train/lr",
            "train/grad_norm",
            "train/ess_frac",
            "train/max_weight",
        ):
            assert key in row
        if method == "arfm":
            for key in (
                "train/alpha",
                "train/sigma_r",
                "train/sigma_l2",
                "train/signal",
                "train/iterations",
            ):
                assert key in row
        policy, config = load_policy(out)
        assert config.objective.method == method
        batch = {
            "observation.state": torch.zeros(2, 4),
            "observation.environment_state": torch.zeros(2, 39),
            "task": "reach",
        }
        assert policy.sample_actions(batch).shape == (2, config.policy.horizon, 4)


def test_normalisation_statistics_travel_with_the_checkpoint(labelled_dataset, tmp_path):
    from arfm.data.chunks import FrameStore

    out = tmp_path / "run"
    Trainer(tiny_config(labelled_dataset, out, method="fm", steps=2), progress=False).fit()
    policy, _config = load_policy(out)
    store = FrameStore(labelled_dataset, ["observation.state"], 8, progress=False)
    mean, std = policy.normalizer._stats("action")
    torch.testing.assert_close(mean, store.data["action"].double().mean(0).float())
    torch.testing.assert_close(std, store.data["action"].double().std(0, unbiased=False).float())


def test_missing_or_stale_labels_fail_before_training(tmp_path):
    root = make_metaworld_like(tmp_path / "ds", episodes=2, length=8)
    with pytest.raises(TrainingError, match="arfm label"):
        Trainer(tiny_config(root, tmp_path / "a", method="arfm"), progress=False)
    Trainer(
        tiny_config(root, tmp_path / "fm", method="fm", steps=1), progress=False
    ).fit()  # fm needs none
    other = make_metaworld_like(tmp_path / "other", episodes=3, length=8)
    from tests.synthetic import write_synthetic_labels

    write_synthetic_labels(other)
    shutil.copy(other / LABELS_FILE, root / LABELS_FILE)
    with pytest.raises(TrainingError, match="do not match"):
        Trainer(tiny_config(root, tmp_path / "b", method="rwr"), progress=False)
    assert not (tmp_path / "b").exists()


def test_an_existing_run_is_not_overwritten_and_resume_refuses_changed_options(
    labelled_dataset, tmp_path
):
    out = tmp_path / "run"
    Trainer(tiny_config(labelled_dataset, out, method="fm", steps=2), progress=False).fit()
    before = _weights(out)
    with pytest.raises(TrainingError, match="--resume"):
        Trainer(tiny_config(labelled_dataset, out, method="fm", steps=4), progress=False)
    with pytest.raises(TrainingError, match="only --steps"):
        Trainer(
            tiny_config(labelled_dataset, out, method="arfm", steps=4), resume=True, progress=False
        )
    after = _weights(out)
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_bad_dataset_arguments_are_clear(labelled_dataset, tmp_path):
    with pytest.raises(TrainingError, match="LeRobotDataset"):
        Trainer(tiny_config(tmp_path / "nowhere", tmp_path / "run", method="fm"), progress=False)
    cfg = tiny_config(labelled_dataset, tmp_path / "run", method="fm")
    with pytest.raises(ValueError, match="not in the dataset"):
        Trainer(
            dataclasses.replace(
                cfg, data=dataclasses.replace(cfg.data, tasks=("fly to the moon",))
            ),
            progress=False,
        )
    with pytest.raises(TrainingError, match="action_dim"):
        Trainer(
            dataclasses.replace(cfg, policy=dataclasses.replace(cfg.policy, action_dim=7)),
            progress=False,
        )


def test_task_subset_and_k_episodes_per_task(labelled_dataset):
    from arfm.data.chunks import FrameStore, Selection

    store = FrameStore(
        labelled_dataset,
        ["observation.state"],
        4,
        Selection(("open the drawer",), 2),
        progress=False,
    )
    assert set(store.task_index.tolist()) == {1} and len(set(store.episode_index.tolist())) == 2
    with pytest.raises(ValueError, match="fewer episodes"):
        FrameStore(labelled_dataset, ["observation.state"], 4, Selection((), 10), progress=False)


def test_chunks_are_padded_at_episode_ends_like_lerobot(labelled_dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from arfm.data.chunks import FrameStore

    store = FrameStore(labelled_dataset, ["observation.state"], 8, progress=False)
    ds = LeRobotDataset(
        "arfm/synthetic",
        root=labelled_dataset,
        delta_timestamps={"action": [i / 80 for i in range(8)]},
    )
    for row in (0, 20, 23, 30, len(store) - 1):
        mine = store.batch(torch.tensor([row]))
        theirs = ds[row]
        torch.testing.assert_close(mine["action"][0], theirs["action"])
        assert torch.equal(mine["action_is_pad"][0], theirs["action_is_pad"])
        assert int(mine["index"][0]) == int(theirs["index"])


def test_epoch_sampler_covers_every_frame_once_per_epoch_and_splits_processes():
    s = EpochSampler(n=10, batch=3, world=1, seed=0)
    seen = torch.cat([s.rows(k, 0) for k in range(10)])  # 30 draws = 3 epochs
    for e in range(3):
        assert sorted(seen[e * 10 : (e + 1) * 10].tolist()) == list(range(10))
    two = EpochSampler(n=10, batch=3, world=2, seed=0)
    assert torch.equal(torch.cat([two.rows(0, 0), two.rows(0, 1)]), seen[:6])


def test_frames_decoded_by_batch_train_exactly_like_frames_in_memory(camera_dataset, tmp_path):
    """camera_memory_gb = 0 decodes camera frames batch by batch (with the next batch prefetched
    in a thread): the batches, and so a pixels-mode run, are bit-identical to in-memory ones."""
    import dataclasses

    import torch

    from arfm.data.chunks import FrameStore
    from arfm.train.loop import Trainer

    keys = ["observation.state", "observation.images.corner", "observation.images.gripperPOV"]
    held = FrameStore(camera_dataset, keys, 6, progress=False)
    streamed = FrameStore(camera_dataset, keys, 6, progress=False, camera_memory_gb=0)
    assert held.cameras_in_memory and not streamed.cameras_in_memory
    assert "observation.images.corner" not in streamed.data
    rows = torch.tensor([47, 0, 13, 13, 30])
    a, b = held.batch(rows), streamed.batch(rows)
    assert a.keys() == b.keys()
    for k, v in a.items():
        assert torch.equal(v, b[k]) if isinstance(v, torch.Tensor) else v == b[k], k

    def pixels(out, memory_gb):
        cfg = tiny_config(camera_dataset, out, steps=4)
        policy = dataclasses.replace(cfg.policy, obs_mode="pixels", image_size=32, patch_size=8)
        data = dataclasses.replace(cfg.data, batch_size=4, camera_memory_gb=memory_gb)
        return dataclasses.replace(cfg, policy=policy, data=data)

    Trainer(pixels(tmp_path / "held", 16.0), progress=False).fit()
    Trainer(pixels(tmp_path / "streamed", 0.0), progress=False).fit()
    from safetensors.torch import load_file

    wa = load_file(str(checkpoint_at(tmp_path / "held", 4) / "model.safetensors"))
    wb = load_file(str(checkpoint_at(tmp_path / "streamed", 4) / "model.safetensors"))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_init_from_starts_from_the_runs_ema_weights_and_refuses_another_architecture(
    labelled_dataset, tmp_path
):
    first = tiny_config(labelled_dataset, tmp_path / "a", steps=6)
    first = dataclasses.replace(first, optim=dataclasses.replace(first.optim, ema_decay=0.9))
    Trainer(first, progress=False).fit()
    ema, raw = _weights(tmp_path / "a"), _training_weights(tmp_path / "a")
    assert any(not torch.equal(ema[k], raw[k]) for k in ema)  # the two differ
    second = tiny_config(labelled_dataset, tmp_path / "b", steps=6, init_from=str(tmp_path / "a"))
    trainer = Trainer(second, progress=False)
    start = {k: v.detach() for k, v in trainer.policy.state_dict().items()}
    trainer.close()
    # Same data, so the normaliser set from it equals the loaded one: every tensor is the EMA's.
    assert start.keys() == ema.keys() and all(torch.equal(start[k], ema[k]) for k in ema)
    fresh = Trainer(tiny_config(labelled_dataset, tmp_path / "c", steps=6), progress=False)
    assert any(not torch.equal(fresh.policy.state_dict()[k], ema[k]) for k in ema)
    fresh.close()
    wider = dataclasses.replace(
        second,
        policy=dataclasses.replace(second.policy, width=second.policy.width * 2),
        run=dataclasses.replace(second.run, out=str(tmp_path / "d")),
    )
    with pytest.raises(TrainingError, match="configuration differs from this run's"):
        Trainer(wider, progress=False)
