"""LIBERO through LeRobot: absent here, so the tests pin the absence message, the perturbed
environments in LeRobot's own evaluation loop on LIBERO-shaped environments, the reuse of result
files, and the SR summary of LeRobot's result dict."""

from __future__ import annotations

import importlib.util
import json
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


class _FakeLibero:
    """A LIBERO-shaped sub-environment as LeRobot's ``LiberoEnv`` behaves: sub-env i of n starts
    at initial state i and moves on by n at every reset (autoresets included); an episode from
    state s lasts s % 3 + 1 steps and succeeds where s is even. It records what it executes."""

    log: typing.ClassVar[list] = []
    """(initial state, reset seed) of every reset, and ("step", state, action) of every step."""

    def __init__(self, index: int, stride: int):
        import gymnasium as gym

        self.action_space = gym.spaces.Box(-1.0, 1.0, (7,), np.float32)
        image = gym.spaces.Box(0, 255, (8, 8, 3), np.uint8)
        self.observation_space = gym.spaces.Dict({"pixels": gym.spaces.Dict({"image": image})})
        self.metadata = {"render_fps": 20}
        self._max_episode_steps = 10
        self.task_description = "pick up the bowl"
        self.next_state, self.stride = index, stride

    def _obs(self):
        return {"pixels": {"image": np.zeros((8, 8, 3), np.uint8)}}

    def reset(self, seed=None, options=None):
        self.state, self.t = self.next_state, 0
        self.next_state += self.stride
        _FakeLibero.log.append((self.state, seed))
        return self._obs(), {"is_success": False}

    def step(self, action):
        _FakeLibero.log.append(("step", self.state, np.array(action)))
        self.t += 1
        done = self.t >= self.state % 3 + 1
        return self._obs(), 0.0, done, False, {"is_success": done and self.state % 2 == 0}

    def close(self):
        pass

    def render(self):
        return None


def _libero_like(n_envs):
    import gymnasium as gym

    class Env(_FakeLibero, gym.Env):
        pass

    fns = [lambda i=i: Env(i, n_envs) for i in range(n_envs)]
    return gym.vector.SyncVectorEnv(fns, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)


def _constant_policy(value: float):
    """A LeRobot policy (LeRobot's loop asks for a PreTrainedPolicy) that asks for the same
    action every step: what the noise is added to."""
    import torch
    from lerobot.policies.pretrained import PreTrainedPolicy

    class Constant(PreTrainedPolicy):
        name = "constant"
        config_class = object  # never built from a config

        def __init__(self):
            torch.nn.Module.__init__(self)  # no config: nothing of LeRobot's set-up is used

        def reset(self):
            pass

        def select_action(self, observation):
            return torch.full((len(observation["task"]), 7), value)

        # PreTrainedPolicy's other abstract methods: the evaluation loop never calls them, so
        # any call is a failure of the test.
        def predict_action_chunk(self, observation):
            raise AssertionError("the evaluation loop asks select_action only")

        def forward(self, batch):
            raise AssertionError("the evaluation loop does not train")

        def get_optim_params(self):
            return []

    return Constant()


@pytest.mark.lerobot
def test_lerobots_loop_runs_perturbed_envs_each_episode_from_its_own_state_and_noise():
    """Through LeRobot's own eval_policy_all, with two sub-environments whose episodes end at
    different steps: episode e starts from initial state e (a finished sub-environment is
    frozen, not reset onto the next state), and its executed actions are the policy's plus the
    noise of the stream seeded by (seed + e, task), clipped."""
    from lerobot.scripts.lerobot_eval import eval_policy_all

    identity = lambda x: x  # noqa: E731
    _FakeLibero.log = []
    sigma, seed, value = 0.3, 1000, 0.9
    envs = {"libero_10": {3: libero.perturb(_libero_like(2), sigma, salt=3)}}
    info = eval_policy_all(
        envs, _constant_policy(value), identity, identity, identity, identity, 4, start_seed=seed
    )
    seeded = [(state, s) for state, s in (e for e in _FakeLibero.log if e[0] != "step")]
    evaluated = [state for state, s in seeded if s is not None]
    assert evaluated == [0, 1, 2, 3]  # episode e from state e, whatever ended first
    assert [s for _, s in seeded if s is not None] == [seed + e for e in range(4)]
    result = libero.summarise(info, sigma, seed)
    task = result["tasks"][0]
    assert task["successes"] == [True, False, True, False] and task["seeds"] == [
        1000,
        1001,
        1002,
        1003,
    ]
    assert result["eval/sr"] == 0.5 and result["eval/n_episodes"] == 4
    for state in range(4):
        executed = np.stack(
            [a for tag, s, a in (e for e in _FakeLibero.log if e[0] == "step") if s == state]
        )
        rng = np.random.default_rng([seed + state, 3])
        wanted = np.clip(value + sigma * rng.standard_normal((state % 3 + 1, 7)), -1, 1)
        np.testing.assert_allclose(executed, wanted, rtol=1e-6, atol=1e-6)
    assert (
        max(float(np.abs(a).max()) for tag, _, a in (e for e in _FakeLibero.log if e[0] == "step"))
        <= 1.0
    )


def test_noisy_actions_without_noise_clips_only_and_refuses_a_negative_sigma():
    wrap = libero.noisy_actions_wrapper()
    env = _libero_like(1).envs[0]
    still = wrap(env, sigma=0.0, salt=0)
    still.reset(seed=0)
    np.testing.assert_array_equal(still.action(np.array([0.5] * 6 + [1.5])), [0.5] * 6 + [1.0])
    with pytest.raises(ValueError, match="sigma"):
        wrap(env, sigma=-0.1, salt=0)
    with pytest.raises(TypeError, match="SyncVectorEnv"):
        libero.perturb(still, 0.1, 0)


def test_a_result_file_is_reused_only_for_its_checkpoint_and_settings(tmp_path):
    wanted = libero.settings("libero_10", 50, 1000, 1, None)
    path = tmp_path / "libero_10-noise0.1.json"
    assert not libero.check_reusable(path, "ckpt/a", wanted)
    path.write_text(json.dumps({"checkpoint": "ckpt/a", "settings": wanted, "eval/sr": 0.4}))
    assert libero.check_reusable(path, "ckpt/a", wanted)
    with pytest.raises(ValueError, match="checkpoint 'ckpt/a' there, 'ckpt/b' now"):
        libero.check_reusable(path, "ckpt/b", wanted)
    with pytest.raises(ValueError, match="n_action_steps None there, 5 now"):
        libero.check_reusable(path, "ckpt/a", {**wanted, "n_action_steps": 5})


def test_summary_has_wilson_intervals():
    info = {
        "per_task": [
            {"task_group": "libero_10", "task_id": 0, "metrics": {"successes": [True, False]}},
            {"task_group": "libero_10", "task_id": 1, "metrics": {"successes": [True, True]}},
        ]
    }
    s = libero.summarise(info, noise_std=0.1, seed=7)
    assert s["eval/sr"] == 0.75 and s["eval/n_episodes"] == 4
    assert s["tasks"][0]["seeds"] == [7, 8]
    lo, hi = s["eval/sr_ci95"]
    assert lo < 0.75 < hi
    assert [t["sr"] for t in s["tasks"]] == [0.5, 1.0]
    empty = libero.summarise(
        {"per_task": [{**info["per_task"][0], "metrics": {"successes": []}}]}, 0.0, 0
    )
    assert empty["eval/sr"] is None and empty["tasks"][0]["ci95"] is None
    json.dumps(empty, allow_nan=False)  # strict JSON: no NaN
