"""The one interface through which the evaluation runner drives a policy.

A policy for :class:`arfm.eval.runner.Runner` is any object with:

``observation_keys: frozenset[str]``
    The observation entries it reads, from ``arfm.envs.observation.OBSERVATION_KEYS``:
    ``observation.images.corner``, ``observation.images.gripperPOV`` (uint8 [N, S, S, 3]),
    ``observation.state`` (float32 [N, 4]), ``observation.joints`` (float32 [N, 7]),
    ``observation.environment_state`` (float32 [N, 39]). The runner renders a camera only when
    its key is listed (rendering dominates the cost of a rollout). The state entries and
    ``task`` are always present.

``reset(n_envs: int) -> None``
    Called before each batch of ``n_envs`` episodes starts (all of them at step 0). A policy that
    keeps per-episode state (a recurrent state, a history) clears it here.

``select_actions(obs: dict[str, np.ndarray | list[str]]) -> np.ndarray | torch.Tensor``
    One batched call for all N = n_envs environments of the batch, returning an action chunk per
    environment, shape [N, H, 4] (H >= 1, any H per call), in the environment's action space
    [-1, 1] (the runner clips). ``obs`` holds the entries above with a leading N axis and
    ``obs["task"]``, the N instruction strings. Keys and layouts are exactly those of the
    datasets written by ``arfm collect``: images are raw uint8 HWC (a LeRobot dataset yields
    float CHW in [0, 1]; converting is the policy's job, like normalisation).

The runner executes the first ``min(n_action_steps, H)`` actions of every chunk and then calls
``select_actions`` again, for the whole batch at once; ``n_action_steps`` is the runner's
setting, else the policy's optional attribute ``n_action_steps: int``, else H (the whole
chunk). Environments whose episode has ended stay in the batch until the batch is over: their
rows carry their last observation and their actions are ignored, so row i is always the same
episode between two ``reset`` calls.

A learned flow policy implements it by wrapping ``policy.sample_actions(obs, num_steps=10)``
(``[B, H, D_a]``, docs/algorithm.md): :class:`arfm.eval.learned.FlowPolicyAdapter` does, and
``arfm eval --checkpoint`` loads a trained pi0_mini through it (:mod:`arfm.eval.loaders`).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from arfm.envs.observation import ACTION_DIM, OBSERVATION_KEYS

ObservationBatch = dict[str, "np.ndarray | list[str]"]


@runtime_checkable
class Policy(Protocol):
    """See the module docstring: the contract between a policy and the evaluation runner."""

    observation_keys: frozenset[str]

    def reset(self, n_envs: int) -> None: ...

    def select_actions(self, obs: ObservationBatch): ...


def check_policy(policy: object) -> frozenset[str]:
    """Validate that ``policy`` implements :class:`Policy`; its observation keys."""
    if not isinstance(policy, Policy):
        raise TypeError(
            f"{type(policy).__name__} is not an evaluation policy: it needs observation_keys, "
            f"reset(n_envs) and select_actions(obs) (see arfm.eval.protocol)"
        )
    keys = frozenset(policy.observation_keys)
    unknown = sorted(keys - set(OBSERVATION_KEYS))
    if unknown:
        raise ValueError(
            f"policy asks for unknown observation keys {unknown}; the runner provides "
            f"{', '.join(OBSERVATION_KEYS)} (and 'task')"
        )
    return keys


def as_action_chunks(actions: object, n_envs: int) -> np.ndarray:
    """The policy output as a float32 array [N, H, 4], validated (shape, finiteness)."""
    if hasattr(actions, "detach"):  # a torch.Tensor, possibly on an accelerator
        actions = actions.detach().float().cpu().numpy()
    chunks = np.asarray(actions, dtype=np.float32)
    if chunks.ndim != 3 or chunks.shape[0] != n_envs or chunks.shape[2] != ACTION_DIM:
        raise ValueError(
            f"select_actions must return action chunks of shape [n_envs={n_envs}, H, "
            f"{ACTION_DIM}], got {chunks.shape}"
        )
    if chunks.shape[1] < 1:
        raise ValueError("select_actions returned empty action chunks (H = 0)")
    if not np.all(np.isfinite(chunks)):
        raise ValueError("select_actions returned non-finite actions (NaN or inf)")
    return chunks
