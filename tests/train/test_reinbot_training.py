"""`arfm train --method reinbot`: the loop's seam for policies that return (loss, extras) and read
label columns, on the synthetic dataset."""

import dataclasses
import json

import pyarrow as pa
import pytest
import torch
from safetensors.torch import load_file

from arfm.cli import main
from arfm.data.labels import LabelTable, dataset_fingerprint, write_labels
from arfm.policies import ReinboTPi0Mini
from arfm.train.checkpoint import load_policy, resolve_checkpoint
from arfm.train.loop import Trainer, TrainingError
from tests.synthetic import make_metaworld_like
from tests.train.conftest import tiny_config


def _log(out):
    return [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]


def test_train_method_reinbot_end_to_end_logs_the_rtg_loss_and_the_conditioning(
    labelled_dataset, tmp_path
):
    out = tmp_path / "run"
    argv = ["train", "--preset", "tiny", "--dataset", str(labelled_dataset), "--method", "reinbot",
            "--steps", "4", "--out", str(out), "--progress", "false"]  # fmt: skip
    assert main(argv) == 0
    rows = _log(out)
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    for r in rows:
        for key in ("train/rtg_loss", "train/gate", "train/cond_rms", "train/aux_loss",
                    "train/rtg_pred"):  # fmt: skip
            assert key in r
        # train/loss is what was optimised: the (uniformly weighted) flow loss plus the RTG term.
        assert r["train/aux_loss"] == pytest.approx(0.001 * r["train/rtg_loss"], rel=1e-5)
        assert r["train/loss"] == pytest.approx(
            r["train/loss_mean"] + r["train/aux_loss"], rel=1e-5
        )
        assert r["train/ess_frac"] == pytest.approx(1.0)
    # Logged before each update: the gate starts open before a zero layer, so the return reaches
    # the action tokens from the first update on.
    assert rows[0]["train/gate"] == pytest.approx(0.7616, abs=1e-4)
    assert rows[0]["train/cond_rms"] == 0.0 and rows[-1]["train/cond_rms"] > 0.0

    policy, config = load_policy(out)
    assert type(policy) is ReinboTPi0Mini and config.objective.method == "reinbot"
    assert policy.reinbot == config.objective.reinbot
    # The RTG statistics of the training frames travel with the checkpoint.
    rtg = torch.from_numpy(LabelTable.load(labelled_dataset).columns["rtg"]).double()
    mean, std = policy.normalizer._stats("rtg")
    torch.testing.assert_close(mean, rtg.mean().reshape(1).float())
    torch.testing.assert_close(std, rtg.std(unbiased=False).reshape(1).float())
    obs = {
        "observation.state": torch.zeros(2, 4),
        "observation.environment_state": torch.zeros(2, 39),
        "task": "reach",
    }
    assert policy.sample_actions(obs).shape == (2, config.policy.horizon, 4)
    noise = torch.randn(2, config.policy.horizon, 4)
    high, low = (policy.sample_actions(obs, noise=noise, rtg=float(q)) for q in rtg.quantile(
        torch.tensor([0.9, 0.1], dtype=rtg.dtype)))  # fmt: skip
    assert not torch.allclose(high, low)
    assert torch.isfinite(policy.predict_rtg(obs)).all()


def test_a_resumed_reinbot_run_is_bit_identical(labelled_dataset, tmp_path):
    cfg = tiny_config(labelled_dataset, tmp_path / "straight", method="reinbot", steps=6)
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, save_every=3))
    Trainer(cfg, progress=False).fit()
    half = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, out=str(tmp_path / "resumed")))
    Trainer(
        dataclasses.replace(half, run=dataclasses.replace(half.run, steps=3)), progress=False
    ).fit()
    Trainer(half, resume=True, progress=False).fit()
    a = load_file(str(resolve_checkpoint(tmp_path / "straight") / "model.safetensors"))
    b = load_file(str(resolve_checkpoint(tmp_path / "resumed") / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert _log(tmp_path / "resumed") == [
        {**r, "time/step_s": s["time/step_s"], "train/samples_per_s": s["train/samples_per_s"]}
        for r, s in zip(_log(tmp_path / "straight"), _log(tmp_path / "resumed"), strict=True)
    ]


def test_reinbot_needs_labels_with_a_return_to_go(tmp_path):
    root = make_metaworld_like(tmp_path / "ds", episodes=2, length=8)
    with pytest.raises(TrainingError, match=r"needs labels \(rtg\).*arfm label"):
        Trainer(tiny_config(root, tmp_path / "a", method="reinbot"), progress=False)
    from arfm.data.episodes import open_dataset, read_columns

    index = read_columns(open_dataset(root), ["episode_index"])["index"]
    table = pa.table({"index": index, "advantage": [0.0] * len(index)})
    write_labels(root, table, {"fingerprint": dataset_fingerprint(root)})
    with pytest.raises(TrainingError, match="label columns rtg"):
        Trainer(tiny_config(root, tmp_path / "b", method="reinbot"), progress=False)
    Trainer(tiny_config(root, tmp_path / "c", method="arfm", steps=1), progress=False).fit()
