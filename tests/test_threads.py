"""arfm.threads: thread counts that leave room for the other work on the machine."""

import os
import subprocess
import sys

import pytest

from arfm import threads


@pytest.fixture
def machine(monkeypatch, tmp_path):
    """4 cores, a chosen load average, claims in a private folder, no OMP_NUM_THREADS."""
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(threads, "available_cores", lambda: 4)
    monkeypatch.setattr(threads, "CLAIMS", tmp_path / "claims")
    load = {"value": 0.0}
    monkeypatch.setattr(threads, "running_others", lambda: load["value"])
    return load


def test_the_running_count_leaves_this_process_out(monkeypatch):
    # This process is running while it reads the count; an idle machine shows little else.
    assert threads.running_others(samples=3, interval_s=0.0) >= 0
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        import time

        time.sleep(0.3)
        assert threads.running_others(samples=5) >= 1  # the spinning process is seen
    finally:
        busy.kill()
        busy.wait()


def test_an_idle_machine_gives_every_core_and_a_loaded_one_what_is_left(machine):
    assert threads.choose_threads() == 4
    machine["value"] = 2.2
    assert threads.choose_threads() == 2
    machine["value"] = 7.0
    assert threads.choose_threads() == 1  # never fewer than one


def test_claims_of_live_arfm_processes_count_before_the_load_average_does(machine):
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        threads.CLAIMS.mkdir(parents=True)
        (threads.CLAIMS / str(other.pid)).write_text("3")
        (threads.CLAIMS / "999999999").write_text("4")  # a process that is gone
        assert threads.choose_threads() == 1
        assert not (threads.CLAIMS / "999999999").exists()  # removed on the way
    finally:
        other.kill()
        other.wait()
    assert threads.choose_threads() == 4


def test_an_explicit_count_or_the_environment_wins(machine, monkeypatch):
    machine["value"] = 3.5
    assert threads.choose_threads(3) == 3
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    assert threads.choose_threads() == 2
    with pytest.raises(ValueError, match="threads must be >= 1"):
        threads.choose_threads(0)


def test_configure_sets_torch_and_claims_the_count(machine):
    import torch

    before = torch.get_num_threads()
    try:
        assert threads.configure_threads(2) == 2 and torch.get_num_threads() == 2
        assert (threads.CLAIMS / str(os.getpid())).read_text() == "2"
    finally:
        torch.set_num_threads(before)
