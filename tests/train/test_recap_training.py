"""`arfm train --method recap` end to end: thresholds fitted on the training selection, the
guidance weight saved with the checkpoint."""

import torch

from arfm.cli import main
from arfm.data.labels import LabelTable
from arfm.policies import RecapPi0Mini
from arfm.policies.recap import task_thresholds
from arfm.train.checkpoint import load_policy
from arfm.train.loop import Trainer
from tests.train.conftest import tiny_config


def test_train_method_recap_end_to_end_and_reloads(labelled_dataset, tmp_path):
    out = tmp_path / "run"
    argv = ["train", "--preset", "tiny", "--dataset", str(labelled_dataset), "--method", "recap",
            "--objective.recap.guidance", "1.5", "--steps", "3", "--out", str(out),
            "--progress", "false"]  # fmt: skip
    assert main(argv) == 0
    policy, config = load_policy(out)
    assert type(policy) is RecapPi0Mini and config.objective.method == "recap"
    assert policy.recap == config.objective.recap and policy.recap.guidance == 1.5
    obs = {
        "observation.state": torch.zeros(2, 4),
        "observation.environment_state": torch.zeros(2, 39),
        "task": "reach",
    }
    assert torch.isfinite(policy.sample_actions(obs)).all()


def test_the_thresholds_come_from_the_training_selections_advantages(labelled_dataset, tmp_path):
    trainer = Trainer(tiny_config(labelled_dataset, tmp_path / "run", method="recap", steps=2),
                      progress=False)  # fmt: skip
    model = trainer.accelerator.unwrap_model(trainer.policy)
    labels = LabelTable.load(labelled_dataset)
    adv = labels.lookup(trainer.store.index, "advantage")
    expected = task_thresholds(adv, trainer.store.task_index, model.recap.positive_share)
    assert model.thresholds == expected and len(expected) >= 2
    trainer.fit()


def test_the_dropout_comes_from_the_steps_generator_not_the_global_one(labelled_dataset, tmp_path):
    """The loop draws each sample's dropout with the step's noise (the same draws whatever the
    global random state, as on another process or after a resume), and the codes follow it."""
    from arfm.policies.recap import DROPOUT_DRAW, DROPPED

    def draws(out, step, global_seed):
        trainer = Trainer(tiny_config(labelled_dataset, out, method="recap", steps=2),
                          progress=False)  # fmt: skip
        torch.manual_seed(global_seed)
        batch, _, _ = trainer.make_batch(step)
        return trainer, batch

    trainer, batch = draws(tmp_path / "a", 3, 0)
    _, same = draws(tmp_path / "b", 3, 12345)
    _, other = draws(tmp_path / "c", 4, 0)
    u = batch[DROPOUT_DRAW]
    assert u.shape == (trainer.config.data.batch_size,)
    assert float(u.min()) >= 0 and float(u.max()) < 1
    assert torch.equal(u, same[DROPOUT_DRAW]) and not torch.equal(u, other[DROPOUT_DRAW])
    model = trainer.accelerator.unwrap_model(trainer.policy)
    for column in trainer.label_columns:
        batch[column] = trainer.labels.lookup(batch["index"], column)
    codes = model.indicator_codes(batch)
    assert torch.equal(codes == DROPPED, u.cpu() < model.recap.dropout)
