"""A broken dataset is reported as what it is, naming the file, before any work."""

import json
import shutil

import pytest

from arfm.data.episodes import DatasetError, open_dataset
from arfm.train.loop import Trainer, TrainingError
from tests.synthetic import make_metaworld_like, write_synthetic_labels
from tests.train.conftest import tiny_config


@pytest.fixture
def labelled(tmp_path):
    root = make_metaworld_like(tmp_path / "ds", episodes=2, length=8)
    write_synthetic_labels(root)
    return root


@pytest.mark.parametrize("method", ["fm", "arfm"])
def test_a_missing_data_file_is_named_not_blamed_on_the_labels(labelled, tmp_path, method):
    data = next((labelled / "data").rglob("*.parquet"))
    data.unlink()
    with pytest.raises(
        TrainingError, match=rf"{data.relative_to(labelled)} is missing .*incomplete"
    ) as err:
        Trainer(tiny_config(labelled, tmp_path / "run", method=method), progress=False)
    assert "label" not in str(err.value)


def test_a_truncated_info_file_is_named(labelled):
    info = labelled / "meta" / "info.json"
    info.write_text(info.read_text()[:50])
    with pytest.raises(DatasetError, match=r"meta/info.json is not a valid LeRobot info file"):
        open_dataset(labelled)


def test_a_total_frames_that_disagrees_with_the_episodes_is_refused(labelled):
    info_path = labelled / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["total_frames"] = 999
    info_path.write_text(json.dumps(info))
    with pytest.raises(DatasetError, match="total_frames 999, its episodes hold 16 frames"):
        open_dataset(labelled)


def test_stale_labels_say_what_to_do_once(labelled, tmp_path):
    other = make_metaworld_like(tmp_path / "other", episodes=3, length=8)
    write_synthetic_labels(other)
    shutil.copy(other / "arfm_labels.parquet", labelled / "arfm_labels.parquet")
    with pytest.raises(TrainingError, match="do not match") as err:
        Trainer(tiny_config(labelled, tmp_path / "run", method="rwr"), progress=False)
    assert str(err.value).lower().count("re-run") == 1


def test_a_corrupt_episode_table_is_named(labelled):
    table = next((labelled / "meta" / "episodes").rglob("*.parquet"))
    table.write_bytes(table.read_bytes()[:100])
    with pytest.raises(DatasetError, match="cannot be read as episode metadata"):
        open_dataset(labelled)


def _data_file(root):
    return next((root / "data").rglob("*.parquet"))


def test_a_dropped_column_is_named_with_its_file_before_any_work(labelled, tmp_path):
    import pyarrow.parquet as pq

    data = _data_file(labelled)
    pq.write_table(pq.read_table(data).drop(["observation.environment_state"]), data)
    with pytest.raises(
        DatasetError,
        match=r"file-000\.parquet lacks the column\(s\) \['observation\.environment_state'\]",
    ):
        open_dataset(labelled)
    with pytest.raises(TrainingError, match="lacks the column"):
        Trainer(tiny_config(labelled, tmp_path / "run", method="fm"), progress=False)


def test_a_truncated_data_file_is_named(labelled):
    data = _data_file(labelled)
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    with pytest.raises(
        DatasetError, match=r"file-000\.parquet cannot be read .*cut short or corrupt"
    ):
        open_dataset(labelled)


def test_a_data_file_with_other_rows_is_refused(labelled):
    import pyarrow.parquet as pq

    data = _data_file(labelled)
    pq.write_table(pq.read_table(data).slice(0, 10), data)
    with pytest.raises(DatasetError, match="holds 10 frames, meta/episodes says 16"):
        open_dataset(labelled)


def test_corrupt_pages_are_named_and_nothing_is_labelled(labelled, tmp_path):
    """Pages that do not decode (the footer intact) stop label and train with the file's name,
    and label writes nothing."""
    from arfm.data.labels import LABELS_FILE
    from arfm.rewards.labeller import label_dataset

    data = _data_file(labelled)
    raw = bytearray(data.read_bytes())
    for i in range(len(raw) // 10, len(raw) // 2, 7):
        raw[i] = (raw[i] * 31 + 7) % 256
    data.write_bytes(bytes(raw))
    (labelled / LABELS_FILE).unlink()
    with pytest.raises(DatasetError, match=r"file-000\.parquet cannot be read"):
        label_dataset(labelled)
    assert not (labelled / LABELS_FILE).exists()
    with pytest.raises(ValueError, match=r"file-000\.parquet cannot be read"):
        Trainer(tiny_config(labelled, tmp_path / "run", method="fm"), progress=False)
