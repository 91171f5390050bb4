"""The evaluation action-noise wrapper and the corrupted scripted experts."""

import numpy as np
import pytest

from arfm.envs.noise import ActionNoiseEnv, check_sigma, perturb
from arfm.envs.profiles import CORRUPTION_PROFILES, PROFILE_INDEX, CorruptionProfile


def test_perturb_adds_noise_of_the_requested_std():
    rng = np.random.default_rng(0)
    actions = np.zeros((20_000, 4))
    for sigma in (0.05, 0.2):
        noisy = perturb(actions, sigma, rng)
        assert noisy.dtype == np.float32 and noisy.shape == actions.shape
        assert abs(noisy.std() - sigma) < 0.02 * sigma
        assert abs(noisy.mean()) < 0.01 * sigma * 4
        # Independent across dimensions.
        assert abs(np.corrcoef(noisy[:, 0], noisy[:, 1])[0, 1]) < 0.03


def test_perturb_clips_to_the_action_bounds():
    rng = np.random.default_rng(1)
    noisy = perturb(np.full((5000, 4), 0.9), 0.5, rng)
    assert noisy.max() == 1.0 and noisy.min() >= -1.0
    # Half the draws push 0.9 above 1: about half the entries sit on the bound.
    assert 0.35 < (noisy == 1.0).mean() < 0.65


def test_zero_sigma_is_the_identity_and_draws_nothing():
    rng = np.random.default_rng(2)
    state = rng.bit_generator.state
    a = np.array([[0.3, -0.2, 2.0, -5.0]])
    assert np.array_equal(perturb(a, 0.0, rng), np.clip(a, -1, 1).astype(np.float32))
    assert rng.bit_generator.state == state


def test_bad_sigma_is_refused():
    check_sigma(1.0)
    for bad in (-0.1, float("nan"), float("inf"), 1.5, 1e9):
        with pytest.raises(ValueError, match="sigma"):
            check_sigma(bad)


@pytest.mark.sim
def test_noise_env_executes_the_perturbed_action():
    from arfm.envs.env import MetaWorldEnv

    env = MetaWorldEnv("reach-v3")
    try:
        noisy = ActionNoiseEnv(env, 0.3)
        noisy.reset(0, np.random.default_rng(7))
        reference = np.random.default_rng(7)
        for _ in range(5):
            action = np.array([0.1, 0.2, -0.3, 0.0])
            step = noisy.step(action)
            assert np.array_equal(step.action, perturb(action, 0.3, reference))
    finally:
        env.close()


def test_profiles_validate_their_parameters():
    with pytest.raises(ValueError, match="noise_std"):
        CorruptionProfile("bad", 1, noise_std=-1.0)
    with pytest.raises(ValueError, match="pause_steps"):
        CorruptionProfile("bad", 1, pause_steps=(5, 2))
    with pytest.raises(ValueError, match="pause_rate"):
        CorruptionProfile("bad", 1, pause_rate=2.0)


def _actions(task, profile, obs_seq, seed=0):
    from arfm.envs.experts import CorruptedExpert

    expert = CorruptedExpert(task, profile, np.random.default_rng(seed))
    return np.stack([expert.act(o) for o in obs_seq])


@pytest.fixture(scope="module")
def observations():
    """A fixed sequence of reach-v3 observations (the clean expert's rollout)."""
    from arfm.envs.env import MetaWorldEnv
    from arfm.envs.experts import expert, expert_action

    env = MetaWorldEnv("reach-v3")
    policy = expert("reach-v3")
    obs = [env.reset(0)]
    for _ in range(39):
        obs.append(env.step(expert_action(policy, obs[-1])).obs)
    env.close()
    return obs


@pytest.mark.sim
def test_clean_profile_is_the_expert_clipped(observations):
    from arfm.envs.experts import expert, expert_action

    policy = expert("reach-v3")
    clean = _actions("reach-v3", CORRUPTION_PROFILES[0], observations)
    raw = np.stack([np.clip(expert_action(policy, o), -1, 1) for o in observations])
    assert np.allclose(clean, raw, atol=1e-6)


@pytest.mark.sim
def test_corrupted_profiles_differ_and_repeat_with_their_seed(observations):
    for name in ("noise_0.5", "jitter", "pauses"):
        profile = CORRUPTION_PROFILES[PROFILE_INDEX[name]]
        a = _actions("reach-v3", profile, observations, seed=3)
        assert np.array_equal(a, _actions("reach-v3", profile, observations, seed=3))
        assert not np.array_equal(a, _actions("reach-v3", profile, observations, seed=4))
        assert np.all(np.abs(a) <= 1)


@pytest.mark.sim
def test_a_pause_stops_the_arm_and_holds_the_gripper(observations):
    always = CorruptionProfile("always_pause", 1, pause_rate=1.0, pause_steps=(5, 5))
    a = _actions("reach-v3", always, observations)
    assert np.all(a[:5, :3] == 0) and np.all(a[:5, 3] == 0.0)


@pytest.mark.sim
def test_a_stall_stops_the_arm_for_good(observations):
    stall = CorruptionProfile("stall_early", 6, stall_at=(0.1, 0.1))
    a = _actions("reach-v3", stall, observations)
    from arfm.envs.suites import CLEAN_EXPERT_MEAN_LENGTH

    at = int(0.1 * CLEAN_EXPERT_MEAN_LENGTH["reach-v3"])
    assert np.any(a[:at, :3] != 0) and np.all(a[at:, :3] == 0)
