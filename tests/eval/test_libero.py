"""LIBERO through LeRobot: absent here, so the tests pin the absence message, the action-noise
wrapper on a LIBERO-shaped vector environment, and the SR summary of LeRobot's result dict."""

from __future__ import annotations

import importlib.util
import typing

import numpy as np
import pytest

from arfm.eval import libero


@pytest.mark.skipif(importlib.util.find_spec("libero") is not None, reason="LIBERO installed")
def test_missing_libero_says_what_to_install(tmp_path):
    with pytest.raises(libero.LiberoUnavailable, match=r'pip install "lerobot\[libero\]==0.6.1"'):
        libero.check_libero()
    with pytest.raises(libero.LiberoUnavailable):
        libero.evaluate_libero(tmp_path, suite="libero_10")
    from arfm.cli import main

    assert main(["libero", "--checkpoint", str(tmp_path)]) == 2


class _Recorder:
    """A gymnasium env with LIBERO's action space ([-1, 1]^7) that records what it executes."""

    executed: typing.ClassVar[list] = []

    def __init__(self):
        import gymnasium as gym

        self.action_space = gym.spaces.Box(-1.0, 1.0, (7,), np.float32)
        self.observation_space = gym.spaces.Box(0, 255, (8, 8, 3), np.uint8)

    def reset(self, seed=None, options=None):
        return np.zeros((8, 8, 3), np.uint8), {}

    def step(self, action):
        _Recorder.executed.append(np.array(action))
        return np.zeros((8, 8, 3), np.uint8), 0.0, False, False, {}

    def close(self):
        pass

    def render(self):
        return None


def _vector_env(n):
    import gymnasium as gym

    class Env(_Recorder, gym.Env):
        pass

    return gym.vector.SyncVectorEnv([Env for _ in range(n)])


def test_noisy_actions_adds_seeded_gaussian_noise_and_clips():
    _Recorder.executed = []
    wrap = libero.noisy_actions_wrapper()
    env = wrap(_vector_env(2), sigma=0.2, seed=5)
    env.reset(seed=0)
    actions = np.array([[0.0] * 7, [0.95] * 7], np.float32)
    env.step(actions)
    rng = np.random.default_rng(5)
    expected = np.clip(actions + 0.2 * rng.standard_normal(actions.shape), -1, 1)
    np.testing.assert_allclose(np.stack(_Recorder.executed), expected, rtol=1e-6, atol=1e-6)
    assert np.stack(_Recorder.executed).max() <= 1.0
    _Recorder.executed = []
    still = wrap(_vector_env(1), sigma=0.0, seed=5)
    still.reset(seed=0)
    still.step(actions[:1])
    np.testing.assert_array_equal(_Recorder.executed[0], actions[0])
    with pytest.raises(ValueError, match="sigma"):
        wrap(_vector_env(1), sigma=-0.1, seed=0)


def test_summary_has_wilson_intervals():
    info = {
        "per_task": [
            {"task_group": "libero_10", "task_id": 0, "metrics": {"successes": [True, False]}},
            {"task_group": "libero_10", "task_id": 1, "metrics": {"successes": [True, True]}},
        ]
    }
    s = libero.summarise(info, noise_std=0.1)
    assert s["eval/sr"] == 0.75 and s["eval/n_episodes"] == 4
    lo, hi = s["eval/sr_ci95"]
    assert lo < 0.75 < hi
    assert [t["sr"] for t in s["tasks"]] == [0.5, 1.0]
