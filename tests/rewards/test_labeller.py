import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from arfm.data.episodes import DatasetError, open_dataset
from arfm.data.labels import LABELS_FILE, SUMMARY_FILE, LabelTable
from arfm.rewards.components import COMPONENT_NAMES, WEIGHTS
from arfm.rewards.config import LabelConfig, RewardConfig, SegmentationConfig
from arfm.rewards.episode import EpisodeInputs, label_episode
from arfm.rewards.labeller import label_dataset
from tests.data.builders import Episode, metaworld_episode, metaworld_like, write_dataset

pytestmark = pytest.mark.lerobot

# The synthetic arm rests for 4 frames (0.05 s at 80 fps): make that a sub-goal.
SEG = SegmentationConfig(pause_min_s=0.04)


PAPER = RewardConfig(preset="paper")


def quick(**kwargs) -> LabelConfig:
    return LabelConfig(
        **{"workers": 1, "progress": False, "plots": False, "segmentation": SEG, **kwargs}
    )


def rtg_loop(rewards, episodes, gamma, per_step):
    out = np.zeros(len(rewards))
    for ep in np.unique(episodes):
        rows = np.flatnonzero(episodes == ep)
        acc = 0.0
        for k, t in enumerate(rows[::-1]):
            acc = rewards[t] + gamma * acc
            out[t] = acc / (k + 1) if per_step else acc
    return out


def loo_loop(g, groups, standardize):
    out = np.zeros(len(g))
    for i in range(len(g)):
        members = g[groups == groups[i]]
        k = len(members)
        adv = k / (k - 1) * (g[i] - members.mean()) if k > 1 else 0.0
        if standardize:
            sd = members.std()
            adv = adv / sd if sd > 1e-12 * max(1.0, np.abs(g).max()) else 0.0
        out[i] = adv
    return out


def test_metaworld_layout_end_to_end(metaworld_copy):
    result = label_dataset(metaworld_copy, quick(plots=True))
    table = result.table
    assert table.column_names == [
        "index", "episode_index", "frame_index", "task_index", "segment",
        *COMPONENT_NAMES, "reward", "rtg", "advantage",
    ]  # fmt: skip
    assert table.num_rows == 120
    np.testing.assert_array_equal(table.column("index").to_numpy(), np.arange(120))
    s = result.summary
    assert s["inputs"]["layout"] == "metaworld" and s["components"]["missing"] == {}
    assert s["inputs"]["success"] == "collection" and s["inputs"]["gripper_dim"] == 3
    # The clean episodes (0 and 3) rest at frames 6..9 and close the gripper at 10.
    segments = table.to_pandas().groupby("episode_index")["segment"].max()
    assert segments[0] == segments[3] == 3 and s["segments_per_episode"]["max"] == 3
    for name in (
        "labels",
        "summary",
        "plot_components",
        "plot_returns_per_task",
        "plot_returns_per_profile",
        "plot_ranking",
    ):
        assert result.paths[name].is_file(), name
    assert result.paths["plot_components"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    on_disk = json.loads((metaworld_copy / SUMMARY_FILE).read_text())
    assert on_disk["components"]["used"] == list(COMPONENT_NAMES)
    assert on_disk["config"]["segmentation"]["pause_min_s"] == 0.04
    assert pq.read_table(metaworld_copy / LABELS_FILE).equals(table)


def test_components_equal_those_of_lerobots_own_reader(metaworld_copy):
    """Episode 4 through LeRobotDataset.__getitem__ and label_episode gives the table's values."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    table = label_dataset(metaworld_copy, quick(reward=PAPER)).table.to_pandas()
    ds = LeRobotDataset("arfm/metaworld_like", root=metaworld_copy)
    ep = open_dataset(metaworld_copy).episode(4)
    items = [ds[i] for i in range(ep.from_index, ep.to_index)]

    def images(key):
        return np.stack([(it[key] * 255).round().byte().permute(1, 2, 0).numpy() for it in items])

    inputs = EpisodeInputs(
        actions=np.stack([it["action"].numpy() for it in items]),
        joints=np.stack([it["observation.joints"].numpy() for it in items]),
        camera_main=images("observation.images.corner"),
        camera_wrist=images("observation.images.gripperPOV"),
        success=True,  # profile 1 of the builder succeeds
    )
    expected, seg = label_episode(inputs, 80.0, reward=PAPER, segmentation=SEG)
    rows = table[table.episode_index == 4]
    for name in COMPONENT_NAMES:
        np.testing.assert_array_equal(rows[name].to_numpy(), expected[name], err_msg=name)
    np.testing.assert_array_equal(rows["segment"].to_numpy(), seg.segment)


@pytest.mark.parametrize(
    ("gamma", "norm", "group", "standardize"),
    [(1.0, "none", "task", True), (0.9, "per_step", "all", False), (1.0, "none", "suite", True)],
)
def test_rewards_returns_and_advantages_match_loop_references(
    metaworld_copy, gamma, norm, group, standardize
):
    cfg = quick(gamma=gamma, rtg_normalization=norm, group=group, standardize=standardize)
    t = label_dataset(metaworld_copy, cfg).table.to_pandas()
    weighted = sum(WEIGHTS[c] * t[c].to_numpy() for c in COMPONENT_NAMES)
    assert np.array_equal(t["reward"].to_numpy(), weighted)
    ep = t["episode_index"].to_numpy()
    rtg = rtg_loop(t["reward"].to_numpy(), ep, gamma, norm == "per_step")
    np.testing.assert_allclose(t["rtg"].to_numpy(), rtg, rtol=1e-10, atol=1e-9)
    groups = {
        "task": t["task_index"].to_numpy(),
        "all": np.zeros(len(t)),
        "suite": np.zeros(len(t)),
    }[group]
    np.testing.assert_allclose(
        t["advantage"].to_numpy(), loo_loop(rtg, groups, standardize), rtol=1e-8, atol=1e-10
    )


def test_parallel_and_repeated_runs_are_identical(metaworld_copy):
    first = label_dataset(metaworld_copy, quick()).table
    again = label_dataset(metaworld_copy, quick()).table
    parallel = label_dataset(metaworld_copy, quick(workers=2)).table
    assert first.equals(again) and first.equals(parallel)


def test_returns_rank_the_corruption_profiles(metaworld_copy):
    s = label_dataset(metaworld_copy, quick()).summary
    ranking = s["ranking"]
    assert ranking["n_tasks"]["rho_rank"] == 2 and ranking["mean"]["rho_rank"] == pytest.approx(
        -1.0
    )
    # The noisiest profile fails: the failure cost puts it below the others.
    assert ranking["mean"]["auc_success"] == 1.0
    # The builder's next.reward is noise: the environment's return does not rank the profiles.
    assert s["ranking_env_return"]["n_tasks"]["rho_rank"] == 2
    assert list(s["profiles"]["open the drawer"]) == ["clean", "noisy", "very_noisy"]


def test_libero_layout_end_to_end(libero_copy):
    result = label_dataset(libero_copy, quick())
    s = result.summary
    assert s["inputs"]["layout"] == "libero"
    assert s["inputs"]["camera_main"] == "observation.images.image"
    assert s["inputs"]["camera_wrist"] == "observation.images.image2"
    assert s["inputs"]["joints"] == "observation.state" and s["inputs"]["gripper_dim"] == 6
    assert list(s["components"]["missing"]) == ["success"]  # demonstrations only: no record
    assert "success" not in result.table.column_names
    assert "profiles" not in s and s["ranking"]["mean"]["rho_rank"] is None
    labels = LabelTable.load(libero_copy)
    assert len(labels) == 48

    result = label_dataset(libero_copy, quick(reward=PAPER))
    with_success = label_dataset(libero_copy, quick(success="all", reward=PAPER)).table
    np.testing.assert_array_equal(with_success.column("success").to_numpy(), 1.0)
    diff = with_success.column("reward").to_numpy() - result.table.column("reward").to_numpy()
    np.testing.assert_allclose(diff, WEIGHTS["success"], rtol=1e-9)


def test_a_missing_input_is_left_out_and_reported_not_redistributed(metaworld_copy):
    full = label_dataset(metaworld_copy, quick()).table.to_pandas()
    result = label_dataset(metaworld_copy, quick(camera_wrist=None, joints=None))
    t = result.table.to_pandas()
    left_out = {
        "img_mse_wrist",
        "img_ssim_wrist",
        "img_orb_wrist",
        "joint_mse",
        "joint_vel",
        "joint_acc",
    }
    assert set(result.summary["components"]["missing"]) == left_out
    assert (
        "disabled by --camera_wrist none"
        in result.summary["components"]["missing"]["img_orb_wrist"]
    )
    assert not left_out & set(t.columns)
    kept = [c for c in COMPONENT_NAMES if c not in left_out]
    assert result.summary["components"]["weight_used"] == pytest.approx(
        sum(WEIGHTS[c] for c in kept)
    )
    np.testing.assert_array_equal(t["reward"], sum(WEIGHTS[c] * t[c].to_numpy() for c in kept))
    # Without joints, pauses cannot cut the episode: only the gripper change and the last frame.
    assert t["segment"].max() == 2 and full["segment"].max() == 3


def _assert_nothing_written(root):
    assert not (root / LABELS_FILE).exists() and not (root / SUMMARY_FILE).exists()
    assert not [p for p in root.iterdir() if p.name.endswith(".tmp")]


def _dataset_with(tmp_path, mutate, lengths=(8, 8, 8), drop=()):
    rng = np.random.default_rng(5)
    episodes = []
    for e, n in enumerate(lengths):
        ep = metaworld_episode(rng, "task", n, 16, 0.0, True)
        for key in drop:
            del ep.frames[key]
        mutate(e, ep)
        episodes.append(Episode(ep.task, ep.frames))
    return write_dataset(tmp_path / "ds", episodes, fps=80)


def _set(key, episode, frame, value):
    def mutate(e, ep):
        if e == episode:
            ep.frames[key][frame, 0] = value

    return mutate


# LeRobot's statistics of the deliberately broken columns warn while the dataset is written.
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize(
    ("key", "value"),
    [("action", np.nan), ("observation.state", np.inf), ("observation.joints", -np.inf)],
)
def test_non_finite_inputs_stop_the_run_naming_episode_and_key(tmp_path, key, value):
    root = _dataset_with(tmp_path, _set(key, 1, 3, value))
    with pytest.raises(DatasetError, match=rf"episode 1, key '{key}': NaN or inf at frame 3"):
        label_dataset(root, quick())
    _assert_nothing_written(root)


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_non_finite_inputs_stop_parallel_runs_too(tmp_path):
    root = _dataset_with(tmp_path, _set("action", 2, 0, np.nan))
    with pytest.raises(DatasetError, match="episode 2, key 'action'"):
        label_dataset(root, quick(workers=2))
    _assert_nothing_written(root)


def test_short_episodes_missing_actions_and_unknown_keys_are_refused(tmp_path):
    short = _dataset_with(tmp_path / "a", lambda e, ep: None, lengths=(8, 2, 8))
    with pytest.raises(DatasetError, match="episode 1: 2 frame"):
        label_dataset(short, quick())
    _assert_nothing_written(short)

    no_action = _dataset_with(tmp_path / "b", lambda e, ep: None, drop=("action",))
    with pytest.raises(DatasetError, match="no 'action' column"):
        label_dataset(no_action, quick())
    _assert_nothing_written(no_action)

    ok = _dataset_with(tmp_path / "c", lambda e, ep: None)
    with pytest.raises(
        DatasetError, match=r"--camera_main: unknown key 'observation\.images\.top'"
    ):
        label_dataset(ok, quick(camera_main="observation.images.top"))
    with pytest.raises(
        DatasetError, match=r"--joints: key 'observation\.images\.corner' is not a vector"
    ):
        label_dataset(ok, quick(joints="observation.images.corner"))
    with pytest.raises(DatasetError, match="--success: unknown key"):
        label_dataset(ok, quick(success="next.win"))
    with pytest.raises(
        DatasetError, match=r"--success observation\.joints is float32 \[\d+\], not"
    ):
        label_dataset(ok, quick(success="observation.joints"))
    _assert_nothing_written(ok)


def test_a_failed_run_keeps_earlier_labels_intact(metaworld_copy):
    label_dataset(metaworld_copy, quick())
    before = (metaworld_copy / LABELS_FILE).read_bytes()
    with pytest.raises(DatasetError):
        label_dataset(metaworld_copy, quick(camera_main="observation.images.top"))
    assert (metaworld_copy / LABELS_FILE).read_bytes() == before


def test_group_suite_needs_suites(tmp_path):
    root = metaworld_like(tmp_path / "ds", length=8, size=16, suite=None)
    with pytest.raises(DatasetError, match="--group suite needs its suite"):
        label_dataset(root, quick(group="suite"))
    _assert_nothing_written(root)


def test_success_falls_back_to_the_next_success_column(tmp_path):
    root = metaworld_like(tmp_path / "ds", length=8, size=16, collection=False)
    s = label_dataset(root, quick()).summary
    assert s["inputs"]["success"] == "next.success"
    # Profiles come from the corruption_profile column; without the collection no quality rank.
    assert s["ranking"]["mean"]["rho_rank"] is None
    assert set(s["profiles"]["open the drawer"]) == {"profile 0", "profile 1", "profile 2"}
    rates = {t: v["success_rate"] for t, v in s["returns"]["per_task"].items()}
    assert rates == {
        "open the drawer": pytest.approx(2 / 3),
        "push the puck to the goal": pytest.approx(2 / 3),
    }


def test_label_config_is_validated():
    for bad in (
        {"gamma": 1.5},
        {"group": "scene"},
        {"workers": 0},
        {"rtg_normalization": "sum"},
        {"joints": ""},
    ):
        with pytest.raises(ValueError):
            LabelConfig(**bad)


@pytest.mark.slow
def test_video_datasets_are_decoded_through_lerobot(tmp_path):
    from tests.data.builders import libero_like

    images = libero_like(tmp_path / "img", n_episodes=2, length=10)
    videos = libero_like(tmp_path / "vid", n_episodes=2, length=10, use_videos=True)
    a = label_dataset(images, quick(reward=PAPER)).table.to_pandas()
    b = label_dataset(videos, quick(reward=PAPER)).table.to_pandas()
    assert open_dataset(videos).video_keys == (
        "observation.images.image",
        "observation.images.image2",
    )
    np.testing.assert_array_equal(a["joint_vel"], b["joint_vel"])
    # Lossy video frames: similar, not identical, image rewards.
    np.testing.assert_allclose(a["img_mse_main"], b["img_mse_main"], atol=0.05)


def test_labels_beyond_float32_stop_the_run_before_anything_is_written(tmp_path):
    """An action of 1e30 is finite; its squared difference, in the paper's literal reward, is
    finite in float64 and infinite in the float32 that training reads."""
    from dataclasses import replace

    root = _dataset_with(tmp_path, _set("action", 1, 4, 1e30))
    cfg = quick()
    cfg = replace(cfg, reward=replace(cfg.reward, preset="paper"))
    with pytest.raises(DatasetError, match=r"column reward is not finite in float32 in episode 1"):
        label_dataset(root, cfg)
    _assert_nothing_written(root)


def test_an_unwritable_plots_folder_is_refused_before_labelling(tmp_path):
    from arfm.io import OutputNotWritable

    root = _dataset_with(tmp_path, lambda e, ep: None)
    (root / "arfm_plots").write_text("a file where the plots folder goes")
    with pytest.raises(OutputNotWritable, match="label plots"):
        label_dataset(root, quick(plots=True))
    _assert_nothing_written(root)
    label_dataset(root, quick(plots=False))  # without plots it labels
