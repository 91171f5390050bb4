"""Merging selected episodes of several datasets into one (the continual protocol's stages)."""

import json

import numpy as np
import pytest

from arfm.data.chunks import Selection, episode_profiles
from arfm.data.episodes import COLLECTION_FILE, open_dataset, read_episode
from arfm.data.labels import LabelTable
from arfm.data.merge import Source, merge_datasets
from tests.data.builders import libero_like, metaworld_like
from tests.synthetic import write_synthetic_labels


@pytest.fixture(scope="module")
def two_sources(tmp_path_factory):
    base = tmp_path_factory.mktemp("sources")
    a = metaworld_like(base / "a", episodes_per_profile=2, length=8, size=16, seed=0, suite="long")
    b = metaworld_like(base / "b", episodes_per_profile=1, length=6, size=16, seed=1, suite="goal")
    for root in (a, b):
        write_synthetic_labels(root)
    return a, b


def test_the_merge_holds_the_first_k_episodes_of_each_source_with_their_labels(
    two_sources, tmp_path
):
    a, b = two_sources
    out = merge_datasets(
        [Source(str(a), Selection(episodes_per_task=4)), Source(str(b), Selection(episodes_per_task=1))],
        tmp_path / "m",
        progress=False,
    )  # fmt: skip
    merged, ma, mb = open_dataset(out), open_dataset(a), open_dataset(b)
    # a: 2 tasks x 3 profiles x 2 = 12 episodes, task-major in the builder's order; the first 4
    # of each task. b: the first episode of each task.
    want = []
    for meta, k in ((ma, 4), (mb, 1)):
        count = {}
        for ep in meta.episodes:
            if count.get(ep.tasks[0], 0) < k:
                count[ep.tasks[0]] = count.get(ep.tasks[0], 0) + 1
                want.append((meta, ep))
    assert len(merged.episodes) == len(want) == 10
    assert sorted(merged.tasks.values()) == sorted(set(ma.tasks.values()))
    keys = ["observation.state", "action", "next.reward", "observation.images.corner"]
    labels = LabelTable.load(out)  # validates: fingerprint, rows, indices
    source_labels = {a: LabelTable.load(a), b: LabelTable.load(b)}
    for new, (meta, ep) in zip(merged.episodes, want, strict=True):
        assert new.tasks == ep.tasks
        got, src = (
            read_episode(merged, new.episode_index, keys),
            read_episode(meta, ep.episode_index, keys),
        )
        for k in keys:
            np.testing.assert_array_equal(got[k], src[k])
        np.testing.assert_array_equal(
            labels.advantages(got["index"]).numpy(),
            source_labels[meta.root].advantages(src["index"]).numpy(),
        )  # fmt: skip
    # The collector's records come along: the oracle selection works on the merge.
    profiles, _ = episode_profiles(merged)
    source_profiles = {m.root: episode_profiles(m)[0] for m in (ma, mb)}
    assert [profiles[e.episode_index] for e in merged.episodes] == [
        source_profiles[m.root][e.episode_index] for m, e in want
    ]
    record = json.loads((out / COLLECTION_FILE).read_text())
    assert [e["suite"] for e in record["episodes"]] == ["long"] * 8 + ["goal"] * 2


def test_a_merge_is_refused_before_anything_is_written(two_sources, tmp_path):
    a, b = two_sources
    with pytest.raises(ValueError, match="fewer episodes"):
        merge_datasets([Source(str(b), Selection(episodes_per_task=4))], tmp_path / "m1")
    assert not (tmp_path / "m1").exists()
    other = libero_like(tmp_path / "libero")
    with pytest.raises(ValueError, match=r"fps|different features"):
        merge_datasets([Source(str(a)), Source(str(other))], tmp_path / "m2")
    assert not (tmp_path / "m2").exists()
    (tmp_path / "m3").mkdir()
    with pytest.raises(ValueError, match="exists already"):
        merge_datasets([Source(str(a))], tmp_path / "m3")
    assert not list(tmp_path.glob(".m*"))  # no temporary folder left behind


@pytest.mark.slow
def _relabel_record(root, **config) -> None:
    """Give the label table of ``root`` the record `arfm label` with these options writes."""
    from arfm.config import to_dict
    from arfm.data.labels import read_labels, write_labels
    from arfm.rewards.config import LabelConfig

    table, metadata = read_labels(root)
    write_labels(root, table, {**metadata, "config": to_dict(LabelConfig(**config))})


def test_sources_labelled_alike_merge_whatever_their_own_inputs_and_how_the_labeller_ran(
    two_sources, tmp_path
):
    import shutil

    a, b = (shutil.copytree(s, tmp_path / s.name) for s in two_sources)
    # how the labeller ran and each dataset's own outcome file do not make the labels differ
    _relabel_record(a, workers=4, progress=False, plots=False)
    _relabel_record(b, workers=1, success_file="outcomes.json")
    sources = [Source(str(a), Selection(episodes_per_task=1)), Source(str(b))]
    LabelTable.load(merge_datasets(sources, tmp_path / "m", progress=False))  # validates them
    # a setting that decides the advantages does, and the refusal names it
    _relabel_record(b, gamma=0.9, workers=1)
    with pytest.raises(ValueError, match=r"other labelling settings \(gamma\)"):
        merge_datasets(sources, tmp_path / "m2", progress=False)
    assert not (tmp_path / "m2").exists()


def test_video_sources_merge_into_a_video_dataset(tmp_path):
    from tests.data.builders import metaworld_episode, write_dataset

    rng = np.random.default_rng(0)
    episodes = [metaworld_episode(rng, "open the drawer", 10, 32, 0.0, True) for _ in range(2)]
    src = write_dataset(tmp_path / "v", episodes, fps=80, use_videos=True)
    out = merge_datasets([Source(str(src), Selection(episodes_per_task=1))], tmp_path / "m")
    merged, source = open_dataset(out), open_dataset(src)
    assert merged.video_keys == source.video_keys and len(merged.episodes) == 1
    key = "observation.images.corner"
    got, want = read_episode(merged, 0, [key])[key], read_episode(source, 0, [key])[key]
    assert got.shape == want.shape
    assert np.abs(got.astype(float) - want.astype(float)).mean() < 12  # re-encoded, lossy
