import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch

from arfm.data.episodes import open_dataset, read_columns
from arfm.data.labels import (
    LABELS_FILE,
    LabelTable,
    StaleLabelsError,
    dataset_fingerprint,
    read_labels,
    write_labels,
)

pytestmark = pytest.mark.lerobot


def _labels_for(root, shuffle_seed=None):
    """A label table whose advantage of frame i is 0.5 * i, rows optionally shuffled."""
    meta = open_dataset(root)
    index = read_columns(meta, [])["index"]
    if shuffle_seed is not None:
        index = np.random.default_rng(shuffle_seed).permutation(index)
    table = pa.table({"index": index, "advantage": 0.5 * index, "rtg": -1.0 * index})
    return table, {"fingerprint": dataset_fingerprint(meta)}


def test_lookup_by_global_index_any_row_order(metaworld_copy):
    table, meta = _labels_for(metaworld_copy, shuffle_seed=3)
    write_labels(metaworld_copy, table, meta)
    labels = LabelTable.load(metaworld_copy)
    batch_index = torch.tensor([7, 0, 119, 42, 42])
    adv = labels.advantages(batch_index)
    assert adv.dtype == torch.float32 and adv.shape == (5,)
    torch.testing.assert_close(adv, 0.5 * batch_index.float())
    torch.testing.assert_close(
        labels.lookup(torch.tensor([[3, 4]]), "rtg"), torch.tensor([[-3.0, -4.0]])
    )
    assert len(labels) == 120


def test_lookup_refuses_unknown_indices_and_non_integers(metaworld_copy):
    write_labels(metaworld_copy, *_labels_for(metaworld_copy))
    labels = LabelTable.load(metaworld_copy)
    with pytest.raises(KeyError, match="120"):
        labels.advantages(torch.tensor([1, 120]))
    with pytest.raises(KeyError, match="-1"):
        labels.advantages(torch.tensor([-1]))
    with pytest.raises(TypeError):
        labels.advantages(torch.tensor([1.0]))
    with pytest.raises(KeyError, match="no label column"):
        labels.lookup(torch.tensor([1]), "nope")


def test_metadata_round_trips(metaworld_copy):
    table, meta = _labels_for(metaworld_copy)
    write_labels(metaworld_copy, table, {**meta, "config": {"gamma": 1.0}})
    got, got_meta = read_labels(metaworld_copy)
    assert got_meta["config"] == {"gamma": 1.0} and got_meta["fingerprint"] == meta["fingerprint"]
    assert got.column("index").to_pylist() == table.column("index").to_pylist()


def test_stale_labels_are_refused(metaworld_copy, libero_dataset):
    table, meta = _labels_for(metaworld_copy)
    write_labels(metaworld_copy, table, {"fingerprint": dataset_fingerprint(libero_dataset)})
    with pytest.raises(StaleLabelsError, match="another version"):
        LabelTable.load(metaworld_copy)
    assert len(LabelTable.load(metaworld_copy, validate=False)) == 120

    write_labels(metaworld_copy, table.slice(0, 100), meta)
    with pytest.raises(StaleLabelsError, match="100 rows"):
        LabelTable.load(metaworld_copy)

    shifted = table.set_column(0, "index", pa.array(table.column("index").to_numpy() + 1))
    write_labels(metaworld_copy, shifted, meta)
    with pytest.raises(StaleLabelsError, match="other frame indices"):
        LabelTable.load(metaworld_copy)

    (metaworld_copy / LABELS_FILE).write_bytes(b"not parquet")
    with pytest.raises(StaleLabelsError, match="is damaged; run `arfm label --dataset"):
        LabelTable.load(metaworld_copy)


def test_fingerprint_survives_a_copy_not_a_change(metaworld_dataset, tmp_path):
    copy = shutil.copytree(metaworld_dataset, tmp_path / "copy")
    assert dataset_fingerprint(copy) == dataset_fingerprint(metaworld_dataset)
    info_path = copy / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["fps"] = 40
    info_path.write_text(json.dumps(info))
    assert dataset_fingerprint(copy) != dataset_fingerprint(metaworld_dataset)


def test_a_failed_write_leaves_the_previous_labels_intact(metaworld_copy, monkeypatch):
    table, meta = _labels_for(metaworld_copy)
    write_labels(metaworld_copy, table, meta)
    before = (metaworld_copy / LABELS_FILE).read_bytes()

    def broken_write(tbl, where, **kwargs):
        with open(where, "wb") as f:
            f.write(b"PAR1 half a file")
        raise OSError("disk full")

    monkeypatch.setattr(pq, "write_table", broken_write)
    with pytest.raises(OSError, match="disk full"):
        write_labels(metaworld_copy, table, meta)
    assert (metaworld_copy / LABELS_FILE).read_bytes() == before
    assert not [p for p in metaworld_copy.iterdir() if p.name.endswith(".tmp")]


def test_a_same_size_rewrite_of_the_data_makes_the_labels_stale(metaworld_copy):
    # The failing case of a size-only fingerprint: one episode's actions halved, same byte count.
    import pyarrow.parquet as pq

    table, meta = _labels_for(metaworld_copy)
    write_labels(metaworld_copy, table, meta)
    LabelTable.load(metaworld_copy)  # fresh labels pass
    data = next((metaworld_copy / "data").rglob("*.parquet"))
    frames = pq.read_table(data)
    pq.write_table(frames, data, compression="none", use_dictionary=False)  # the baseline bytes
    size = data.stat().st_size
    write_labels(
        metaworld_copy, table, {**meta, "fingerprint": dataset_fingerprint(metaworld_copy)}
    )
    LabelTable.load(metaworld_copy)
    actions = frames.column("action").to_pylist()
    episodes = frames.column("episode_index").to_pylist()
    halved = [
        [a * 0.5 for a in row] if ep == 0 else row
        for row, ep in zip(actions, episodes, strict=True)
    ]
    column = pa.array(halved, type=frames.schema.field("action").type)
    frames = frames.set_column(frames.schema.get_field_index("action"), "action", column)
    pq.write_table(frames, data, compression="none", use_dictionary=False)
    assert data.stat().st_size == size  # same byte count, other content
    with pytest.raises(StaleLabelsError, match="another version"):
        LabelTable.load(metaworld_copy)


def test_labels_with_an_old_size_only_fingerprint_are_refused_with_the_reason(metaworld_copy):
    table, meta = _labels_for(metaworld_copy)
    write_labels(metaworld_copy, table, {**meta, "fingerprint": "0" * 64})
    with pytest.raises(StaleLabelsError, match="older arfm"):
        LabelTable.load(metaworld_copy)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), 1e300])
def test_a_non_finite_label_anywhere_is_refused_naming_episode_and_column(metaworld_copy, bad):
    table, meta = _labels_for(metaworld_copy)
    column = table.column("advantage").to_numpy().copy()
    row = len(column) - 3  # a frame near the end, which training might never sample
    column[row] = bad
    table = table.set_column(
        table.schema.get_field_index("advantage"), "advantage", pa.array(column)
    )
    write_labels(metaworld_copy, table, meta)
    frame = table.column("index")[row].as_py()
    episode = next(
        e.episode_index
        for e in open_dataset(metaworld_copy).episodes
        if e.from_index <= frame < e.to_index
    )
    with pytest.raises(StaleLabelsError, match=f"advantage.*episode {episode}"):
        LabelTable.load(metaworld_copy)


def test_a_shifted_video_start_changes_the_fingerprint(tmp_path):
    """An episode's start time in its video file (meta/episodes) decides which frames it reads:
    shifting it changes the fingerprint, while a copy of the dataset keeps it."""
    from tests.data.builders import libero_like

    root = libero_like(tmp_path / "ds", n_episodes=2, length=8, use_videos=True)
    before = dataset_fingerprint(root)
    copy = shutil.copytree(root, tmp_path / "copy")
    assert dataset_fingerprint(copy) == before
    table_path = next((copy / "meta" / "episodes").rglob("*.parquet"))
    table = pq.read_table(table_path)
    column = next(c for c in table.column_names if c.endswith("/from_timestamp"))
    shifted = pa.array([v + 0.05 for v in table.column(column).to_pylist()], pa.float64())
    table = table.set_column(table.column_names.index(column), column, shifted)
    pq.write_table(table, table_path)
    assert dataset_fingerprint(copy) != before
