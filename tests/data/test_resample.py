"""arfm resample: episodes repeated by their advantage-sampling rate, so that uniform draws from
the result follow the sampler (checked against closed forms, a slow loop, and LeRobot's reader)."""

from __future__ import annotations

import json
import os

import numpy as np
import pyarrow as pa
import pytest
import torch

from arfm.data.episodes import open_dataset, read_columns, read_episode
from arfm.data.labels import LabelTable, StaleLabelsError, dataset_fingerprint, write_labels
from arfm.data.resample import (
    RESAMPLE_FILE,
    ResampleConfig,
    choose_scale,
    episode_copies,
    episode_rates,
    resample_dataset,
    total_variation,
)
from arfm.train.sampling import advantage_probabilities
from tests.data.builders import libero_like, metaworld_like
from tests.synthetic import write_synthetic_labels

LEROBOT = pytest.mark.lerobot  # the datasets are written by LeRobot's own writer
RATES = np.array([2.0, 0.75, 0.25])
LENGTHS = np.array([2, 2, 2])  # sum r L = 6 = N


def test_copies_round_the_rates_and_the_distance_is_the_closed_form():
    assert episode_copies(RATES, 1).tolist() == [2, 1, 0]
    assert episode_copies(RATES, 4).tolist() == [8, 3, 1]
    # scale 1: ep1 holds 1/6 of the draws per frame pair instead of 0.75/6, ep2 none of 0.25/6
    assert total_variation(episode_copies(RATES, 1), RATES, LENGTHS) == pytest.approx(1 / 12)
    # scale 3: copies 6, 2, 1 of 18 frame pairs: ep1 and ep2 each 1/72 per frame off, 2 frames each
    assert total_variation(episode_copies(RATES, 3), RATES, LENGTHS) == pytest.approx(1 / 36)
    assert total_variation(episode_copies(RATES, 4), RATES, LENGTHS) == pytest.approx(0.0)
    assert choose_scale(RATES, LENGTHS, 0.03) == (3, True)
    assert choose_scale(RATES, LENGTHS, 0.01) == (4, True)
    assert choose_scale(np.array([1 / 3, 5 / 3]), np.array([3, 3]), 1e-9, largest=2) == (2, False)
    assert total_variation(np.zeros(3, np.int64), RATES, LENGTHS) == 1.0


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    """metaworld_like: 2 tasks x 3 profiles x 3 episodes of 20 frames, labelled, with the
    collector's record."""
    root = metaworld_like(tmp_path_factory.mktemp("rs") / "src", episodes_per_profile=3)
    write_synthetic_labels(root)
    return root


@LEROBOT
def test_rates_are_the_samplers_probabilities_by_a_slow_loop(labelled):
    meta = open_dataset(labelled)
    cfg = ResampleConfig(sampling_temperature=0.7)
    rates, lengths, t, _ = episode_rates(meta, LabelTable.load(labelled), cfg)
    assert t == 0.7
    cols = read_columns(meta, ["task_index", "episode_index"])
    adv = LabelTable.load(labelled).advantages(torch.from_numpy(cols["index"].copy()))
    adv = adv.double().numpy()
    n = len(adv)
    for i, ep in enumerate(meta.episodes):
        sel = cols["episode_index"] == ep.episode_index
        task = cols["task_index"][sel][0]
        same_task = [e for e in np.unique(cols["episode_index"][cols["task_index"] == task])]
        z = sum(
            (cols["episode_index"] == e).sum()
            * np.exp(adv[cols["episode_index"] == e].mean() / 0.7)
            for e in same_task
        )
        frames_of_task = (cols["task_index"] == task).sum()
        p_frame = np.exp(adv[sel].mean() / 0.7) / z * frames_of_task / n
        assert rates[i] == pytest.approx(p_frame * n, rel=1e-9)
        assert lengths[i] == ep.length
    assert float((rates * lengths).sum()) == pytest.approx(n)


@LEROBOT
def test_uniform_draws_from_the_result_follow_the_sampler(labelled, tmp_path):
    out = tmp_path / "adv"
    # 0.3: a share these 9 episodes per task reach (their floor is 1/9, one episode per task)
    r = resample_dataset(labelled, out, ResampleConfig(sampling_target_share=0.3), progress=False)
    src, dst = open_dataset(labelled), open_dataset(out)
    record = json.loads((out / RESAMPLE_FILE).read_text())
    assert record["scale"] == r.scale and r.total_variation <= 0.02
    assert 0.29 < r.effective_share < 0.31  # the temperature holds the target share
    collection = json.loads((out / "meta" / "arfm_collection.json").read_text())
    source_of = {e["episode_index"]: e["source_episode_index"] for e in collection["episodes"]}
    counts = np.bincount(list(source_of.values()), minlength=len(src.episodes))
    assert counts.tolist() == [r.copies[e.episode_index] for e in src.episodes]
    assert dst.total_frames == sum(counts[e.episode_index] * e.length for e in src.episodes)
    assert r.left_out == int((counts == 0).sum()) and r.episodes == len(dst.episodes)
    for name in ("stats.json", "tasks.parquet"):  # normalised and named as the source
        assert (out / "meta" / name).read_bytes() == (labelled / "meta" / name).read_bytes()

    # The sampler's distribution over the source's frames, from the labels directly ...
    cols = read_columns(src, ["task_index", "episode_index"])
    adv = LabelTable.load(labelled).advantages(torch.from_numpy(cols["index"].copy())).double()
    p = advantage_probabilities(
        adv,
        torch.from_numpy(cols["task_index"]),
        torch.from_numpy(cols["episode_index"]),
        r.temperature,
        unit="episode",
    ).numpy()
    # ... against uniform draws from the result, mapped back to the frames they copy.
    q = np.zeros(len(p))
    for ep in dst.episodes:
        s = src.episode(source_of[ep.episode_index])
        q[s.from_index : s.to_index] += 1 / dst.total_frames
    assert 0.5 * np.abs(q - p).sum() == pytest.approx(r.total_variation, abs=1e-12)

    # Every copy holds its source's frames, and its labels are the source's at the new indices.
    keys = [k for k in src.features if k not in ("index", "episode_index")]
    src_labels, dst_labels = LabelTable.load(labelled), LabelTable.load(out)
    for ep in dst.episodes[:: max(1, len(dst.episodes) // 7)]:
        s = src.episode(source_of[ep.episode_index])
        a, b = read_episode(dst, ep.episode_index, keys), read_episode(src, s.episode_index, keys)
        for k in keys:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        assert ep.tasks == s.tasks
        new = torch.arange(ep.from_index, ep.to_index)
        old = torch.arange(s.from_index, s.to_index)
        assert torch.equal(dst_labels.advantages(new), src_labels.advantages(old))
    profiles = {e["episode_index"]: e["profile"] for e in collection["episodes"]}
    source_profiles = {
        e["episode_index"]: e["profile"]
        for e in json.loads((labelled / "meta" / "arfm_collection.json").read_text())["episodes"]
    }
    assert all(profiles[e] == source_profiles[source_of[e]] for e in profiles)


@LEROBOT
def test_lerobot_reads_a_copy_as_its_source_with_videos_linked(tmp_path):
    pytest.importorskip("lerobot")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src = libero_like(tmp_path / "src", n_episodes=4, length=16, use_videos=True)
    meta = open_dataset(src)
    cols = read_columns(meta, ["task_index", "episode_index"])
    adv = np.repeat([1.5, -0.5, 0.0, 0.5], 16)  # tasks alternate: 0 beats 2, 3 beats 1
    table = pa.table(
        {"index": cols["index"], "episode_index": cols["episode_index"], "advantage": adv}
    )
    write_labels(src, table, {"fingerprint": dataset_fingerprint(meta)})
    out = tmp_path / "adv"
    r = resample_dataset(src, out, ResampleConfig(sampling_temperature=1.0), progress=False)
    assert r.copies[0] > r.copies[2] and r.copies[3] > r.copies[1] and r.videos_copied == 0
    for f in {f for ep in meta.episodes for f in ep.video_files.values()}:
        assert os.path.samefile(src / f, out / f)  # hard-linked, nothing re-encoded

    delta = {"action": [t / 20 for t in range(8)]}
    a = LeRobotDataset("arfm/adv", root=out, delta_timestamps=delta, video_backend="pyav")
    b = LeRobotDataset("arfm/src", root=src, delta_timestamps=delta, video_backend="pyav")
    assert len(a) == r.frames
    # the copies come in the source's order, those of one episode in a row
    source_of = sorted(e for e, c in r.copies.items() for _ in range(c))
    for e in (0, a.meta.total_episodes - 1):
        ep, s = a.meta.episodes[e], b.meta.episodes[source_of[e]]
        for t in (0, 14):  # near the end the action chunk is padded at the episode's end
            x, y = a[ep["dataset_from_index"] + t], b[s["dataset_from_index"] + t]
            for k in ("observation.images.image", "observation.images.image2", "action"):
                torch.testing.assert_close(x[k], y[k], msg=k)
            assert torch.equal(x["action_is_pad"], y["action_is_pad"])
            assert int(x["episode_index"]) == e

    copied = resample_dataset(
        src, tmp_path / "copied", ResampleConfig(sampling_temperature=1.0, videos="copy"),
        progress=False,
    )  # fmt: skip
    assert copied.videos_copied == len({f for ep in meta.episodes for f in ep.video_files.values()})


@LEROBOT
def test_bad_inputs_are_refused_before_anything_is_written(labelled, tmp_path):
    bare = metaworld_like(tmp_path / "bare")
    with pytest.raises(FileNotFoundError, match="arfm label --dataset"):
        resample_dataset(bare, tmp_path / "x", ResampleConfig(), progress=False)
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "keep.txt").write_text("mine")
    with pytest.raises(ValueError, match="exists already"):
        resample_dataset(labelled, taken, ResampleConfig(), progress=False)
    assert (taken / "keep.txt").read_text() == "mine"
    with pytest.raises(ValueError, match="no episode a copy"):
        resample_dataset(labelled, tmp_path / "y", ResampleConfig(scale=1e-6), progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bare", "taken"]  # no partial folder
    with pytest.raises(ValueError, match="scale"):
        ResampleConfig(scale=-1.0)
    ResampleConfig(scale=64)
    with pytest.raises(ValueError, match=r"scale must be auto or a number in \(0, 64\]"):
        ResampleConfig(scale=1e9)  # a typo that would fill the disk
    with pytest.raises(ValueError, match="sampling_target_share"):
        ResampleConfig(sampling_target_share=0.0)
    with pytest.raises(ValueError, match="no scale up to 64 comes within --tolerance"):
        # at share 0.3 the rates are not whole multiples of one another (at the floor they are)
        flat = ResampleConfig(sampling_target_share=0.3, tolerance=1e-12)
        resample_dataset(labelled, tmp_path / "w", flat, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith(".")) == [
        "bare",
        "taken",
    ]
    stale = metaworld_like(tmp_path / "stale")
    write_synthetic_labels(stale)
    info = stale / "meta" / "info.json"
    info.write_text(info.read_text().replace('"robot_type"', '"robot_type_"'))
    with pytest.raises(StaleLabelsError, match="arfm label"):
        resample_dataset(stale, tmp_path / "z", ResampleConfig(), progress=False)


@LEROBOT
def test_cli_writes_the_dataset_and_reports_the_distance(labelled, tmp_path, capsys):
    from arfm.cli import main

    out = tmp_path / "adv"
    argv = ["resample", "--dataset", str(labelled), "--out", str(out), "--progress", "false"]
    assert main([*argv, "--scale", "2"]) == 0
    captured = capsys.readouterr()
    text = captured.out
    # 9 episodes per task: the default share 0.1 is below what the data reaches, and it says so
    assert "cannot draw from as few as 0.1" in captured.err
    assert "--sampling_target_share of at least 0.11" in captured.err
    record = json.loads((out / RESAMPLE_FILE).read_text())
    assert f"{record['total_variation']:.3f} (total variation)" in text
    assert record["scale"] == 2.0 and f"{record['frames']} frames" in text
    assert main(argv) == 2
    assert "exists already" in capsys.readouterr().err
    wide = ["--sampling_target_share", "0.3", "--scale", "2", "--out", str(tmp_path / "wide")]
    assert main([*argv[:3], *wide, "--progress", "false"]) == 0
    assert "cannot draw" not in capsys.readouterr().err


@LEROBOT
def test_arfm_train_notes_advantage_sampling_on_a_resampled_dataset(labelled, tmp_path):
    from arfm.train.cli import resampled_note
    from arfm.train.config import DataConfig, TrainConfig

    out = tmp_path / "adv"
    resample_dataset(labelled, out, ResampleConfig(scale=2.0), progress=False)
    twice = TrainConfig(data=DataConfig(dataset=str(out), sampling="advantage"))
    assert "samples twice" in resampled_note(twice)
    assert resampled_note(TrainConfig(data=DataConfig(dataset=str(out)))) is None
    on_source = TrainConfig(data=DataConfig(dataset=str(labelled), sampling="advantage"))
    assert resampled_note(on_source) is None


@LEROBOT
def test_an_interrupted_resampling_leaves_nothing_and_the_next_clears_its_remains(
    labelled, tmp_path, monkeypatch
):
    from arfm.data import resample

    out = tmp_path / "adv"
    killed = tmp_path / ".adv.incomplete-999999"  # what a killed run leaves
    (killed / "data").mkdir(parents=True)

    def fail(*args):
        raise OSError("disk full")

    monkeypatch.setattr(resample, "_place_videos", fail)
    with pytest.raises(OSError, match="disk full"):
        resample_dataset(labelled, out, ResampleConfig(), progress=False)
    assert not out.exists() and not killed.exists()
    assert [p.name for p in tmp_path.iterdir() if "incomplete" in p.name] == []


@LEROBOT
def test_copies_spread_over_several_data_files_read_back_whole(labelled, tmp_path, monkeypatch):
    pytest.importorskip("lerobot")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from arfm.data import resample

    monkeypatch.setattr(resample, "ROWS_PER_DATA_FILE", 50)  # a new file after 3 copies of 20
    out = tmp_path / "adv"
    r = resample_dataset(labelled, out, ResampleConfig(scale=2.0), progress=False)
    dst = open_dataset(out)
    files = {ep.data_file for ep in dst.episodes}
    assert len(files) == -(-r.episodes // 3)  # ceil: 3 copies of 20 frames per file
    assert len(LeRobotDataset("arfm/adv", root=out)) == r.frames
    LabelTable.load(out)  # the labels validate against the result's fingerprint
    src = open_dataset(labelled)
    keys = [k for k in src.features if k not in ("index", "episode_index")]
    last = dst.episodes[-1]
    source = json.loads((out / "meta" / "arfm_collection.json").read_text())["episodes"][-1]
    a = read_episode(dst, last.episode_index, keys)
    b = read_episode(src, source["source_episode_index"], keys)
    for k in keys:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
