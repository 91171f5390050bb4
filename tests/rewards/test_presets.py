"""The two reward presets (docs/rewards.md): ``paper`` pinned to golden labels, ``default`` on hand-made
episodes (slowed down, stalled and failed, resampled, other units)."""

import numpy as np
import pyarrow.parquet as pq
import pytest

from arfm.rewards import presets
from arfm.rewards.components import WEIGHTS
from arfm.rewards.config import LabelConfig, RewardConfig, SegmentationConfig
from arfm.rewards.episode import EpisodeInputs, label_episode
from arfm.rewards.labeller import label_dataset
from tests.data.builders import Episode, metaworld_episode, write_dataset
from tests.rewards.golden.make_paper_labels import CASES, GOLDEN, make

pytestmark = pytest.mark.lerobot

SEG = SegmentationConfig(pause_min_s=0.04)
PAPER = RewardConfig(preset="paper")


def quick(**kwargs) -> LabelConfig:
    return LabelConfig(
        **{"workers": 1, "progress": False, "plots": False, "segmentation": SEG, **kwargs}
    )


@pytest.mark.parametrize("name", sorted(CASES))
def test_paper_preset_reproduces_the_golden_labels(tmp_path, name):
    """The literal table as the labeller wrote it before the presets existed: integer columns
    bit for bit, float columns to the last few bits. numpy's elementwise exp / log and SIMD
    reductions round differently on different CPUs (measured: at most 1.1e-16, one unit in the
    last place, on 54 float values of the two tables between the machine that wrote them and an
    AMD EPYC), so bit-for-bit floats would test the machine, not the labeller."""
    expected = pq.read_table(GOLDEN / f"{name}.parquet")
    got = make(name, tmp_path / name)
    assert got.column_names == expected.column_names
    for column in expected.column_names:
        a, b = got.column(column).to_numpy(), expected.column(column).to_numpy()
        assert a.dtype == b.dtype, column
        if np.issubdtype(a.dtype, np.floating):
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15, err_msg=column)
        else:
            assert np.array_equal(a, b), column


def _slowed(ep: Episode, factor: int) -> Episode:
    """The same episode, every frame shown ``factor`` times (a slower demonstration)."""
    return Episode(ep.task, {k: np.repeat(v, factor, axis=0) for k, v in ep.frames.items()})


def _stalled(ep: Episode, at: int, length: int) -> Episode:
    """The episode up to frame ``at``, then frozen there until ``length`` frames, never succeeding."""
    keep = np.minimum(np.arange(length), at)
    frames = {k: v[keep] for k, v in ep.frames.items()}
    frames["next.success"] = np.zeros((length, 1), dtype=bool)
    frames["next.done"] = (np.arange(length) == length - 1)[:, None]
    return Episode(ep.task, frames)


def _mean_advantage(table) -> dict[int, float]:
    t = table.to_pandas()
    return t.groupby("episode_index")["advantage"].mean().to_dict()


@pytest.fixture(scope="module")
def copies(tmp_path_factory):
    """Episode 0 and, of the same task, its slowed copy (1), its stalled failed copy (2) and two
    other successful demonstrations (3, 4). Success from next.success (no collection file)."""
    rng = np.random.default_rng(5)
    task = "push the puck to the goal"
    original = metaworld_episode(rng, task, 24, 32, 0.0, True)
    others = [metaworld_episode(rng, task, n, 32, 0.02, True) for n in (22, 28)]
    episodes = [original, _slowed(original, 2), _stalled(original, 10, 60), *others]
    return write_dataset(tmp_path_factory.mktemp("copies") / "ds", episodes, fps=80)


def test_a_slowed_down_copy_earns_a_lower_mean_advantage(copies, tmp_path):
    adv = _mean_advantage(label_dataset(copies, quick()).table)
    assert adv[1] < adv[0]


def test_a_copy_that_stalls_and_fails_earns_less_than_the_original(copies):
    result = label_dataset(copies, quick())
    adv = _mean_advantage(result.table)
    assert adv[2] < adv[0]
    # The bound of the failure cost: below every successful episode of the task, by G_0 too.
    assert adv[2] < min(adv[e] for e in (0, 1, 3, 4))
    t = result.table.to_pandas()
    g0 = t.groupby("episode_index")["rtg"].first()
    assert g0[2] < g0.drop(2).min()
    assert result.summary["ranking"]["mean"]["auc_success"] == 1.0


def test_the_paper_preset_pays_standing_still(copies):
    """The defect the default fixes, on the same episodes: read literally, the stalled failure
    (sitting on its own sub-goal for 50 frames) earns more than the successful original."""
    adv = _mean_advantage(label_dataset(copies, quick(reward=PAPER)).table)
    assert adv[2] > adv[0]


def test_failure_cost_is_the_costliest_success_of_the_group():
    # Episodes of 2 frames: costs 1, 3 (successful, group 0), 5 (failed, group 0), 2 (failed,
    # group 1, which has no success: no failure cost).
    reward = -np.array([0.5, 0.5, 1.0, 2.0, 4.0, 1.0, 1.0, 1.0])
    first = np.array([0, 2, 4, 6])
    groups = np.array([0, 0, 0, 1])
    success = np.array([True, True, False, False])
    np.testing.assert_array_equal(
        presets.failure_costs(reward, first, groups, success), [0.0, 0.0, 3.0, 0.0]
    )


def _smooth_motion(fps: float, seconds: float = 4.0) -> EpisodeInputs:
    """One continuous motion sampled at ``fps``: joints and actions are sines of time."""
    t = np.arange(int(seconds * fps)) / fps
    phases = np.linspace(0.0, 1.5, 7)
    joints = np.sin(2 * np.pi * 0.4 * t[:, None] + phases[None, :])
    actions = np.zeros((len(t), 4))
    actions[:, :3] = np.cos(2 * np.pi * 0.3 * t[:, None] + phases[None, :3])
    actions[:, 3] = np.tanh((t - seconds / 2) / 0.8)  # the gripper closes smoothly, too
    return EpisodeInputs(actions=actions, joints=joints, success=True)


def _components(inputs: EpisodeInputs, fps: float, reward: RewardConfig) -> dict:
    values, _ = label_episode(inputs, fps, reward)
    if reward.preset == "paper":
        return values
    k = {name: 1.0 for name in presets.MSE}
    return presets.apply_scales(values, presets.dataset_scales(values), k)


def _smoothness_shares(components: dict) -> dict[str, float]:
    """Each smoothness term's share of the smoothness cost: sum_t w_c |r_t^c| over the total."""
    cost = {c: WEIGHTS[c] * np.abs(components[c]).sum() for c in presets.SMOOTHNESS}
    return {c: v / sum(cost.values()) for c, v in cost.items()}


def test_resampling_at_another_fps_keeps_the_smoothness_weights():
    shares = {
        fps: _smoothness_shares(_components(_smooth_motion(fps), fps, RewardConfig()))
        for fps in (10.0, 80.0)
    }
    weights = {c: WEIGHTS[c] for c in presets.SMOOTHNESS}
    for fps in shares:
        for c in presets.SMOOTHNESS:
            assert shares[fps][c] == pytest.approx(weights[c] / sum(weights.values()), rel=1e-9)
    # Each unit-free term is the same function of time at both rates: its mean over each second
    # agrees up to discretisation (backward differences lag by half a frame; the first second
    # holds the frames where the differences start at 0, 1/10 of them at 10 Hz, 1/80 at 80 Hz).
    slow = _components(_smooth_motion(10.0), 10.0, RewardConfig())
    fast = _components(_smooth_motion(80.0), 80.0, RewardConfig())
    for c in presets.SMOOTHNESS:
        per_second = [v.reshape(4, -1).mean(axis=1) for v in (slow[c], fast[c])]
        np.testing.assert_allclose(per_second[0][1:], per_second[1][1:], rtol=0.2, err_msg=c)
    # Read literally, the action terms lose a factor fps^2 against the joint terms.
    paper = {
        fps: _smoothness_shares(_components(_smooth_motion(fps), fps, PAPER))
        for fps in (10.0, 80.0)
    }
    assert paper[10.0]["action_vel"] > 10 * paper[80.0]["action_vel"]


def test_joint_units_do_not_change_the_default_components():
    """Radians or milliradians: the same unit-free joint terms (the paper's change by 10^6)."""
    inputs = _smooth_motion(20.0)
    milli = EpisodeInputs(actions=inputs.actions, joints=inputs.joints * 1000, success=True)
    a, b = _components(inputs, 20.0, RewardConfig()), _components(milli, 20.0, RewardConfig())
    for c in ("joint_mse", "joint_vel", "joint_acc"):
        np.testing.assert_allclose(b[c], a[c], rtol=1e-9, atol=1e-12, err_msg=c)
    pa_, pb = _components(inputs, 20.0, PAPER), _components(milli, 20.0, PAPER)
    np.testing.assert_allclose(pb["joint_vel"], 1e6 * pa_["joint_vel"], rtol=1e-9)


def test_default_summary_records_the_dataset_scales(copies):
    s = label_dataset(copies, quick()).summary
    assert s["preset"]["name"] == "default"
    assert set(s["preset"]["scales"]) == {*presets.SMOOTHNESS, *presets.MSE}
    assert s["preset"]["failure_cost"]["n_failed"] == 1
    t = label_dataset(copies, quick()).table.to_pandas()
    # Unit-free: each smoothness column has mean magnitude 1 over the dataset.
    for c in presets.SMOOTHNESS:
        assert np.abs(t[c]).mean() == pytest.approx(1.0)
    # Costs: no frame earns a positive reward.
    assert (t["reward"] <= 0).all()


@pytest.fixture(scope="module")
def failures(tmp_path_factory):
    """Three successful demonstrations of a task (the gripper closes once in each: two sub-goals
    with the done frame), a failed copy of the first that stalls early, before its gripper
    change (2), and a failed demonstration that closed the gripper and kept moving, slowly,
    without ever succeeding (3); both failures run to the same step limit of 60 frames."""
    rng = np.random.default_rng(11)
    task = "pick up the block"
    successes = [metaworld_episode(rng, task, n, 32, 0.0, True) for n in (24, 22, 28)]
    original = successes[0]
    moving = metaworld_episode(rng, task, 60, 32, 0.0, False)
    episodes = [*successes[:2], _stalled(original, 6, 60), moving]
    return write_dataset(
        tmp_path_factory.mktemp("failures") / "ds", episodes + successes[2:], fps=80
    )


def test_a_failure_that_stalls_early_pays_for_the_sub_goals_it_never_reached(failures):
    """Progress is counted against the task's reference S_ref (here 2, from the successful
    demonstrations), not against the episode's own key frames: the stalled arm's pause is its own
    last key frame, but not a sub-goal of the task, so it pays w_progress (1 - 1/S_ref) on every
    frame of its stall, where the paper's own-S progress pays nothing; the failure that went
    through the gripper change pays nothing from there on. (This one bounded component alone
    cannot outweigh the image-distance and smoothness costs a stall saves; (e), tested below,
    does.)"""
    result = label_dataset(failures, quick())
    progress = result.summary["preset"]["progress"]
    assert progress["group_kind"] == "task"
    assert progress["per_group"]["0"] == {
        "s_ref": 2.0,
        "from": "successful episodes",
        "n_successful": 3,
    }
    t = result.table.to_pandas()
    cost = t.groupby("episode_index")["progress"]
    stalled, moving = cost.get_group(2).to_numpy(), cost.get_group(3).to_numpy()
    np.testing.assert_array_equal(stalled, -0.5)  # one of two sub-goals, on every frame
    assert (moving[31:] == 0.0).all()  # from the gripper change (frame 30) on: all of S_ref
    assert stalled.sum() < moving.sum() < 0
    # A successful episode's progress is 0 from its done frame (next.success, 3 frames early).
    assert (cost.get_group(0).to_numpy()[21:] == 0.0).all()
    # Against its own key frames (the paper's n(t)/S) the stall sits at progress 1 from its pause.
    paper = label_dataset(failures, quick(reward=PAPER)).table.to_pandas()
    assert (paper.groupby("episode_index")["progress"].get_group(2).to_numpy()[8:] == 1.0).all()
    # Both failures still rank below every success (the failure cost's bound).
    adv = _mean_advantage(result.table)
    assert max(adv[2], adv[3]) < min(adv[e] for e in (0, 1, 4))


def test_a_failed_episodes_last_segment_earns_no_similarity_credit(failures):
    """(e): the last frame of a failed episode is where the step limit hit, not a sub-goal; the
    frames of its last segment pay the full cost -1 on every similarity term. The stalled arm
    sat on that frame for most of its episode at almost no cost, so (e) charges it more than
    the failure that kept moving toward its sub-goals (whose last segment, from its gripper
    change at frame 30, paid distance costs already): the stall's lead over it shrinks. Here the
    mover's smoothness costs still keep it below the stall. Successful episodes are untouched."""
    new = label_dataset(failures, quick()).table.to_pandas()
    old_cfg = quick(reward=RewardConfig(failed_last_frame_goal=True))
    old = label_dataset(failures, old_cfg).table.to_pandas()
    last = new.groupby("episode_index")["segment"].transform("max") == new["segment"]
    failed = new["episode_index"].isin([2, 3])
    for c in presets.SIMILARITY:
        np.testing.assert_array_equal(new.loc[last & failed, c], -1.0)
        np.testing.assert_array_equal(new.loc[~(last & failed), c], old.loc[~(last & failed), c])
        assert (old.loc[last & failed, c] > -1.0).any()  # credit there with the goal kept
    assert (new["reward"] <= 0).all()
    adv_new, adv_old = (t.groupby("episode_index")["advantage"].mean() for t in (new, old))
    lead_new, lead_old = adv_new[2] - adv_new[3], adv_old[2] - adv_old[3]
    assert lead_old > 0 and lead_new < lead_old  # the stall's lead over the mover shrinks
    added = (new["reward"] - old["reward"]).groupby(new["episode_index"]).sum()
    assert added[2] < added[3] < 0  # (e) charges the stall more than the mover
    assert max(adv_new[2], adv_new[3]) < min(adv_new[e] for e in (0, 1, 4))


def test_without_a_success_record_no_episode_counts_as_failed(failures):
    """(e) needs to know an episode failed: with ``--success none`` (no outcome), nothing is
    floored; the similarity terms are those of failed_last_frame_goal=True."""
    none = label_dataset(failures, quick(success=None)).table.to_pandas()
    old_cfg = quick(success=None, reward=RewardConfig(failed_last_frame_goal=True))
    old = label_dataset(failures, old_cfg).table.to_pandas()
    for c in presets.SIMILARITY:
        np.testing.assert_array_equal(none[c], old[c])


def test_unreached_goal_marks_the_last_segment_of_failed_episodes_only():
    segment = np.array([1, 1, 2, 2, 2, 1, 1, 1, 1, 2, 3, 3])
    first = np.array([0, 5, 9])
    success = np.array([False, False, True])
    expected = []
    for e, start in enumerate(first):
        stop = first[e + 1] if e + 1 < len(first) else len(segment)
        seg = segment[start:stop]
        expected += [bool(not success[e] and s == seg.max()) for s in seg]
    assert presets.unreached_goal(segment, first, success).tolist() == expected


def test_reference_subgoals_is_the_low_median_of_the_successes():
    reached = np.array([2.0, 3.0, 4.0, 5.0, 9.0, 1.0, 2.0])
    most = np.array([2.0, 3.0, 4.0, 5.0, 9.0, 1.0, 3.0])
    groups = np.array([0, 0, 0, 0, 0, 1, 1])
    success = np.array([True, True, True, True, False, False, False])
    # Group 0: low median of 2, 3, 4, 5 (the failure's 9 does not count); group 1, no success:
    # the most any of its episodes reached.
    np.testing.assert_array_equal(
        presets.reference_subgoals(reached, most, groups, success), [3, 3, 3, 3, 3, 3, 3]
    )
    count = np.array([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_allclose(
        presets.progress_cost(count, np.full(4, 3.0), np.array([False, False, False, True])),
        [-2 / 3, -1 / 3, 0.0, 0.0],
    )
