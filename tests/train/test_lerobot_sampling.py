"""Advantage sampling (--data.sampling advantage) for a LeRobot policy in arfm train."""

from __future__ import annotations

import argparse

import pytest
import torch

from tests.train.test_lerobot_training import log_rows

pytestmark = pytest.mark.lerobot


@pytest.mark.slow
def test_a_lerobot_pi0_trains_on_frames_drawn_by_advantage(camera_dataset, tmp_path):
    """fm on a tiny pi0 with frames drawn by their episode's advantage at a low temperature: the
    batches are the sampler's draws from the labels, and they come from the better episode of
    each task (0 and 1 of the synthetic data, whose rewards are higher)."""
    from arfm.data.labels import LabelTable
    from arfm.train.cli import add_arguments, build_config
    from arfm.train.loop import Trainer
    from arfm.train.sampling import AdvantageSampler, advantage_probabilities, effective_share

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(
        ["--preset", "tiny", "--policy.type", "lerobot:pi0", "--lerobot.tiny", "true",
         "--dataset", str(camera_dataset), "--method", "fm", "--steps", "2", "--batch_size", "4",
         "--out", str(tmp_path / "run"), "--data.sampling", "advantage",
         "--data.sampling_unit", "episode", "--data.sampling_temperature", "0.05"]
    )  # fmt: skip
    config = build_config(args)
    trainer = Trainer(config, progress=False)
    store = trainer.store
    advantages = LabelTable.load(camera_dataset).advantages(store.index).double()
    p = advantage_probabilities(advantages, store.task_index, store.episode_index, 0.05, "episode")
    assert float(p[store.episode_index >= 2].sum()) < 1e-6  # the worse episodes are not drawn
    expected = AdvantageSampler(
        advantages, store.task_index, store.episode_index, config.data, 1, config.run.seed
    )
    for step in range(3):
        batch, _, _ = trainer.make_batch(step)
        rows = expected.rows(step, 0)
        assert torch.equal(batch["index"].cpu(), store.index[rows])
        assert set(store.episode_index[rows].tolist()) <= {0, 1}
    trainer.fit()
    logged = log_rows(tmp_path / "run")
    assert [r["step"] for r in logged] == [1, 2]
    assert all(r["train/sampled_frac"] == pytest.approx(effective_share(p)) for r in logged)
    assert effective_share(p) < 0.6  # about half the frames: one episode of two per task
