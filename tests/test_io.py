"""No write goes through a symbolic link: atomic writes, locks, logs, write checks, claims."""

import os

import pytest

from arfm import io, threads
from arfm.locks import OutputLock, lock_path


@pytest.fixture
def victim(tmp_path):
    """A file elsewhere that a planted link points to; it must never change."""
    path = tmp_path / "elsewhere" / "victim.txt"
    path.parent.mkdir()
    path.write_text("precious\n")
    return path


def test_atomic_write_refuses_a_link_target(tmp_path, victim):
    out = tmp_path / "out"
    out.mkdir()
    (out / "result.json").symlink_to(victim)
    with pytest.raises(io.SymlinkRefused, match=r"result\.json is a symbolic link"):
        io.atomic_write_json(out / "result.json", {"sr": 1.0})
    assert victim.read_text() == "precious\n"
    assert (out / "result.json").is_symlink()


def test_atomic_write_removes_a_link_planted_at_its_temporary_name(tmp_path, victim):
    target = tmp_path / "result.json"
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    tmp.symlink_to(victim)
    io.atomic_write_text(target, "new\n")
    assert target.read_text() == "new\n" and not target.is_symlink()
    assert victim.read_text() == "precious\n"
    assert not tmp.exists() and not tmp.is_symlink()


def test_lock_refuses_a_link(tmp_path, victim):
    out = tmp_path / "run"
    out.mkdir()
    lock_path(out).symlink_to(victim)
    with pytest.raises(io.SymlinkRefused, match=r"\.arfm\.lock is a symbolic link"):
        OutputLock(out, "arfm train").acquire()
    assert victim.read_text() == "precious\n"
    # a file lock beside a dataset, likewise
    data = tmp_path / "data"
    lock_path(data, file=True).symlink_to(victim)
    with pytest.raises(io.SymlinkRefused):
        OutputLock(data, "arfm collect", file=True).acquire()
    assert victim.read_text() == "precious\n"


@pytest.mark.parametrize("append", [True, False])
def test_open_text_nofollow(tmp_path, victim, append):
    log = tmp_path / "train_log.jsonl"
    log.symlink_to(victim)
    with pytest.raises(io.SymlinkRefused, match=r"train_log\.jsonl"):
        io.open_text_nofollow(log, append=append)
    assert victim.read_text() == "precious\n"
    log.unlink()
    log.write_text("a\n")
    with io.open_text_nofollow(log, append=append) as f:
        f.write("b\n")
    assert log.read_text() == ("a\nb\n" if append else "b\n")


def test_check_writable_does_not_follow_a_planted_probe(tmp_path, victim):
    probe = tmp_path / f".arfm-write-check.{os.getpid()}"
    probe.symlink_to(victim)
    io.check_writable(tmp_path, "results")
    assert victim.read_text() == "precious\n"
    assert not probe.exists() and not probe.is_symlink()


def test_thread_claim_does_not_follow_a_planted_link(tmp_path, victim, monkeypatch):
    monkeypatch.setattr(threads, "CLAIMS", tmp_path / "claims")
    (tmp_path / "claims").mkdir()
    (tmp_path / "claims" / str(os.getpid())).symlink_to(victim)
    threads.claim(1)  # refused quietly: a claim is advice, never worth an error
    assert victim.read_text() == "precious\n"


def test_temporaries_that_killed_writers_left_are_cleared(tmp_path):
    """A ``.NAME.PID.tmp`` of a process that no longer runs goes on the next write of NAME; a
    live writer's, and other files' temporaries, stay."""
    import subprocess
    import sys

    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    dead = tmp_path / f".plot.png.{child.pid}.tmp"
    live = tmp_path / f".plot.png.{os.getppid()}.tmp"
    other = tmp_path / f".other.png.{child.pid}.tmp"
    for path in (dead, live, other):
        path.write_text("half a file")
    io.atomic_write_text(tmp_path / "plot.png", "done")
    assert (tmp_path / "plot.png").read_text() == "done"
    assert not dead.exists() and live.exists() and other.exists()


def test_read_json_object_names_a_damaged_or_foreign_file(tmp_path):
    good = tmp_path / "good.json"
    good.write_text('{"a": 1}')
    assert io.read_json_object(good) == {"a": 1}
    for name, text, why in (
        ("list.json", "[1]", "holds a JSON list, not an object"),
        ("bad.json", "{bad", "is not valid JSON"),
        ("bytes.json", None, "is not valid JSON"),
    ):
        path = tmp_path / name
        if text is None:
            path.write_bytes(b"\xff\xfe{")
        else:
            path.write_text(text)
        with pytest.raises(ValueError, match=why) as err:
            io.read_json_object(path)
        assert str(path) in str(err.value)


def test_the_readers_of_a_checkpoint_and_a_collection_name_their_damaged_file(tmp_path):
    from arfm.data.episodes import COLLECTION_FILE
    from arfm.rewards.profiles import load_collection
    from arfm.train.policy import load_pretrained

    (tmp_path / "config.json").write_text("[1]")
    with pytest.raises(ValueError, match=r"config\.json holds a JSON list"):
        load_pretrained(tmp_path)
    (tmp_path / COLLECTION_FILE).parent.mkdir(parents=True, exist_ok=True)
    (tmp_path / COLLECTION_FILE).write_text('{"episodes": ')
    with pytest.raises(ValueError, match=r"arfm_collection\.json is not valid JSON"):
        load_collection(tmp_path)
