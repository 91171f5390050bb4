"""The default reward preset: the paper's 13 components and weights, made to rank (docs/rewards.md).

The ``paper`` preset reads the reward table literally (:data:`arfm.rewards.episode.COMPUTE`).
Read literally it does not rank demonstrations by quality, for three general reasons; the
default preset keeps every component and weight and removes each reason by one mechanism whose
argument holds for any dataset (80 Hz Meta-World, 10 Hz LIBERO, radians or metres, every
episode successful or not). docs/rewards.md gives the account for users.

(a) **Units.** A component's scale must not depend on the frame rate or the robot's units,
    or they, not the weights, decide the mix. Each smoothness term (``joint_vel``, ``joint_acc``,
    ``action_vel``, ``action_acc``) is divided by its mean magnitude over all frames of the
    dataset, and each MSE inside an ``exp`` (``img_mse_*``, ``joint_mse``) by its dataset mean:
    ``exp(-k MSE_t / mean MSE)``. Any change of units or frame rate multiplies a term on every
    frame by one constant, which the division cancels exactly; every component is then a pure
    number whose dataset mean is 1 (smoothness) or in (0, 1] (similarities), so the paper's
    weights are the weights. The scales are the dataset's own, recorded in ``arfm_labels.json``.
(b) **No reward for lasting longer.** With gamma = 1 a return sums frames, so any positive
    per-frame reward pays a slower demonstration for its extra frames. Every bounded
    higher-is-better component c in [0, 1] enters as the cost ``c - 1`` (0 exactly at the
    sub-goal) and the smoothness terms are costs already, so r_t <= 0 on every frame.
(c) **Failure costs more than standing still gains.** Costs (b) alone still let a paused or
    stalled arm pay almost nothing per frame (it sits on its own sub-goal image and does not
    move). ``success`` becomes the shortest-path cost "task not yet done at frame t": -1 on the
    frames before the first success frame, 0 from it (its return is minus the time to success),
    so every frame before the task is done costs at least w_success, whatever the images show.
    A failed episode also pays, on its last frame, a failure cost F_g: the total cost
    ``-G_0`` of the costliest successful episode of its advantage group g. Bound: every
    r_t <= 0, so a successful episode's G_t >= its G_0 >= -F_g for every t, while a failed
    episode's G_t <= -F_g - w_success for every t; hence every failed episode ranks below every
    successful one of its group, by G_0 and by its mean over frames of G_t (with gamma = 1 and no
    RTG normalisation, the defaults). F_g is in the reward's own units and needs no constant; a
    group without a successful episode pays F_g = 0 (a cost common to all of its episodes would
    change no advantage).

(d) **Progress against the task, not against the episode.** The paper's ``progress`` is
    n(t)/S with S the episode's *own* number of sub-goal segments. A pause is a key frame, so an
    arm that stops makes its own last sub-goal and sits at progress 1 for the rest of its
    episode: own-S progress says how far an episode got through its own segmentation, not
    through the task. The default measures it against one reference per advantage group g:
    ``progress_t = min(n(t), S_ref,g) / S_ref,g`` (entering as the cost ``progress_t - 1``),
    where n(t) = 1 + the number of *gripper-change* key frames before t, and n(t) = S_ref,g
    from the frame the task is done. Pauses do not count (standing still is not progress; a
    pause stays a key frame for the similarity components, where it is the pose the arm
    reached), nor does a failed episode's last frame (that is where the step limit hit). S_ref,g
    is the number of sub-goals a successful episode of g reaches at its done frame, n(done):
    the low median over g's successful episodes (the count of one actual demonstration, and the
    typical one; no constant), else, in a group without a successful episode, the most any of
    its episodes reached. All of a group's episodes are thus measured on the same scale, and an
    episode pays ``w_progress (1 - n/S_ref)`` on every frame until it has made S_ref sub-goals or
    done the task: a stalled arm keeps paying for the sub-goals it has not reached, an arm that
    keeps working through them does not. With every episode successful (LIBERO) S_ref is the
    typical demonstration's count, and an operator's hesitation earns no progress. S_ref per
    group is recorded in ``arfm_labels.json`` (``preset.progress``).

(e) **A failed episode's last frame is no sub-goal.** The similarity components (six image
    terms, the joint term) measure how close frame t is to its sub-goal, the last frame of its
    segment. A failed episode's last segment ends where the step limit hit, not at a pose the
    demonstration reached on its way (the argument of (d) for ``progress``), so the similarity
    to it says nothing about the task, and an arm that stops for good and sits there until the
    limit gets full credit on all seven terms for doing nothing. Its frames have no sub-goal,
    so they earn no similarity credit: each of the seven terms at its floor, the cost -1.
    Successful episodes, and so every episode of demonstration-only data (LIBERO), are
    untouched, and so are the failure cost F and the bound of (c) (every reward is still <= 0).
    ``--reward.failed_last_frame_goal true`` labels without (e).

The per-frame success time is the first frame with ``next.success`` where the dataset has the
column, else the last frame of a successful episode.

Each episode's values are computed on their own (:mod:`arfm.rewards.episode`). The steps that
read the episodes together, the scales of (a), the failure costs of (c), S_ref of (d) and the
unreached sub-goals of (e), are :func:`dataset_components`: it turns the concatenated values into
the table's components and records what it measured for ``arfm_labels.json``.
"""

from __future__ import annotations

import statistics
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from arfm.rewards.components import WEIGHTS, weighted_sum
from arfm.rewards.config import LabelConfig

if TYPE_CHECKING:
    from arfm.rewards.inputs import EpisodeLabels

SMOOTHNESS = ("joint_vel", "joint_acc", "action_vel", "action_acc")
"""Components divided by their dataset mean magnitude (a)."""
MSE = ("img_mse_main", "img_mse_wrist", "joint_mse")
"""Components whose MSE is divided by its dataset mean inside the exp (a)."""
K_OF = {"img_mse_main": "k_mse", "img_mse_wrist": "k_mse", "joint_mse": "k_joint"}


def dataset_scales(values: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Per scaled component, the mean magnitude of its per-episode values over all frames [N].

    A component that is 0 on every frame gets scale 1 (it stays 0; nothing to divide).
    """
    out = {}
    for name in (*SMOOTHNESS, *MSE):
        if name in values:
            scale = float(np.mean(np.abs(values[name])))
            out[name] = scale if scale > 0 else 1.0
    return out


def apply_scales(
    values: Mapping[str, np.ndarray], scales: Mapping[str, float], k: Mapping[str, float]
) -> dict[str, np.ndarray]:
    """The components [N] from the per-episode values and the dataset scales, in table order.

    ``k``: the MSE components' k (k_mse, k_joint) by component name. Other components pass through.
    """
    out = {}
    for name, v in values.items():
        if name in SMOOTHNESS:
            out[name] = v / scales[name]
        elif name in MSE:
            out[name] = np.exp(-k[name] * v / scales[name]) - 1.0
        else:
            out[name] = v
    return out


SIMILARITY = (
    "img_mse_main", "img_ssim_main", "img_orb_main",
    "img_mse_wrist", "img_ssim_wrist", "img_orb_wrist", "joint_mse",
)  # fmt: skip
"""Components that compare a frame with its sub-goal (e)."""


def unreached_goal(segment: np.ndarray, first: np.ndarray, success: np.ndarray) -> np.ndarray:
    """[N] bool: the frames of a failed episode's last segment, whose sub-goal would be the frame
    where the step limit hit (e).

    ``segment`` [N] each frame's 1-based segment; ``first`` [E] where each episode starts;
    ``success`` [E] bool.
    """
    lengths = np.diff(np.r_[first, len(segment)])
    last = np.repeat(np.maximum.reduceat(segment, first), lengths)
    return (segment == last) & ~np.repeat(success, lengths)


def failure_costs(
    reward: np.ndarray, first: np.ndarray, groups: np.ndarray, success: np.ndarray
) -> np.ndarray:
    """F per episode [E]: the costliest successful episode's -G_0 in its group for a failed one, else 0.

    ``reward`` [N] per frame without the failure cost; ``first`` [E] where each episode starts;
    ``groups`` [E] each episode's advantage group; ``success`` [E] bool.
    """
    cost = -np.add.reduceat(reward, first)
    out = np.zeros(len(first), dtype=np.float64)
    for g in np.unique(groups):
        members = groups == g
        won = members & success
        if won.any():
            out[members & ~success] = cost[won].max()
    return out


def reference_subgoals(
    reached: np.ndarray, most: np.ndarray, groups: np.ndarray, success: np.ndarray
) -> np.ndarray:
    """S_ref per episode [E]: the low median of ``reached`` over the successful episodes of its
    group, else (no successful episode in the group) the group's largest ``most``.

    ``reached`` [E]: n(done frame) of each episode (read for the successful ones only); ``most``
    [E]: each episode's largest n(t); ``groups`` [E] advantage groups; ``success`` [E] bool.
    """
    out = np.zeros(len(groups), dtype=np.float64)
    for g in np.unique(groups):
        members = groups == g
        won = members & success
        if won.any():
            out[members] = statistics.median_low(reached[won].tolist())
        else:
            out[members] = most[members].max()
    return out


def progress_cost(count: np.ndarray, s_ref: np.ndarray, done: np.ndarray) -> np.ndarray:
    """The default ``progress`` [N]: ``min(n(t), S_ref) / S_ref - 1``, and 0 where the task is done.

    ``count`` [N] n(t) (:func:`arfm.rewards.episode.subgoals_counted`); ``s_ref`` [N] each
    frame's group reference; ``done`` [N] bool, the frames from each episode's done frame on.
    """
    progress = np.minimum(count, s_ref) / s_ref
    return np.where(done, 0.0, progress - 1.0)


def dataset_components(
    cfg: LabelConfig,
    values: Mapping[str, np.ndarray],
    episodes: Sequence[EpisodeLabels],
    first: np.ndarray,
    groups: np.ndarray,
) -> tuple[dict[str, np.ndarray], dict]:
    """The components [N] from the episodes' values, and what the preset measured on the dataset.

    The paper preset's values are its components. The default preset divides the smoothness and
    MSE terms by their dataset means (a), gives a failed episode's last segment no similarity
    credit (e), measures progress against its group's reference number of sub-goals S_ref (d),
    and charges each failed episode its group's failure cost on its last frame (c), inside the
    ``success`` column so that ``reward`` stays the weighted sum of the table's columns.
    ``values`` [N] per component, the episodes concatenated in dataset order; ``first`` [E]
    where each episode starts; ``groups`` [N] each frame's advantage group.
    """
    if cfg.reward.preset == "paper":
        return dict(values), {"name": "paper"}
    scales = dataset_scales(values)
    k = {name: getattr(cfg.reward, attr) for name, attr in K_OF.items()}
    components = apply_scales(values, scales, k)
    summary = {"name": "default", "scales": scales, "progress": None, "failure_cost": None}
    won = np.array([bool(e.success) for e in episodes])
    if not cfg.reward.failed_last_frame_goal:
        summary["no_subgoal"] = _drop_unreached_goals(components, episodes, first)
    if "progress" in components:
        components["progress"], summary["progress"] = _progress(
            components["progress"], episodes, first, groups, won
        )
        summary["progress"]["group_kind"] = cfg.group
    if "success" in components:
        components["success"], summary["failure_cost"] = _charge_failures(
            components, first, groups, won
        )
    return components, summary


def _drop_unreached_goals(
    components: dict[str, np.ndarray], episodes: Sequence[EpisodeLabels], first: np.ndarray
) -> dict:
    """(e) in place: the similarity terms at -1 on a failed episode's last segment; the count."""
    segment = np.concatenate([e.segment for e in episodes])
    failed = np.array([e.success is False for e in episodes])  # not: unknown outcome
    unreached = unreached_goal(segment, first, ~failed)
    for name in SIMILARITY:
        if name in components:
            components[name] = np.where(unreached, -1.0, components[name])
    return {
        "statistic": "frames of a failed episode's last segment: no sub-goal, similarity terms at -1",
        "n_frames": int(unreached.sum()),
        "share": float(unreached.mean()),
    }


def _progress(
    count: np.ndarray,
    episodes: Sequence[EpisodeLabels],
    first: np.ndarray,
    groups: np.ndarray,
    won: np.ndarray,
) -> tuple[np.ndarray, dict]:
    """(d): the default ``progress`` [N] from the counts n(t) [N], and S_ref per group for the
    summary."""
    lengths = np.array([len(e.index) for e in episodes])
    done_at = np.array(
        [
            e.done_frame if e.done_frame is not None else n
            for e, n in zip(episodes, lengths, strict=True)
        ]
    )
    reached = count[first + np.minimum(done_at, lengths - 1)]
    most = count[first + lengths - 1]
    s_ref = reference_subgoals(reached, most, groups[first], won)
    frame = np.arange(len(count)) - np.repeat(first, lengths)
    done = frame >= np.repeat(done_at, lengths)
    per_group = {}
    for g in np.unique(groups[first]):
        members = groups[first] == g
        per_group[str(int(g))] = {
            "s_ref": float(s_ref[members][0]),
            "from": "successful episodes" if won[members].any() else "no success: most reached",
            "n_successful": int(won[members].sum()),
        }
    summary = {
        "statistic": "progress_t = min(n(t), S_ref) / S_ref, n(t) = 1 + gripper-change key frames "
        "before t (pauses and a failed episode's last frame do not count), 1 from the done frame; "
        "S_ref: low median of n(done frame) over the group's successful episodes",
        "group_kind": None,
        "per_group": per_group,
    }
    return progress_cost(count, np.repeat(s_ref, lengths), done), summary


def _charge_failures(
    components: Mapping[str, np.ndarray], first: np.ndarray, groups: np.ndarray, won: np.ndarray
) -> tuple[np.ndarray, dict]:
    """(c): the ``success`` column [N] with each failed episode's failure cost on its last
    frame, and the summary of what was charged."""
    cost = failure_costs(weighted_sum(components), first, groups[first], won)
    last = np.r_[first[1:], len(groups)] - 1
    success = components["success"].copy()
    success[last] -= cost / WEIGHTS["success"]
    charged = cost[~won]
    summary = {
        "statistic": "F on the last frame of a failed episode: the costliest successful -G_0 of its group",
        "n_failed": int((~won).sum()),
        "mean": float(charged.mean()) if len(charged) else None,
    }
    return success, summary
