"""Strict weight loading (:mod:`arfm.policies.weights`) on small modules and on pi0_mini."""

from __future__ import annotations

import json

import pytest
import torch
from safetensors.torch import save_file, save_model
from torch import nn

from arfm.policies import Pi0Mini, Pi0MiniConfig
from arfm.policies.reinbot import ReinboTPi0Mini
from arfm.policies.weights import WeightsError, check_loaded, load_into, mismatch
from arfm.train.policy import load_pretrained


class Tied(nn.Module):
    def __init__(self):
        super().__init__()
        self.embed = nn.Embedding(5, 3)
        self.head = nn.Linear(3, 5, bias=False)
        self.head.weight = self.embed.weight  # stored once by save_model
        self.norm = nn.LayerNorm(3)


def test_a_tied_copy_missing_from_the_file_is_loaded_not_refused(tmp_path):
    source = Tied()
    save_model(source, str(tmp_path / "w.safetensors"))
    target = Tied()
    load_into(target, tmp_path / "w.safetensors")
    for key, value in source.state_dict().items():
        torch.testing.assert_close(target.state_dict()[key], value)
    assert target.head.weight.data_ptr() == target.embed.weight.data_ptr()


def test_missing_unexpected_and_reshaped_tensors_are_each_named(tmp_path):
    state = {k: v.clone() for k, v in Tied().state_dict().items() if k != "head.weight"}
    del state["norm.bias"]
    state["extra.weight"] = torch.zeros(2)
    state["norm.weight"] = torch.ones(4)
    problem = mismatch(Tied(), {k: tuple(v.shape) for k, v in state.items()})
    assert "1 of the model's tensors are missing (norm.bias)" in problem
    assert "1 are not the model's (extra.weight)" in problem
    assert "norm.weight [4] (model [3])" in problem
    save_file(state, str(tmp_path / "w.safetensors"))
    target = Tied()
    before = {k: v.clone() for k, v in target.state_dict().items()}
    with pytest.raises(WeightsError, match=r"norm\.bias"):
        load_into(target, tmp_path / "w.safetensors")
    for key, value in before.items():  # nothing half-loaded
        torch.testing.assert_close(target.state_dict()[key], value)


def test_a_truncated_or_absent_file_is_named(tmp_path):
    save_model(Tied(), str(tmp_path / "w.safetensors"))
    data = (tmp_path / "w.safetensors").read_bytes()
    (tmp_path / "cut.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(WeightsError, match=r"cut\.safetensors cannot be read .*cut short"):
        load_into(Tied(), tmp_path / "cut.safetensors")
    with pytest.raises(WeightsError, match=r"nothing\.safetensors is missing"):
        load_into(Tied(), tmp_path / "nothing.safetensors")


def test_non_finite_weights_are_refused_with_their_names(tmp_path):
    source = Tied()
    with torch.no_grad():
        source.norm.bias[1] = float("nan")
    save_model(source, str(tmp_path / "w.safetensors"))
    with pytest.raises(WeightsError, match=r"1 weight tensors are not finite \(norm.bias\)"):
        load_into(Tied(), tmp_path / "w.safetensors")


def test_check_loaded_tells_initial_weights_from_loaded_ones(tmp_path):
    """What a lenient loader that gave up leaves behind (the model's initial values, every key
    present) is refused; the same module holding the file's values passes."""
    torch.manual_seed(0)
    source = Tied()
    save_model(source, str(tmp_path / "model.safetensors"))
    torch.manual_seed(1)
    fresh = Tied()
    with pytest.raises(WeightsError, match="does not hold the file's values"):
        check_loaded(fresh, tmp_path)
    fresh.load_state_dict(source.state_dict())
    check_loaded(fresh, tmp_path)


def _tiny_config() -> Pi0MiniConfig:
    return Pi0MiniConfig(
        env_state_dim=5,
        horizon=4,
        n_action_steps=2,
        width=32,
        expert_width=32,
        depth=1,
        heads=2,
        head_dim=16,
    )


def test_pi0_mini_with_reinbots_config_is_refused_naming_the_keys(tmp_path):
    """A pi0_mini folder whose config.json was swapped for a ReinboT one: refused with the
    tensors ReinboT has and the file lacks (not a raw load_state_dict traceback)."""
    Pi0Mini(_tiny_config()).save_pretrained(tmp_path / "mini")
    ReinboTPi0Mini(_tiny_config()).save_pretrained(tmp_path / "reinbot")
    (tmp_path / "mini" / "config.json").write_text(
        (tmp_path / "reinbot" / "config.json").read_text()
    )
    assert json.loads((tmp_path / "mini" / "config.json").read_text())["policy"] == "reinbot"
    with pytest.raises(WeightsError, match="tensors are missing") as err:
        load_pretrained(tmp_path / "mini")
    assert "mini/model.safetensors" in str(err.value)
    again = load_pretrained(tmp_path / "reinbot")  # its own folder loads
    assert isinstance(again, ReinboTPi0Mini)
