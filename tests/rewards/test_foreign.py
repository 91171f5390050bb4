"""`arfm label` on robots it has no layout for (tests/foreign_robots.py): keys from meta/info.json,
the gripper threshold from the data, outcomes from a file, the floor, and the image size."""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from arfm.cli import main
from arfm.data.episodes import DatasetError, DatasetMeta, open_dataset
from arfm.data.labels import LABELS_FILE, SUMMARY_FILE
from arfm.rewards.components import COMPONENT_NAMES, shrink
from arfm.rewards.config import LabelConfig, RewardConfig, SegmentationConfig
from arfm.rewards.inputs import (
    _resolve_key,
    cameras,
    detect_layout,
    feature_names,
    generic_keys,
    named_gripper_dims,
    read_success_file,
)
from arfm.rewards.labeller import label_dataset
from arfm.rewards.segmentation import gripper_change_frames, gripper_midpoint, segment_episode
from tests.data.builders import Episode, metaworld_episode, write_dataset
from tests.foreign_robots import so100_like

pytestmark = pytest.mark.lerobot

QUIET = ["--workers", "1", "--progress", "false", "--plots", "false"]


def quick(**kwargs) -> LabelConfig:
    return LabelConfig(**{"workers": 1, "progress": False, "plots": False, **kwargs})


@pytest.fixture
def so100_copy(so100_dataset, tmp_path) -> Path:
    return Path(shutil.copytree(so100_dataset, tmp_path / "so100"))


@pytest.fixture
def aloha_copy(aloha_dataset, tmp_path) -> Path:
    return Path(shutil.copytree(aloha_dataset, tmp_path / "aloha"))


def _data(root: Path):
    """The dataset's frames straight from its parquet files (not through arfm's reader)."""
    return pq.read_table(root / "data", columns=["episode_index", "action"]).to_pandas()


def _hand_midpoint(values) -> float:
    """The midpoint of the 1st and 99th percentiles, by sorting and interpolating by hand."""
    v = np.sort(np.asarray(values, dtype=np.float64))

    def at(q):
        pos = q * (len(v) - 1)
        lo = int(np.floor(pos))
        return v[lo] + (pos - lo) * (v[min(lo + 1, len(v) - 1)] - v[lo])

    return (at(0.01) + at(0.99)) / 2


def _summary(root: Path) -> dict:
    return json.loads((root / SUMMARY_FILE).read_text())


def test_so100_gets_every_component_its_data_supports_with_no_key_flag(so100_copy, capsys):
    assert main(["label", "--dataset", str(so100_copy), *QUIET]) == 0
    captured = capsys.readouterr()
    out, err = captured.out, captured.err
    assert out.startswith("inputs, from keys found in meta/info.json\n")
    for role, key in (
        ("camera_main", "observation.images.front"),
        ("camera_wrist", "observation.images.wrist"),
        ("joints", "observation.state"),
        ("gripper", "action[5] 'gripper.pos'"),
    ):
        assert any(line.split()[:1] == [role] and key in line for line in out.splitlines()), role
    s = _summary(so100_copy)
    assert s["components"]["used"] == [c for c in COMPONENT_NAMES if c != "success"]
    assert list(s["components"]["missing"]) == ["success"]
    # The warning names the left-out component and the options that would add it.
    assert "1 of 13 reward components left out" in err
    assert "success:" in err and "--success all" in err and "--success_file" in err
    # A [0, 100] gripper finds its sub-goals: the threshold is its own midpoint (about 50),
    # not 0, which every frame of it is above.
    actions = np.stack(_data(so100_copy)["action"].to_numpy())
    assert s["inputs"]["gripper_dims"] == [5]
    assert s["inputs"]["gripper_threshold"] == pytest.approx(_hand_midpoint(actions[:, 5]))
    assert 40 < s["inputs"]["gripper_threshold"] < 60
    assert s["segments_per_episode"]["min"] >= 3  # close, open, the last frame
    recorded = pq.read_table(so100_copy / LABELS_FILE).schema.metadata[b"arfm"]
    assert json.loads(recorded)["inputs"]["camera_wrist"] == "observation.images.wrist"


def test_so100_with_a_success_file_gets_all_13(so100_copy, tmp_path, capsys):
    outcomes = tmp_path / "outcomes.json"
    outcomes.write_text(json.dumps({"failed": [1]}))
    argv = ["label", "--dataset", str(so100_copy), *QUIET, "--success_file", str(outcomes)]
    assert main(argv) == 0
    assert "left out" not in capsys.readouterr().err
    s = _summary(so100_copy)
    assert s["components"]["used"] == list(COMPONENT_NAMES) and s["inputs"]["success"] == "file"
    t = pq.read_table(so100_copy / LABELS_FILE).to_pandas()
    last = t.groupby("episode_index")["success"].last()
    # Done on its last frame (cost 0 there) unless failed: then never done, plus the failure cost.
    assert last[0] == last[2] == last[3] == 0.0 and last[1] < -1.0
    assert (t[t.episode_index == 1]["success"] <= -1.0).all()
    rates = {task: v["success_rate"] for task, v in s["returns"]["per_task"].items()}
    assert rates == {
        "pick up the cube and put it in the box": 1.0,
        "push the block to the left": 0.5,
    }


def test_aloha_gets_all_13_components_and_both_grippers(aloha_copy, capsys):
    assert main(["label", "--dataset", str(aloha_copy), *QUIET]) == 0
    captured = capsys.readouterr()
    assert "left out" not in captured.err
    s = _summary(aloha_copy)
    assert s["components"]["used"] == list(COMPONENT_NAMES)
    inputs = s["inputs"]
    assert inputs["camera_main"] == "observation.images.cam_high"
    assert inputs["camera_wrist"] == "observation.images.cam_left_wrist"
    assert inputs["success"] == "next.success" and inputs["joints"] == "observation.state"
    assert inputs["gripper_dims"] == [6, 13]
    assert inputs["gripper_names"] == ["left_gripper", "right_gripper"]
    actions = np.stack(_data(aloha_copy)["action"].to_numpy())
    assert inputs["gripper_thresholds"] == pytest.approx(
        [_hand_midpoint(actions[:, 6]), _hand_midpoint(actions[:, 13])]
    )
    assert "observation.images.cam_right_wrist" in captured.out  # reported as unused
    # Episode 2 fails (no next.success frame).
    rates = {v["task_index"]: v["success_rate"] for v in s["returns"]["per_task"].values()}
    assert rates == {0: 0.5, 1: 1.0}
    # Either gripper's changes are key frames (where a segment ends), the right arm's too.
    table = pq.read_table(aloha_copy / LABELS_FILE).to_pandas()
    rows = _data(aloha_copy)
    left, right = inputs["gripper_thresholds"]
    right_only = 0
    for e in range(4):
        a = np.stack(rows[rows.episode_index == e]["action"].to_numpy())
        segment = table[table.episode_index == e]["segment"].to_numpy()
        keys = set(np.flatnonzero(np.diff(segment)).tolist())
        changes = {
            arm: set(gripper_change_frames(a[:, dim], threshold, 3).tolist())
            for arm, dim, threshold in (("left", 6, left), ("right", 13, right))
        }
        assert changes["left"] and changes["right"]
        assert changes["left"] | changes["right"] <= keys
        right_only += len(changes["right"] - changes["left"])
    assert right_only > 0


def test_the_floor_stops_a_reward_that_sees_no_observation(tmp_path, so100_copy, capsys):
    bare = so100_like(tmp_path / "bare", n_episodes=2, length=12, cameras=False, state=False)
    assert main(["label", "--dataset", str(bare), *QUIET]) == 2
    err = capsys.readouterr().err
    assert "the reward would see no observation" in err and "--allow_missing true" in err
    assert not (bare / LABELS_FILE).exists()
    assert main(["label", "--dataset", str(bare), *QUIET, "--allow_missing", "true"]) == 0
    assert _summary(bare)["components"]["used"] == ["progress", "action_vel", "action_acc"]

    # Where the data has cameras and joints, the message names the options that add them.
    off = ["--camera_main", "none", "--camera_wrist", "none", "--joints", "none"]
    assert main(["label", "--dataset", str(so100_copy), *QUIET, *off]) == 2
    err = capsys.readouterr().err
    assert "--camera_main KEY, a camera of the dataset: observation.images.front" in err
    assert "--joints KEY, a [D] vector of the dataset: observation.state" in err
    assert not (so100_copy / LABELS_FILE).exists()


def test_success_files_by_hand_and_their_errors(so100_copy, tmp_path, capsys):
    meta = open_dataset(so100_copy)  # episodes 0..3
    path = tmp_path / "o.json"

    def read(data):
        path.write_text(json.dumps(data))
        return read_success_file(path, meta)

    assert read({"failed": [3, 1]}) == {0: True, 1: False, 2: True, 3: False}
    assert read({"successful": [2]}) == {0: False, 1: False, 2: True, 3: False}
    assert read({"successful": [0, 2], "failed": [1, 3]}) == {0: True, 1: False, 2: True, 3: False}
    with pytest.raises(DatasetError, match=r"episode\(s\) \[7, 9\] not in the dataset"):
        read({"failed": [1, 9, 7]})
    with pytest.raises(DatasetError, match=r"in both: \[1\]; in neither: \[3\]"):
        read({"successful": [0, 1, 2], "failed": [1]})
    for bad in ({"fail": [1]}, {"failed": "1"}, {"failed": [True]}, [1, 2]):
        with pytest.raises(DatasetError, match="expected a JSON object"):
            read(bad)
    with pytest.raises(DatasetError, match="no such file"):
        read_success_file(tmp_path / "missing.json", meta)
    with pytest.raises(ValueError, match="not both"):
        LabelConfig(success="all", success_file=str(path))

    path.write_text(json.dumps({"failed": [1, 9, 7]}))
    argv = ["label", "--dataset", str(so100_copy), *QUIET, "--success_file", str(path)]
    assert main(argv) == 2
    assert "episode(s) [7, 9] not in the dataset" in capsys.readouterr().err
    assert not (so100_copy / LABELS_FILE).exists()


def test_gripper_threshold_auto_is_the_midpoint_of_the_1st_and_99th_percentiles():
    # 101 values: the 1st percentile is the 2nd smallest, the 99th the 2nd largest (an outlier
    # at each end is ignored): (0 + 100) / 2.
    command = np.r_[-500.0, np.zeros(49), np.full(50, 100.0), 1000.0]
    assert gripper_midpoint(command) == 50.0
    assert gripper_midpoint(np.r_[np.full(60, -1.0), np.ones(60)]) == 0.0
    assert gripper_midpoint(np.array([np.nan, 2.0, 4.0])) == pytest.approx(3.0)
    # Threshold 0 finds nothing on a [0, 100] gripper; auto finds both changes.
    actions = np.zeros((30, 6))
    actions[:, 5] = np.where((np.arange(30) >= 10) & (np.arange(30) < 20), 10.0, 90.0)
    fixed = segment_episode(actions, None, 30.0, SegmentationConfig(gripper_threshold=0.0))
    auto = segment_episode(actions, None, 30.0, SegmentationConfig())
    np.testing.assert_array_equal(fixed.key_frames, [29])
    np.testing.assert_array_equal(auto.key_frames, [10, 20, 29])


def test_known_layouts_keep_their_gripper_convention(tmp_path):
    # A Meta-World dataset whose gripper is held closed, with noise: its midpoint is not 0,
    # but the layout's convention (closed above 0) is what auto uses.
    rng = np.random.default_rng(3)
    episodes = []
    for _ in range(2):
        ep = metaworld_episode(rng, "task", 10, 16, 0.0, True)
        ep.frames["action"][:, 3] = np.clip(1.0 - rng.uniform(0.0, 1.5, 10), -1, 1)
        episodes.append(ep)
    root = write_dataset(tmp_path / "mw", episodes, fps=80)
    assert gripper_midpoint(np.concatenate([e.frames["action"][:, 3] for e in episodes])) != 0
    s = label_dataset(root, quick()).summary
    assert s["inputs"]["layout"] == "metaworld" and s["inputs"]["gripper_thresholds"] == [0.0]
    assert s["inputs"]["gripper_dims"] == [3]


def test_label_warns_of_one_episode_groups_and_a_success_column_never_true(tmp_path, capsys):
    rng = np.random.default_rng(5)
    tasks = ["reach", "reach", "reach", "push"]
    episodes = [metaworld_episode(rng, t, 12, 16, 0.0, False) for t in tasks]
    root = write_dataset(tmp_path / "mw", episodes, fps=80)
    assert main(["label", "--dataset.root", str(root), *QUIET]) == 0
    err = capsys.readouterr().err
    summary = json.loads((root / SUMMARY_FILE).read_text())
    alone, never = summary["warnings"]
    assert "1 of 2 advantage groups (--group task) hold one episode ('push')" in alone
    assert "no episode succeeds by the column next.success" in never and "--success all" in never
    assert f"arfm label: warning: {alone}" in err
    # The advantages of the lone episode measure time alone: they rise through the episode.
    table = pq.read_table(root / LABELS_FILE).to_pandas()
    push = table[table.episode_index == 3].sort_values("frame_index")
    assert np.all(np.diff(push.advantage.to_numpy()) > 0)
    # Compared across tasks, or with the outcomes given, neither holds.
    args = ["--group", "all", "--success", "all"]
    assert main(["label", "--dataset.root", str(root), *args, *QUIET]) == 0
    assert json.loads((root / SUMMARY_FILE).read_text())["warnings"] == []
    err = capsys.readouterr().err
    assert "advantage groups" not in err and "no episode succeeds" not in err


def _meta(features: dict) -> DatasetMeta:
    return DatasetMeta(Path("."), 30.0, features, 0, (), {})


def _camera(size=32):
    return {"dtype": "image", "shape": (size, size, 3), "names": ["height", "width", "channels"]}


def test_camera_and_joint_detection_rules():
    keys = generic_keys(
        _meta(
            {
                "observation.images.side": _camera(),
                "observation.images.overhead": _camera(),
                "observation.images.hand_cam": _camera(),
                "observation.images.gripper": _camera(),
                "observation.joints": {"dtype": "float32", "shape": (7,), "names": None},
                "observation.state": {"dtype": "float32", "shape": (8,), "names": None},
            }
        )
    )
    # The wrist camera: the first named like one; the main: the first other named like a view
    # (overhead), before the first other camera (side).
    assert keys["camera_wrist"][0] == "observation.images.hand_cam"
    assert keys["camera_main"][0] == "observation.images.overhead"
    assert keys["joints"][0] == "observation.joints"
    only_wrist = generic_keys(
        _meta(
            {
                "observation.images.wrist": _camera(),
                "observation.state": {"dtype": "float64", "shape": (6,), "names": None},
                "observation.image_state": {"dtype": "float32", "shape": (2, 3), "names": None},
            }
        )
    )
    assert only_wrist["camera_main"][0] is None and "wrist" in only_wrist["camera_main"][1]
    assert only_wrist["joints"][0] == "observation.state"
    # A view word counts at the start of a word of the name: laptop and desktop hold "top" but
    # are no top view, so the main camera is the top_down one after them.
    words = generic_keys(
        _meta({f"observation.images.{n}": _camera() for n in ("laptop", "desktop", "top_down")})
    )
    assert words["camera_main"][0] == "observation.images.top_down"
    assert "starting 'top'" in words["camera_main"][1]
    for name in ("cameraFront", "leftImage", "RGBTop", "agentView"):  # a capital starts a word
        cams = _meta({f"observation.images.{n}": _camera() for n in ("laptop", name)})
        assert generic_keys(cams)["camera_main"][0] == f"observation.images.{name}"
    # A camera the user gave to one role is not picked for the other.
    taken = generic_keys(
        _meta({k: _camera() for k in ("observation.images.wrist", "observation.images.gripper")}),
        taken=["observation.images.wrist"],
    )
    assert taken["camera_wrist"][0] == "observation.images.gripper"
    nothing = generic_keys(_meta({"observation.state": {"dtype": "string", "shape": (1,)}}))
    assert nothing["camera_main"][0] is nothing["camera_wrist"][0] is nothing["joints"][0] is None
    # A state-only Meta-World collection keeps its layout (and its gripper convention).
    vector = {"dtype": "float32", "shape": (7,), "names": None}
    state_only = {k: vector for k in ("observation.joints", "observation.environment_state")}
    assert detect_layout(_meta(state_only)).name == "metaworld"
    assert detect_layout(_meta({"observation.joints": vector})).name == "generic"


def test_a_layout_is_recognised_only_when_every_camera_is_its_own():
    libero = {k: _camera() for k in ("observation.images.image", "observation.images.image2")}
    assert detect_layout(_meta(libero)).name == "libero"
    assert detect_layout(_meta({"observation.images.image": _camera()})).name == "libero"
    # A converted set whose front view is named image, beside a wrist camera LIBERO lacks: the
    # generic rules, which find its wrist camera (LIBERO's keys would have dropped it).
    converted = {k: _camera() for k in ("observation.images.image", "observation.images.wrist")}
    meta = _meta({**converted, "observation.state": {"dtype": "float32", "shape": (6,)}})
    assert detect_layout(meta).name == "generic"
    keys = generic_keys(meta)
    assert keys["camera_wrist"][0] == "observation.images.wrist"
    assert keys["camera_main"][0] == "observation.images.image"
    metaworld = {
        k: _camera() for k in ("observation.images.corner", "observation.images.gripperPOV")
    }
    assert detect_layout(_meta(metaworld)).name == "metaworld"
    extra = {**metaworld, "observation.images.top": _camera()}
    assert detect_layout(_meta(extra)).name == "generic"


def test_depth_maps_are_not_cameras():
    depth = {**_camera(), "dtype": "video", "info": {"is_depth_map": True}}
    legacy = {**_camera(), "dtype": "video", "video_info": {"video.is_depth_map": True}}
    meta = _meta(
        {
            "observation.images.wrist_depth": depth,
            "observation.images.top_depth": legacy,
            "observation.images.wrist": _camera(),
            "observation.images.front": _camera(),
        }
    )
    assert cameras(meta) == ["observation.images.wrist", "observation.images.front"]
    keys = generic_keys(meta)
    assert keys["camera_wrist"][0] == "observation.images.wrist"
    assert keys["camera_main"][0] == "observation.images.front"
    with pytest.raises(DatasetError, match="depth map"):
        _resolve_key(meta, "camera_wrist", "observation.images.wrist_depth", (None, ""), True)


def test_action_names_in_lerobots_spellings_pick_the_gripper():
    names = ["x", "y", "gripper"]
    for spelled in (names, [names], {"motors": names}):
        spec = {"dtype": "float32", "shape": (3,), "names": spelled}
        assert feature_names(spec) == names
        assert named_gripper_dims(spec)[0] == (2,)
    assert feature_names({"shape": (3,), "names": ["a", "b"]}) is None  # not one name per dim
    assert feature_names({"shape": (3,), "names": None}) is None
    unnamed = named_gripper_dims({"shape": (7,), "names": None})
    assert unnamed[0] == (6,) and "does not name" in unnamed[1]
    pose = {"shape": (4,), "names": ["gripper_x", "gripper_y", "gripper_z", "open"]}
    assert named_gripper_dims(pose)[0] == (3,)  # three "gripper" names are a pose, not grippers
    bimanual = {"shape": (4,), "names": ["l", "left_gripper", "r", "Right_Gripper"]}
    assert named_gripper_dims(bimanual)[0] == (1, 3)


def test_shrink_resizes_only_what_is_larger_keeping_the_aspect_ratio():
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (3, 48, 64, 3), dtype=np.uint8)
    assert shrink(frames, 64) is frames and shrink(frames, 100) is frames
    assert (
        shrink(frames, 0) is frames and shrink(frames, None) is frames and shrink(None, 8) is None
    )
    small = shrink(frames, 32)
    assert small.shape == (3, 24, 32, 3) and small.dtype == np.uint8
    # Area interpolation by an integer factor is the mean of each 2x2 block.
    blocks = frames.reshape(3, 24, 2, 32, 2, 3).mean(axis=(2, 4))
    assert np.abs(small.astype(float) - blocks).max() <= 0.5 + 1e-9
    # The embedded benchmark's 32- and 64-px cameras are compared as they are by default.
    assert RewardConfig().image_size >= 64


def _pair_of_datasets(tmp_path, side, size):
    """Two datasets alike but for their cameras: ``side`` px, and the same shrunk to ``size``
    by OpenCV directly."""
    rng = np.random.default_rng(4)
    big, small = [], []
    for e in range(2):
        ep = metaworld_episode(rng, f"task {e}", 10, side, 0.0, True)
        big.append(ep)
        frames = dict(ep.frames)
        for cam in ("observation.images.corner", "observation.images.gripperPOV"):
            frames[cam] = np.stack(
                [cv2.resize(f, (size, size), interpolation=cv2.INTER_AREA) for f in frames[cam]]
            )
        small.append(Episode(ep.task, frames))
    return write_dataset(tmp_path / "big", big, fps=80), write_dataset(
        tmp_path / "small", small, fps=80
    )


def test_image_size_compares_frames_as_if_they_were_recorded_shrunk(tmp_path):
    # Equal labels also say the frames were shrunk: 256-px frames give other similarities.
    big, small = _pair_of_datasets(tmp_path, 256, 64)
    seg = SegmentationConfig(pause_min_s=0.04)
    paper = RewardConfig(preset="paper", image_size=64)
    a = label_dataset(big, quick(reward=paper, segmentation=seg))
    b = label_dataset(
        small, quick(reward=RewardConfig(preset="paper", image_size=0), segmentation=seg)
    )
    ta, tb = a.table.to_pandas(), b.table.to_pandas()
    for name in COMPONENT_NAMES:
        np.testing.assert_array_equal(ta[name], tb[name], err_msg=name)
    assert a.summary["images"]["cameras"]["observation.images.corner"] == {
        "native": [256, 256],
        "compared": [64, 64],
    }
