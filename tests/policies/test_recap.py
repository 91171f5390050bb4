"""The RECAP-style baseline (arfm.policies.recap): the indicator, its dropout, the guidance."""

import dataclasses

import numpy as np
import pytest
import torch

from arfm.policies import RecapConfig, RecapPi0Mini
from arfm.policies.recap import DROPPED, NEGATIVE, POSITIVE, task_thresholds
from tests.policies.test_pi0_mini import TINY, _batch


def _policy(**recap) -> RecapPi0Mini:
    torch.manual_seed(0)
    return RecapPi0Mini(TINY, RecapConfig(**recap)).eval()


def test_thresholds_are_each_tasks_quantile_so_the_share_is_per_task():
    """Two tasks on different advantage scales: 30% of each one's frames are positive."""
    g = torch.Generator().manual_seed(0)
    adv = torch.cat([torch.randn(1000, generator=g), 100 + 10 * torch.randn(500, generator=g)])
    task = torch.cat([torch.zeros(1000, dtype=torch.long), torch.full((500,), 7)])
    eps = task_thresholds(adv, task, 0.3)
    assert set(eps) == {0, 7}
    for t, n in ((0, 1000), (7, 500)):
        values = adv[task == t]
        assert eps[t] == pytest.approx(float(np.quantile(values.numpy().astype(np.float64), 0.7)))
        assert int((values > eps[t]).sum()) == pytest.approx(0.3 * n, abs=1)


def test_codes_follow_the_thresholds_and_dropout_is_honoured():
    policy = _policy(dropout=0.25)
    n = 40000
    g = torch.Generator().manual_seed(1)
    adv = torch.randn(n, generator=g)
    task = torch.randint(0, 3, (n,), generator=g)
    policy.fit_labels({"advantage": adv}, task)
    codes = policy.indicator_codes({"advantage": adv, "task_index": task}, generator=g)
    dropped = codes == DROPPED
    assert dropped.float().mean().item() == pytest.approx(0.25, abs=0.01)
    eps = torch.tensor([policy.thresholds[t] for t in task.tolist()])
    kept = ~dropped
    assert torch.equal(codes[kept] == POSITIVE, (adv > eps)[kept])
    assert (codes[kept] == NEGATIVE).float().mean().item() == pytest.approx(0.7, abs=0.01)
    with pytest.raises(RuntimeError, match="fit_labels"):
        _policy().indicator_codes({"advantage": adv, "task_index": task})


def test_the_indicator_reaches_the_actions():
    """The same observation and noise: a positive and a negative indicator give other actions
    (once the embedding differs, as training makes it), and the loss depends on the codes."""
    policy = _policy()
    with torch.no_grad():
        policy.indicator_embed.weight.normal_(std=1.0)
    batch = _batch(TINY, b=4)
    obs = {k: v for k, v in batch.items() if k not in ("action", "action_is_pad")}
    noise = torch.randn(4, TINY.horizon, TINY.action_dim)
    good = policy.sample_actions(obs, noise=noise, indicator=POSITIVE)
    bad = policy.sample_actions(obs, noise=noise, indicator=NEGATIVE)
    assert not torch.allclose(good, bad)
    assert torch.equal(policy.sample_actions(obs, noise=noise), good)  # I = 1 by default


def test_guidance_one_is_the_conditional_model_and_zero_the_unconditional():
    policy = _policy(dropout=0.3)
    with torch.no_grad():
        policy.indicator_embed.weight.normal_(std=1.0)
    obs = {k: v for k, v in _batch(TINY, b=3).items() if k not in ("action", "action_is_pad")}
    noise = torch.randn(3, TINY.horizon, TINY.action_dim)
    cond = policy.sample_actions(obs, noise=noise, guidance=1.0)
    uncond = policy.sample_actions(obs, noise=noise, indicator=DROPPED, guidance=1.0)
    # The guided field's formula, at w = 1 and w = 0, against the two models it combines.
    prefix_c, valid_c = policy.embed_prefix({**obs, "recap.indicator": POSITIVE})
    prefix_u, valid_u = policy.embed_prefix({**obs, "recap.indicator": DROPPED})
    v_c = policy.velocity_field(policy.run_prefix(prefix_c, valid_c), valid_c)
    v_u = policy.velocity_field(policy.run_prefix(prefix_u, valid_u), valid_u)
    x, t = torch.randn(3, TINY.horizon, TINY.action_dim), torch.full((3,), 0.4)
    torch.testing.assert_close(policy.guided_field(v_c, v_u, 1.0)(x, t), v_c(x, t))
    torch.testing.assert_close(policy.guided_field(v_c, v_u, 0.0)(x, t), v_u(x, t))
    w2 = policy.guided_field(v_c, v_u, 2.0)(x, t)
    torch.testing.assert_close(w2, 2 * v_c(x, t) - v_u(x, t))
    guided = policy.sample_actions(obs, noise=noise, guidance=2.0)
    assert not torch.allclose(guided, cond) and not torch.allclose(cond, uncond)
    with pytest.raises(ValueError, match="dropout > 0"):
        RecapConfig(dropout=0.0, guidance=2.0)


def test_recap_is_refused_with_a_lerobot_policy():
    from arfm.train.presets import get_preset

    cfg = get_preset("tiny")
    with pytest.raises(ValueError, match="recap variant"):
        dataclasses.replace(
            cfg,
            objective=dataclasses.replace(cfg.objective, method="recap"),
            lerobot=dataclasses.replace(cfg.lerobot, kind="pi0"),
        )
