"""The lerobot-train route: arfm's policy plugin trains inside LeRobot's own script."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

pytestmark = pytest.mark.lerobot

LEROBOT_TRAIN = Path(sys.executable).with_name("lerobot-train")


def tiny_cli(root: Path, out: Path, method: str = "arfm", steps: int = 3, lam="5e-4") -> list[str]:
    return [
        str(LEROBOT_TRAIN),
        "--policy.discover_packages_path=arfm.policies.lerobot.plugin",
        "--policy.type=arfm_pi0",
        "--policy.arfm.tiny=true",
        f"--policy.arfm.method={method}",
        f"--policy.arfm.labels={root}",
        f"--policy.arfm.solver.lam={lam}",
        "--policy.chunk_size=8",
        "--policy.n_action_steps=8",
        "--policy.max_action_dim=8",
        "--policy.max_state_dim=8",
        "--policy.image_resolution=[32, 32]",
        "--policy.push_to_hub=false",
        "--policy.device=cpu",
        "--dataset.repo_id=arfm/synthetic",
        f"--dataset.root={root}",
        "--batch_size=4",
        f"--steps={steps}",
        "--log_freq=1",
        f"--save_freq={steps}",
        f"--output_dir={out}",
        "--wandb.enable=false",
        "--num_workers=0",
    ]


@pytest.mark.slow
def test_lerobot_train_runs_arfm_through_the_plugin(camera_dataset, tmp_path):
    out = tmp_path / "run"
    env = dict(os.environ, HF_HUB_OFFLINE="1", PYTHONPATH=os.getcwd())
    proc = subprocess.run(
        tiny_cli(camera_dataset, out, lam="auto"), capture_output=True, text=True, env=env,
        timeout=600,
    )  # fmt: skip
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-3000:]
    steps = re.findall(r"step:(\d+) .*?loss:([\d.]+).*?arfm_alpha:([\d.]+).*?arfm_ess_frac", log)
    assert [int(s) for s, _, _ in steps] == [1, 2, 3], log[-3000:]
    alphas = [float(a) for _, _, a in steps]
    assert all(0.01 - 1e-6 <= a <= 5.0 for a in alphas)
    assert len(re.findall(r"arfm_lam:", log)) >= 3, log[-3000:]
    ckpt = out / "checkpoints" / "000003" / "pretrained_model"
    config = json.loads((ckpt / "config.json").read_text())
    assert config["type"] == "arfm_pi0" and config["arfm"]["method"] == "arfm"
    assert config["arfm"]["solver"]["lam"] == "auto"

    # The checkpoint loads back through LeRobot's registry with the plugin imported.
    from lerobot.policies.factory import get_policy_class

    import arfm.policies.lerobot.plugin  # noqa: F401  (registers the types)

    policy = get_policy_class("arfm_pi0").from_pretrained(ckpt)
    assert policy.config.arfm.tiny and policy.config.chunk_size == 8
    # ... and arfm's loader reads lerobot-train's folder too (e.g. for `arfm eval`, `arfm libero`).
    from arfm.policies.lerobot import load

    adapter = load(ckpt)
    for key, value in policy.state_dict().items():
        torch.testing.assert_close(adapter.policy.state_dict()[key], value)
    obs = {
        "observation.state": torch.randn(2, 4),
        "task": ["open the drawer", "push the puck to the goal"],
        **{cam: torch.rand(2, 3, 32, 32) for cam in adapter.config.cameras},
    }
    assert adapter.sample_actions(obs, num_steps=2).shape == (2, 8, 4)
    from arfm.eval.loaders import load_checkpoint

    loaded = load_checkpoint(ckpt)  # what `arfm eval --checkpoint` does; no arfm run config
    assert loaded.image_size == 32 and loaded.suite is None


@pytest.mark.slow
def test_lerobot_train_trains_on_a_resampled_dataset(camera_dataset, tmp_path):
    """The sampler's route into lerobot-train: `arfm resample` writes a dataset LeRobot's own
    loader reads, and the plugin finds every drawn frame's advantage in its re-indexed labels
    (arfm on it is arfm_adv; fm on it, or a stock policy, is fm_adv)."""
    from arfm.data.resample import ResampleConfig, resample_dataset

    root = tmp_path / "adv"
    r = resample_dataset(camera_dataset, root, ResampleConfig(scale=3.0), progress=False)
    assert r.frames != r.source_frames
    env = dict(os.environ, HF_HUB_OFFLINE="1", PYTHONPATH=os.getcwd())
    proc = subprocess.run(
        tiny_cli(root, tmp_path / "run", steps=2), capture_output=True, text=True, env=env,
        timeout=600,
    )  # fmt: skip
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-3000:]
    steps = re.findall(r"step:(\d+) .*?arfm_alpha:([\d.]+)", log)
    assert [int(s) for s, _ in steps] == [1, 2], log[-3000:]


def test_plugin_forward_weights_by_arfm(camera_dataset, tmp_path):
    """The plugin's forward is sum_i w_i L_i with ARFM's weights, from the same losses as the
    unweighted per-sample path (same seed => same noise and time draws)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from arfm.core.settings import AlphaSolverConfig
    from arfm.core.weights import arfm_weights
    from arfm.data.labels import LabelTable
    from arfm.policies.lerobot.factory import dataset_metadata
    from arfm.policies.lerobot.plugin import ArfmPI0Config, PluginObjective
    from arfm.policies.lerobot.plugin.modeling_arfm import ArfmPI0Policy
    from arfm.policies.lerobot.plugin.processor_arfm import make_arfm_pi0_pre_post_processors

    meta = dataset_metadata(camera_dataset)
    features = dataset_to_policy_features(meta.features)
    # lambda given: the weights are compared with arfm_weights' at that lambda (default: auto)
    section = PluginObjective(tiny=True, labels=str(camera_dataset), solver=AlphaSolverConfig())
    config = ArfmPI0Config(
        arfm=section, chunk_size=8,
        n_action_steps=8, max_action_dim=8, max_state_dim=8, image_resolution=(32, 32),
        device="cpu",
        input_features={k: f for k, f in features.items() if k != "action"},
        output_features={"action": features["action"]},
    )  # fmt: skip
    policy = ArfmPI0Policy(config)
    pre, _ = make_arfm_pi0_pre_post_processors(config, meta.stats)
    ds = LeRobotDataset(
        "arfm/synthetic",
        root=camera_dataset,
        delta_timestamps={"action": [i / 80 for i in range(8)]},
    )
    batch = pre(torch.utils.data.default_collate([ds[i] for i in (0, 5, 11, 17)]))
    torch.manual_seed(3)
    per_sample = policy.per_sample_loss(batch)
    torch.manual_seed(3)
    loss, logs = policy.forward(batch)
    adv = LabelTable.load(camera_dataset).advantages(batch["index"])
    w, stats = arfm_weights(adv, per_sample.detach())
    torch.testing.assert_close(loss, (w * per_sample).sum())
    assert logs["arfm_alpha"] == pytest.approx(float(stats["alpha"]))
    assert policy.training and policy._arfm_monitor.seen == 1  # the weighting monitor's row
    with pytest.raises(ValueError, match=r"--policy\.arfm\.labels=DATA_ROOT"):
        ArfmPI0Config(arfm=PluginObjective(method="rwr"))
    # lerobot-train's --sample_weighting asks for unweighted losses, to weight them itself: a
    # weighting method refuses (LeRobot's weights would replace ARFM's), fm returns its losses.
    with pytest.raises(ValueError, match="--sample_weighting"):
        policy.forward(batch, reduction="none")
    fm = ArfmPI0Policy(
        ArfmPI0Config(**{**config.__dict__, "arfm": PluginObjective(tiny=True, method="fm")})
    )
    torch.manual_seed(3)
    fm_losses, _ = fm.forward(batch, reduction="none")
    torch.manual_seed(3)
    torch.testing.assert_close(fm_losses, fm.per_sample_loss(batch))
    assert fm_losses.shape == (4,)
    # The dataset lerobot-train reads, as make_policy records it on the config, is the labels'
    # (the run above), or the weighted forward refuses: here a resampled copy of it.
    from arfm.data.resample import ResampleConfig, resample_dataset

    copy = tmp_path / "adv"
    resample_dataset(camera_dataset, copy, ResampleConfig(scale=1.0), progress=False)
    stale = ArfmPI0Policy(config)
    stale.config._runtime_dataset_meta = dataset_metadata(copy)
    with pytest.raises(ValueError, match="another dataset than the one lerobot-train reads"):
        stale.forward(batch)


def test_plugin_refuses_labels_of_another_dataset(camera_dataset, tmp_path):
    """Labels are looked up by frame index, so labels of the source of a resampled copy would
    give the copy's frames other frames' advantages: refused, by the recorded fingerprint."""
    import shutil

    from arfm.data.labels import LabelTable
    from arfm.data.resample import ResampleConfig, resample_dataset
    from arfm.policies.lerobot.plugin.modeling_arfm import check_labels_match

    copy = tmp_path / "adv"
    resample_dataset(camera_dataset, copy, ResampleConfig(scale=1.0), progress=False)
    source = LabelTable.load(camera_dataset)
    with pytest.raises(ValueError, match=rf"--policy\.arfm\.labels={copy}"):
        check_labels_match(source, str(camera_dataset), str(copy))
    check_labels_match(LabelTable.load(copy), str(copy), str(copy))
    # The same data in another folder: its labels hold.
    moved = shutil.copytree(camera_dataset, tmp_path / "moved")
    check_labels_match(source, str(camera_dataset), str(moved))
    check_labels_match(source, str(camera_dataset), None)  # no metadata from lerobot-train


def test_lam_auto_state_is_saved_with_the_weights_and_optional_on_load(camera_dataset, tmp_path):
    from arfm.core.settings import AlphaSolverConfig
    from arfm.policies.lerobot.plugin import ArfmPI0Config, PluginObjective
    from arfm.policies.lerobot.plugin.modeling_arfm import ArfmPI0Policy

    section = PluginObjective(
        tiny=True, labels=str(camera_dataset), solver=AlphaSolverConfig(lam="auto")
    )
    config = ArfmPI0Config(
        arfm=section, chunk_size=8,
        n_action_steps=8, max_action_dim=8, max_state_dim=8, device="cpu",
    )  # fmt: skip
    policy = ArfmPI0Policy(config)
    state = policy.model.arfm_lam_state
    assert policy._arfm_objective.state is state
    r, l2 = torch.tensor(0.9, dtype=torch.float64), torch.tensor(0.4, dtype=torch.float64)
    lam = state(r, l2)
    keys = {k for k in policy.state_dict() if "arfm_lam_state" in k}
    assert keys == {f"model.arfm_lam_state.{b}" for b in ("sum_l2", "sum_r", "weight")}
    policy.save_pretrained(tmp_path / "saved")
    again = ArfmPI0Policy.from_pretrained(tmp_path / "saved")
    assert torch.equal(again.model.arfm_lam_state.lam(), lam)
    # A stock checkpoint has no such keys: a strict load still works and starts afresh.
    stock = {k: v for k, v in policy.state_dict().items() if k not in keys}
    fresh = ArfmPI0Policy(config)
    fresh.load_state_dict(stock, strict=True)
    assert float(fresh.model.arfm_lam_state.weight) == 0.0
    with pytest.raises(ValueError, match="target_ess"):
        AlphaSolverConfig(lam="auto", target_ess=1.5)


def test_convert_names_the_plugin_type(tmp_path):
    from arfm.policies.lerobot.plugin import PluginObjective, convert

    src = tmp_path / "pi0_base"
    src.mkdir()
    (src / "config.json").write_text(json.dumps({"type": "pi0", "chunk_size": 50}))
    (src / "model.safetensors").write_bytes(b"weights")
    section = PluginObjective(labels="/data/libero")
    dst = convert(src, tmp_path / "arfm_pi0", section)
    config = json.loads((dst / "config.json").read_text())
    assert config == {"type": "arfm_pi0", "chunk_size": 50, "arfm": section.to_dict()}
    assert config["arfm"]["labels"] == "/data/libero" and config["arfm"]["method"] == "arfm"
    assert (dst / "model.safetensors").is_symlink()
    assert (dst / "model.safetensors").read_bytes() == b"weights"
    with pytest.raises(FileExistsError):
        convert(src, dst)


def test_cli_prepares_a_folder_for_lerobot_train(tmp_path, capsys):
    from arfm.cli import main

    src = tmp_path / "pi05_base"
    src.mkdir()
    (src / "config.json").write_text(json.dumps({"type": "pi05"}))
    (src / "model.safetensors").write_bytes(b"weights")
    data = tmp_path / "data"
    data.mkdir()
    (data / "arfm_labels.parquet").write_bytes(b"")
    assert main(["lerobot-plugin", str(src), str(tmp_path / "dst"), "--labels", str(data)]) == 0
    config = json.loads((tmp_path / "dst" / "config.json").read_text())
    assert config["type"] == "arfm_pi05" and config["arfm"]["labels"] == str(data)
    assert "--policy.path=" in capsys.readouterr().out
    # labels that are not there, a source without weights, a DST under a file: named, exit 2
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "config.json").write_text(json.dumps({"type": "pi05"}))
    mini = tmp_path / "mini"  # an arfm pi0_mini checkpoint: config.json without a type
    mini.mkdir()
    (mini / "config.json").write_text(json.dumps({"policy": "pi0_mini"}))
    (mini / "model.safetensors").write_bytes(b"weights")
    for argv, why in (
        ([str(mini), str(tmp_path / "m"), "--method", "fm"], "holds no LeRobot policy"),
        ([str(bare), str(tmp_path / "b" / "deeper" / "dst"), "--method", "fm"],
         "no model.safetensors"),
        ([str(src), str(bare / "config.json" / "c"), "--method", "fm"], "is a file, not a folder"),
    ):  # fmt: skip
        assert main(["lerobot-plugin", *argv]) == 2
        assert why in capsys.readouterr().err
    assert not (tmp_path / "m").exists() and not (tmp_path / "b").exists()  # nothing made
    # labels not on this machine: lerobot-train may run elsewhere, so a warning, not a refusal
    assert main(["lerobot-plugin", str(src), str(tmp_path / "a"), "--labels", str(tmp_path)]) == 0
    assert "holds no arfm_labels.parquet on this machine" in capsys.readouterr().err
    args = ["--labels", str(data), "--lam", "auto", "--target_ess", "0.7"]
    assert main(["lerobot-plugin", str(src), str(tmp_path / "auto"), *args]) == 0
    config = json.loads((tmp_path / "auto" / "config.json").read_text())
    assert config["arfm"]["solver"]["lam"] == "auto"
    assert config["arfm"]["solver"]["target_ess"] == 0.7
    capsys.readouterr()
    assert main(["lerobot-plugin", str(src), str(tmp_path / "other")]) == 2  # arfm needs labels
    assert "--labels" in capsys.readouterr().err
    assert main(["lerobot-plugin", str(src), "--method", "fm"]) == 2  # no DST
    assert "give SRC and DST" in capsys.readouterr().err
    assert (
        main(["lerobot-plugin", str(tmp_path / "nothing"), str(tmp_path / "x"), "--method", "fm"])
        == 2
    )
    assert "not a LeRobot pretrained folder" in capsys.readouterr().err
