"""A LeRobot folder whose weights do not all load is refused (LeRobot's own loaders would go on
with random weights): a config.json whose type was changed, a tensor taken out, a truncated file;
for arfm's loader (eval, resume), a build from --policy.path (train) and the run-checkpoint loader."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from arfm.policies.lerobot import LeRobotConfig, build, load
from arfm.policies.weights import WeightsError
from arfm.train.checkpoint import load_policy

pytestmark = pytest.mark.lerobot


@pytest.fixture(scope="module")
def saved_pi0(camera_dataset, tmp_path_factory):
    torch.manual_seed(0)
    folder = tmp_path_factory.mktemp("pi0") / "pretrained_model"
    policy = build(LeRobotConfig(kind="pi0", tiny=True), camera_dataset)
    torch.manual_seed(1)
    with torch.no_grad():  # weights unlike any seed's initial ones, as a trained policy's are
        for param in policy.parameters():
            param.add_(0.01 * torch.randn_like(param))
    policy.save_pretrained(folder)
    return folder


def _copy(folder, tmp_path):
    return Path(shutil.copytree(folder, tmp_path / "pretrained_model"))


def test_an_intact_folder_loads_with_the_files_values(saved_pi0):
    policy = load(saved_pi0)
    stored = load_file(str(saved_pi0 / "model.safetensors"))
    own = policy.policy.state_dict()
    for key in list(stored)[:5]:
        torch.testing.assert_close(own[key], stored[key].to(own[key].dtype))


def test_a_type_changed_to_pi05_is_refused(saved_pi0, camera_dataset, tmp_path):
    folder = _copy(saved_pi0, tmp_path)
    config = json.loads((folder / "config.json").read_text())
    config["type"] = "pi05"
    (folder / "config.json").write_text(json.dumps(config))
    side = json.loads((folder / "arfm_lerobot.json").read_text())
    (folder / "arfm_lerobot.json").write_text(json.dumps(side | {"kind": "pi05"}))
    with pytest.raises(WeightsError, match="does not hold the weights of the policy"):
        load(folder)
    with pytest.raises(WeightsError, match="does not hold the weights of the policy"):
        build(LeRobotConfig(kind="pi05", path=str(folder)), camera_dataset)


def test_a_missing_tensor_is_refused_by_name(saved_pi0, camera_dataset, tmp_path):
    folder = _copy(saved_pi0, tmp_path)
    stored = load_file(str(folder / "model.safetensors"))
    gone = sorted(k for k in stored if "action_out_proj" in k)[0]
    del stored[gone]
    save_file(stored, str(folder / "model.safetensors"), metadata={"format": "pt"})
    with pytest.raises(WeightsError, match=f"missing \\({gone}"):
        load(folder)
    with pytest.raises(WeightsError, match=gone):
        build(LeRobotConfig(kind="pi0", path=str(folder)), camera_dataset)
    with pytest.raises(WeightsError, match=gone):
        load_policy(folder)  # what arfm eval --checkpoint reads


def test_a_truncated_weights_file_is_refused(saved_pi0, tmp_path):
    folder = _copy(saved_pi0, tmp_path)
    data = (folder / "model.safetensors").read_bytes()
    (folder / "model.safetensors").write_bytes(data[: len(data) // 3])
    with pytest.raises(WeightsError, match="cut short or corrupt"):
        load(folder)


def test_weights_of_the_same_shape_but_not_loaded_are_caught(saved_pi0, tmp_path, monkeypatch):
    """A loader that gives up after building the model (pi0's prints a warning and returns the
    initial weights) is caught by the values, whatever it printed."""
    from lerobot.policies.pi0.modeling_pi0 import PI0Policy

    folder = _copy(saved_pi0, tmp_path)
    monkeypatch.setattr(
        PI0Policy, "_fix_pytorch_state_dict_keys", _raising, raising=True
    )  # LeRobot catches this and returns the model as initialised
    with pytest.raises(WeightsError):
        load(folder)


def _raising(self, state_dict, config):
    if all(t.device.type == "meta" for t in state_dict.values()):
        return {k: v for k, v in state_dict.items()}  # arfm's key check: pass through
    raise RuntimeError("simulated failure inside LeRobot's loader")
