"""Test-wide settings: fully offline, CPU rendering, deterministic threads."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
# One thread count for every test, whatever else loads the machine (arfm.threads would adapt to
# the load; a resumed run must run with the thread count of the run it compares with): the
# OMP_NUM_THREADS pytest was started with, else the machine's cores shared out among
# pytest-xdist's workers. The workers inherit the environment of the controlling process, which
# loads this file first: it passes on what the user gave, so that a worker does not take the
# controller's whole-machine count for the user's.
os.environ.setdefault("ARFM_TESTS_GIVEN_OMP_NUM_THREADS", os.environ.get("OMP_NUM_THREADS", ""))
os.environ["OMP_NUM_THREADS"] = os.environ["ARFM_TESTS_GIVEN_OMP_NUM_THREADS"] or str(
    max(1, len(os.sched_getaffinity(0)) // int(os.getenv("PYTEST_XDIST_WORKER_COUNT", "1")))
)

import pytest
import torch


@pytest.fixture(autouse=True)
def _seed_everything():
    torch.manual_seed(0)
    yield


def pytest_configure(config):
    # pytest-xdist's marker, for a run without it (pytest -p no:xdist) under --strict-markers
    config.addinivalue_line("markers", "xdist_group(name): run in the worker of this group")


@pytest.hookimpl(tryfirst=True)  # before pytest-xdist reads the groups
def pytest_collection_modifyitems(config, items):
    # The tests on the `ci` bench's collected dataset (tests/bench/conftest.py) run in one
    # worker (make test: --dist loadgroup), which collects and labels it once for all of them.
    for item in items:
        if "_ci_tiny_data" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group("ci-tiny-data"))
    if torch.cuda.is_available():
        return
    skip_gpu = pytest.mark.skip(reason="needs a CUDA device")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip_gpu)


@pytest.fixture(scope="session")
def camera_dataset(tmp_path_factory):
    """A labelled Meta-World-like LeRobotDataset with two 32-px cameras (4 episodes of 12
    frames), for the LeRobot policies, which need images. Read-only: copy it to change it."""
    from tests.synthetic import make_metaworld_like, write_synthetic_labels

    root = make_metaworld_like(
        tmp_path_factory.mktemp("cameras") / "ds", episodes=4, length=12, image_size=32
    )
    write_synthetic_labels(root)
    return root


@pytest.fixture(scope="session")
def so100_dataset(tmp_path_factory):
    """An SO-100-style LeRobotDataset (tests/foreign_robots.py: 4 episodes of 30-34 frames at
    30 fps, cameras front and wrist of 40 px, 6-dim state and action, the gripper in [0, 100],
    no success column). Read-only: copy it to change it (labelling writes into its root)."""
    from tests.foreign_robots import so100_like

    return so100_like(tmp_path_factory.mktemp("so100") / "ds")


@pytest.fixture(scope="session")
def aloha_dataset(tmp_path_factory):
    """A bimanual ALOHA-style LeRobotDataset (tests/foreign_robots.py: 4 episodes of 30-34 frames
    at 50 fps, cameras cam_high, cam_left_wrist and cam_right_wrist of 40 px, 14-dim state and
    action, a next.success column, episode 2 failed). Read-only: copy it to change it."""
    from tests.foreign_robots import aloha_like

    return aloha_like(tmp_path_factory.mktemp("aloha") / "ds")
