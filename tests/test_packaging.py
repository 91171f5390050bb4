"""arfm installs beside LeRobot: compatible ranges, the simulator in the bench extra, and the
labeller, `arfm train` and the lerobot-train plugin working without it."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parent.parent
SIMULATOR = ("metaworld", "mujoco")
# As if the bench extra were not installed: an import of either raises ImportError.
BLOCK = "import sys\nfor name in ('metaworld', 'mujoco'):\n    sys.modules[name] = None\n"


def python(code: str, tmp_path: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, HF_HUB_OFFLINE="1", PYTHONPATH=str(ROOT / "src"))
    return subprocess.run(
        [sys.executable, "-c", BLOCK + code], capture_output=True, text=True, env=env,
        cwd=tmp_path, timeout=600,
    )  # fmt: skip


def project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def locked() -> dict[str, str]:
    lines = (ROOT / "requirements.lock").read_text().splitlines()
    pins = (line.split("==") for line in lines if line and not line.startswith("#"))
    return {name.lower(): version for name, version in pins}


def test_dependencies_are_ranges_the_lock_satisfies_and_the_simulator_is_an_extra():
    deps = [Requirement(d) for d in project()["dependencies"]]
    extras = {k: [Requirement(d) for d in v] for k, v in project()["optional-dependencies"].items()}
    assert not any(str(s).startswith("==") for r in deps for s in r.specifier), deps
    assert {r.name for r in deps}.isdisjoint(SIMULATOR)
    assert {r.name for r in extras["bench"]} >= set(SIMULATOR)
    lerobot = next(r for r in deps if r.name == "lerobot")
    assert lerobot.specifier.contains("0.6.1") and not lerobot.specifier.contains("0.7.0")
    # What lerobot[metaworld] pins is allowed (the README says why MuJoCo stays exact).
    metaworld = next(r for r in extras["bench"] if r.name == "metaworld")
    assert metaworld.specifier.contains("3.0.0") and metaworld.specifier.contains("3.1.1")
    # make installs exactly the lock, and the lock satisfies every range.
    lock = locked()
    for r in deps + [r for v in extras.values() for r in v if r.name != "arfm"]:
        assert r.specifier.contains(lock[r.name.lower()]), (r, lock[r.name.lower()])
    makefile = (ROOT / "Makefile").read_text()
    installs = re.findall(
        r'(uv pip|-m pip) install .*-c requirements\.lock -e "\.\[bench,dev\]"', makefile
    )
    assert sorted(installs) == ["-m pip", "uv pip"], installs  # uv, and pip when uv cannot
    assert '"{root}[bench,dev]"' in (ROOT / "tools" / "lock_requirements.py").read_text()


@pytest.mark.slow
def test_labeller_training_and_plugin_need_no_simulator(tmp_path):
    proc = python(
        "import arfm.rewards.labeller, arfm.rewards.cli, arfm.train.loop, arfm.train.cli\n"
        "import arfm.policies.lerobot.cli, arfm.policies.lerobot.plugin\n"
        "import arfm.policies.lerobot.plugin.modeling_arfm\n"
        "import arfm.policies.lerobot.plugin.processor_arfm\n"
        "from arfm.cli import main\n"
        "for command in ('label', 'train', 'lerobot-plugin'):\n"
        "    try:\n"
        "        main([command, '--help'])\n"
        "    except SystemExit as stop:\n"
        "        assert stop.code == 0, (command, stop.code)\n"
        "print('envs imported:', sorted(m for m in sys.modules if m.startswith('arfm.envs')))\n",
        tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "usage: arfm label" in proc.stdout and "usage: arfm train" in proc.stdout
    assert "envs imported: []" in proc.stdout


def test_simulator_commands_name_the_bench_extra(tmp_path):
    out = tmp_path / "data"
    proc = python(
        "from arfm.cli import main\n"
        f"print([main(a) for a in (['collect', '--suite', 'tiny', '--out', {str(out)!r}],\n"
        "    ['eval', '--reference', 'expert', '--out', 'r.json'], ['demo'],\n"
        "    ['bench', '--protocol', 'multitask'])])\n",
        tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip() == "[2, 2, 2, 2]"
    for command in ("collect", "eval", "demo", "bench"):
        assert (
            f"arfm {command}: error: this command runs the embedded Meta-World benchmark, whose "
            "simulator is not installed (metaworld, mujoco): pip install 'arfm[bench]'"
        ) in proc.stderr
    assert not out.exists()
