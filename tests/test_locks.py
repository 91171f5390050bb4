"""Output locks (arfm.locks) and the write check (arfm.io)."""

import pytest

from arfm.io import OutputNotWritable, check_writable
from arfm.locks import LOCK_FILE, OutputBusyError, OutputLock, lock_path
from tests.lock_holder import held_by_another_process


def test_lock_paths():
    assert lock_path("runs/x").name == LOCK_FILE
    assert str(lock_path("data/ds", file=True)) == "data/.ds.lock"


def test_another_process_is_refused_with_its_name_and_a_dead_one_leaves_no_lock(tmp_path):
    out = tmp_path / "out"
    with held_by_another_process(out, "arfm demo") as pid:  # noqa: SIM117  (pid is needed)
        with pytest.raises(OutputBusyError, match=rf"`arfm demo` \(pid {pid} on .*since"):
            OutputLock(out, "arfm train").acquire()
    with OutputLock(out, "arfm train"):  # the killed holder's file is taken over
        assert (out / LOCK_FILE).is_file()
    assert not (out / LOCK_FILE).exists()  # a normal release removes it


def test_the_lock_is_reentrant_in_one_process(tmp_path):
    outer = OutputLock(tmp_path, "arfm bench").acquire()
    with OutputLock(tmp_path, "arfm train"):
        pass
    assert (tmp_path / LOCK_FILE).is_file()  # still held by the outer one
    outer.release()
    assert not (tmp_path / LOCK_FILE).exists()


def test_check_writable_names_the_folder(tmp_path):
    check_writable(tmp_path / "new", "results")
    assert (tmp_path / "new").is_dir() and list((tmp_path / "new").iterdir()) == []
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(OutputNotWritable, match=r"cannot write results into .*file/sub: .*file is"):
        check_writable(blocker / "sub", "results")
    with pytest.raises(OutputNotWritable, match=r"file is a file, not a folder"):
        check_writable(blocker, "results")
    assert blocker.read_text() == ""
