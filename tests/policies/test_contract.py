"""The typed policy contract: every policy's config is a PolicySpec, forward returns a FlowLoss."""

import torch

from arfm.policies import Pi0Mini
from arfm.policies.lerobot.adapter import PolicyView
from arfm.policies.protocol import FlowLoss, FlowPolicy, PolicySpec
from arfm.policies.reinbot import ReinboTPi0Mini
from tests.policies.test_pi0_mini import TINY, _batch


def test_every_policy_config_fills_the_spec():
    view = PolicyView(
        kind="pi0", horizon=8, action_dim=4, noise_dim=32, state_dim=4, n_action_steps=8,
        num_inference_steps=10, cameras=("observation.images.corner",), image_size=32,
    )  # fmt: skip
    for config in (TINY, view):
        assert isinstance(config, PolicySpec), type(config).__name__
    assert view.noise_shape == (8, 32) and TINY.noise_shape == (TINY.horizon, TINY.action_dim)


def test_forward_returns_one_type_for_pi0_mini_and_reinbot():
    torch.manual_seed(0)
    batch = {**_batch(TINY, b=4), "rtg": torch.randn(4)}
    for policy in (Pi0Mini(TINY), ReinboTPi0Mini(TINY)):
        assert isinstance(policy, FlowPolicy) and isinstance(policy.config, PolicySpec)
        out = policy(batch)
        assert isinstance(out, FlowLoss) and out.per_sample.shape == (4,)
        assert isinstance(out.extras, dict)
    assert set(out.extras) >= {"aux_loss", "rtg_loss", "gate"}  # ReinboT's return regression
    assert Pi0Mini(TINY)(batch).extras == {}
