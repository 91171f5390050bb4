"""arfm.bench.parallel: stages side by side in spawned processes, in dependency order."""

import os
import time
from pathlib import Path

import pytest

from arfm.bench.parallel import Task, check_tasks, run_tasks


def _write(path: str, text: str) -> str:
    Path(path).write_text(text)
    return text


def _read_after(path: str) -> str:
    return Path(path).read_text()  # fails unless the task it waits for has written it


def _meet(mine: str, other: str, timeout_s: float = 60.0) -> int:
    """Returns only if the task writing ``other`` runs while this one waits: both at once."""
    Path(mine).write_text("here")
    deadline = time.monotonic() + timeout_s
    while not Path(other).exists():
        if time.monotonic() > deadline:
            raise TimeoutError("the other task never ran beside this one")
        time.sleep(0.05)
    return os.getpid()


def _fail(msg: str) -> None:
    raise ValueError(msg)


def _slow_write(path: str) -> str:
    time.sleep(1.0)
    return _write(path, "finished")


def _threads() -> str:
    return os.environ.get("OMP_NUM_THREADS", "")


def _quiet() -> str:
    from arfm.bench.stages import QUIET

    return os.environ.get(QUIET, "")


def test_two_jobs_run_at_once_in_two_processes_and_dependencies_wait(tmp_path):
    a, b, c = (str(tmp_path / n) for n in "abc")
    tasks = [
        Task("a", _meet, (a, b)),
        Task("b", _meet, (b, a)),
        Task("write", _write, (c, "made by write"), after=("a",)),
        Task("read", _read_after, (c,), after=("write", "b")),
        Task("threads", _threads),
    ]
    out = run_tasks(tasks, jobs=2, progress=False)
    assert out["a"] != out["b"] and os.getpid() not in (out["a"], out["b"])
    assert out["read"] == "made by write"
    assert out["threads"] == str(max(1, len(os.sched_getaffinity(0)) // 2))


def test_one_job_runs_in_this_process_in_list_order(tmp_path):
    c = str(tmp_path / "c")
    out = run_tasks([Task("w", _write, (c, "x")), Task("r", _read_after, (c,), ("w",))], jobs=1)
    assert out == {"w": "x", "r": "x"}


def test_a_failure_lets_running_stages_finish_starts_nothing_new_and_is_raised(tmp_path):
    slow, late = tmp_path / "slow", tmp_path / "late"
    tasks = [
        Task("slow", _slow_write, (str(slow),)),
        Task("bad", _fail, ("no such dataset",)),
        Task("late", _write, (str(late), "x"), after=("bad",)),
    ]
    with pytest.raises(ValueError, match="no such dataset"):
        run_tasks(tasks, jobs=2, progress=False)
    assert slow.read_text() == "finished"  # was running: finished, its result written
    assert not late.exists()  # waited for the failed one: never started


@pytest.mark.parametrize("jobs", [1, 2])
def test_on_done_follows_each_task_that_finished_and_not_a_failed_one(tmp_path, jobs):
    c = str(tmp_path / "c")
    seen: list[tuple[str, bool]] = []
    tasks = [
        Task("w", _write, (c, "x")),
        Task("bad", _fail, ("no such dataset",), after=("w",)),
        Task("never", _write, (str(tmp_path / "never"), "x"), after=("bad",)),
    ]
    with pytest.raises(ValueError, match="no such dataset"):
        # on_done runs after the task's own work: the file it wrote is there
        run_tasks(tasks, jobs, progress=False, on_done=lambda k: seen.append((k, Path(c).exists())))
    assert seen == [("w", True)]
    seen.clear()
    run_tasks([Task("a", _write, (c, "y")), Task("b", _read_after, (c,), ("a",))], jobs,
              progress=False, on_done=lambda k: seen.append((k, True)))  # fmt: skip
    assert seen == [("a", True), ("b", True)]


def test_task_lists_are_checked_before_anything_runs(tmp_path):
    with pytest.raises(ValueError, match="unique"):
        check_tasks([Task("a", _threads), Task("a", _threads)])
    with pytest.raises(ValueError, match="waits for \\['b'\\], which are not listed before it"):
        run_tasks([Task("a", _threads, after=("b",)), Task("b", _threads)], jobs=2)
    with pytest.raises(ValueError, match="jobs must be >= 1"):
        run_tasks([Task("a", _threads)], jobs=0)


def test_under_a_progress_bar_stages_are_quiet_and_the_parent_says_what_finished(capsys):
    tasks = [Task("train fm", _quiet), Task("bad", _fail, ("no such run",))]
    with pytest.raises(ValueError):
        run_tasks(tasks, jobs=2, progress=True)
    said = capsys.readouterr()
    assert "[arfm] train fm: done, " in said.out + said.err
    assert "[arfm] bad: failed (ValueError: no such run), " in said.out + said.err
    assert run_tasks([Task("q", _quiet)], jobs=2, progress=True) == {"q": "1"}
    assert run_tasks([Task("q", _quiet)], jobs=2, progress=False) == {"q": ""}  # its own lines


def _pid_then_sleep(path: str) -> None:
    Path(path).write_text(str(os.getpid()))
    time.sleep(120)


def test_job_processes_end_when_their_parent_is_killed(tmp_path):
    """A bench killed by SIGKILL leaves no job running on (it would write into a re-run's
    folder)."""
    import signal
    import subprocess
    import sys

    pids = [tmp_path / "a", tmp_path / "b"]
    script = (
        "import sys; sys.path.insert(0, sys.argv[1]);"
        "from arfm.bench.parallel import Task, run_tasks;"
        "from tests.bench.test_parallel import _pid_then_sleep;"
        "run_tasks([Task(p, _pid_then_sleep, (p,)) for p in sys.argv[2:]], 2, progress=False)"
    )
    root = str(Path(__file__).resolve().parents[2])
    parent = subprocess.Popen([sys.executable, "-c", script, root, *map(str, pids)])
    try:
        deadline = time.monotonic() + 60
        while not all(p.exists() and p.read_text() for p in pids):
            assert time.monotonic() < deadline and parent.poll() is None, "the jobs never started"
            time.sleep(0.1)
        children = [int(p.read_text()) for p in pids]
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 30
        alive = children
        while alive and time.monotonic() < deadline:
            time.sleep(0.2)
            alive = [c for c in alive if Path(f"/proc/{c}").exists() and _running(c)]
        assert not alive, f"job processes {alive} outlived their parent"
    finally:
        parent.kill()


def _running(pid: int) -> bool:
    """False for a zombie (ended, not yet reaped by its new parent)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except (FileNotFoundError, IndexError):
        return False
