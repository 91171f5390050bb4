"""``arfm collect``: the LeRobotDataset it writes, its metadata, and its refusals."""

import json

import numpy as np
import pytest

from arfm.cli import main
from arfm.data.episodes import COLLECTION_FILE
from arfm.envs.collect import (
    CollectConfig,
    EpisodePlayer,
    collect,
    plan_episodes,
)
from arfm.envs.observation import CORNER_KEY, ENV_STATE_KEY, GRIPPER_KEY, JOINTS_KEY, STATE_KEY
from arfm.envs.profiles import CORRUPTION_PROFILES, PROFILE_INDEX
from arfm.envs.suites import INSTRUCTIONS

pytestmark = [pytest.mark.sim, pytest.mark.lerobot]

PROFILES = ("clean", "noise_1.0", "stall")
HORIZON = 8


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    """tiny: 3 episodes per task (clean, noise 1.0, stall), 32 px, 2 worker processes."""
    config = CollectConfig(
        suite="tiny",
        out=str(tmp_path_factory.mktemp("collect") / "tiny"),
        episodes_per_task=3,
        profiles=PROFILES,
        image_size=32,
        workers=2,
        max_steps=60,
        progress=False,
    )
    out = collect(config)
    return config, out


@pytest.fixture(scope="module")
def replayed(collected):
    """The same episodes played again in this process: what the dataset must contain."""
    config, _ = collected
    player = EpisodePlayer()
    try:
        return [player(job) for job in plan_episodes(config)]
    finally:
        player.close()


def _open(out, **kwargs):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("arfm/metaworld-tiny", root=out, video_backend="pyav", **kwargs)


@pytest.mark.slow
def test_features_follow_the_contract(collected):
    _, out = collected
    assert sorted(p.name for p in out.iterdir()) == ["data", "meta"]  # no staging leftovers
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 80
    features = info["features"]
    expected = {
        CORNER_KEY: ("image", [32, 32, 3]),
        GRIPPER_KEY: ("image", [32, 32, 3]),
        STATE_KEY: ("float32", [4]),
        JOINTS_KEY: ("float32", [7]),
        ENV_STATE_KEY: ("float32", [39]),
        "action": ("float32", [4]),
        "next.reward": ("float32", [1]),
        "next.done": ("bool", [1]),
        "next.success": ("bool", [1]),
        "corruption_profile": ("int64", [1]),
    }
    for key, (dtype, shape) in expected.items():
        assert (features[key]["dtype"], list(features[key]["shape"])) == (dtype, shape), key


@pytest.mark.slow
def test_round_trip_with_action_chunks_equals_the_simulation(collected, replayed):
    _, out = collected
    fps = 80
    ds = _open(out, delta_timestamps={"action": [k / fps for k in range(HORIZON)]})
    assert ds.num_episodes == len(replayed) == 6
    assert ds.num_frames == sum(len(r["arrays"]["action"]) for r in replayed)
    tasks = ds.meta.tasks
    start = 0
    for record in replayed:
        arrays = record["arrays"]
        length = len(arrays["action"])
        for t in (0, length - 3, length - 1):
            item = ds[start + t]
            assert item["task"] == INSTRUCTIONS[record["job"].task]
            assert int(item["task_index"]) == int(tasks.loc[item["task"]].task_index)
            assert int(item["episode_index"]) == record["job"].episode_index
            valid = min(HORIZON, length - t)
            chunk = item["action"].numpy()
            assert np.array_equal(chunk[:valid], arrays["action"][t : t + valid])
            pad = item["action_is_pad"].numpy()
            assert not pad[:valid].any() and pad[valid:].all()
            for key in (CORNER_KEY, GRIPPER_KEY):
                image = (item[key].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8)
                assert np.array_equal(image, arrays[key][t]), key
            for key in (STATE_KEY, JOINTS_KEY, ENV_STATE_KEY):
                assert np.array_equal(item[key].numpy(), arrays[key][t]), key
            assert float(item["next.reward"]) == arrays["next.reward"][t]
            assert bool(item["next.done"]) == (t == length - 1)
            assert bool(item["next.success"]) == bool(arrays["next.success"][t])
            assert int(item["corruption_profile"]) == record["job"].profile_index
        start += length


@pytest.mark.slow
def test_profiles_mix_within_each_task_and_failures_are_kept(collected, replayed):
    _, out = collected
    meta = json.loads((out / COLLECTION_FILE).read_text())
    by_task = {}
    for ep in meta["episodes"]:
        by_task.setdefault(ep["task"], []).append(ep)
    for task, episodes in by_task.items():
        assert {e["profile"] for e in episodes} == set(PROFILES), task
        outcome = {e["profile"]: e["success"] for e in episodes}
        assert outcome["clean"] and not outcome["stall"], task
    for ep, record in zip(meta["episodes"], replayed, strict=True):
        assert ep["length"] == len(record["arrays"]["action"])
        assert ep["success"] == bool(record["arrays"]["next.success"][-1])
        assert ep["profile"] == CORRUPTION_PROFILES[ep["profile_index"]].name


@pytest.mark.slow
def test_collection_metadata(collected):
    _, out = collected
    meta = json.loads((out / COLLECTION_FILE).read_text())
    assert meta["suite"] == "tiny" and meta["fps"] == 80 and meta["image_size"] == 32
    assert meta["tasks"] == [
        {"task_index": 0, "name": "reach-v3", "instruction": INSTRUCTIONS["reach-v3"]},
        {
            "task_index": 1,
            "name": "coffee-button-v3",
            "instruction": INSTRUCTIONS["coffee-button-v3"],
        },
    ]
    profiles = meta["corruption_profiles"]
    assert [p["index"] for p in profiles] == list(range(len(CORRUPTION_PROFILES)))
    assert profiles[0]["quality_rank"] == 0 and "parameters" in profiles[0]
    assert meta["profiles_cycled"] == list(PROFILES)
    assert meta["seeds"]["seed"] == 0
    states = [e["state_seed"] for e in meta["episodes"]]
    assert states == [0, 2, 4, 0, 2, 4]  # even: collection states, per task episode
    # Round-robin, offset by the task id: reach-v3 is task 40 (40 % 3 = 1), coffee-button 8 (2).
    names = [e["profile"] for e in meta["episodes"]]
    assert names == ["noise_1.0", "stall", "clean", "stall", "clean", "noise_1.0"]
    assert meta["total_frames"] == sum(e["length"] for e in meta["episodes"])
    assert PROFILE_INDEX["stall"] in {e["profile_index"] for e in meta["episodes"]}


def _small(out, **overrides):
    settings = {
        "suite": "tiny",
        "out": str(out),
        "episodes_per_task": 1,
        "tasks": ("coffee-button-v3",),
        "image_size": 16,
        "workers": 1,
        "max_steps": 4,
        "progress": False,
    }
    return CollectConfig(**{**settings, **overrides})


@pytest.mark.slow
def test_a_non_empty_destination_is_refused_unless_overwrite(tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="--overwrite"):
        collect(_small(out))
    assert (out / "keep.txt").read_text() == "mine"
    assert main(["collect", "--suite", "tiny", "--out", str(out), "--episodes_per_task", "1"]) == 2
    collect(_small(out, overwrite=True))
    assert not (out / "keep.txt").exists() and (out / COLLECTION_FILE).is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # nothing left beside it


def test_an_empty_destination_is_used(tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    assert collect(_small(out)) == out and (out / "meta" / "info.json").is_file()


def test_an_interrupted_collection_leaves_no_dataset(tmp_path, monkeypatch):
    calls = []

    def failing(self, job):
        calls.append(job)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return original(self, job)

    original = EpisodePlayer.__call__
    monkeypatch.setattr(EpisodePlayer, "__call__", failing)
    out = tmp_path / "ds"
    with pytest.raises(KeyboardInterrupt):
        collect(_small(out, tasks=None))
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--suite", "nope"], "unknown suite 'nope'"),
        (["--suite", "tiny", "--tasks", "push-v3"], "not in suite 'tiny'"),
        (["--suite", "tiny", "--tasks", "pusher"], "unknown Meta-World task"),
        (["--suite", "tiny", "--episodes_per_task", "0"], "episodes_per_task must be"),
        (["--suite", "tiny", "--image_size", "5"], "image_size must be an integer in"),
        (["--suite", "tiny", "--workers", "0"], "workers must be"),
        (["--suite", "tiny", "--profiles", "shaky"], "unknown corruption profile"),
        (["--suite", "tiny", "--seed", "-1"], "seed must be"),
    ],
)
def test_bad_arguments_name_the_problem(tmp_path, capsys, args, message):
    assert main(["collect", "--out", str(tmp_path / "x"), *args]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_collect_options_are_the_config_fields_and_the_old_spellings_still_work():
    import argparse

    from arfm import config as cfg_io
    from arfm.envs.cli import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)

    def build(*args):
        return cfg_io.build(
            CollectConfig, parser.parse_args(["--suite", "tiny", "--out", "o", *args])
        )

    assert build() == CollectConfig(suite="tiny", out="o")
    assert build("--images", "false").images is False
    assert build("--progress", "false").progress is False
    assert build("--overwrite").overwrite is True and build("--video").video is True
    assert build("--tasks", "reach-v3").tasks == ("reach-v3",)


@pytest.mark.slow
def test_a_state_only_dataset_has_no_cameras(tmp_path):
    out = collect(_small(tmp_path / "state", images=False, max_steps=6))
    features = json.loads((out / "meta" / "info.json").read_text())["features"]
    assert CORNER_KEY not in features and GRIPPER_KEY not in features
    item = _open(out)[3]
    assert item[ENV_STATE_KEY].shape == (39,) and CORNER_KEY not in item
    assert json.loads((out / COLLECTION_FILE).read_text())["cameras"] == {}
    with pytest.raises(ValueError, match="cannot go with images=False"):
        _small(tmp_path / "x", images=False, video=True)


@pytest.mark.slow
def test_cameras_as_videos_decode_close_to_the_rendered_frames(tmp_path):
    config = _small(tmp_path / "video", video=True, image_size=32, max_steps=10)
    out = collect(config)
    player = EpisodePlayer()
    (record,) = [player(job) for job in plan_episodes(config)]
    player.close()
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"][CORNER_KEY]["dtype"] == "video"
    item = _open(out)[5]
    decoded = item[CORNER_KEY].numpy().transpose(1, 2, 0) * 255
    assert np.abs(decoded - record["arrays"][CORNER_KEY][5]).mean() < 12  # lossy AV1


def test_a_killed_collections_unfinished_folder_is_removed_by_the_next(tmp_path):
    out = tmp_path / "ds"
    stale = tmp_path / ".ds.incomplete-999999"  # what kill -9 of an earlier collect left
    (stale / "data").mkdir(parents=True)
    collect(_small(out))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
