"""The plugin's defaults for LeRobot policies (lambda auto) and its weighting warning."""

from __future__ import annotations

import json
import logging
from types import SimpleNamespace

import pytest

from arfm.core.settings import LEROBOT_SOLVER, AlphaSolverConfig

pytestmark = pytest.mark.lerobot


def test_lerobot_routes_default_to_lam_auto(tmp_path):
    from arfm.cli import main
    from arfm.policies.lerobot.cli import PluginOptions
    from arfm.policies.lerobot.plugin import PluginObjective

    assert LEROBOT_SOLVER.lam == "auto" and AlphaSolverConfig().lam == 5e-4  # pi0_mini's
    assert PluginObjective().solver == LEROBOT_SOLVER
    assert PluginOptions().lam == "auto"
    src = tmp_path / "pi0_base"
    src.mkdir()
    (src / "config.json").write_text(json.dumps({"type": "pi0"}))
    (src / "model.safetensors").write_bytes(b"weights")
    labels = tmp_path / "data"
    labels.mkdir()
    (labels / "arfm_labels.parquet").write_bytes(b"")
    assert main(["lerobot-plugin", str(src), str(tmp_path / "dst"), "--labels", str(labels)]) == 0
    config = json.loads((tmp_path / "dst" / "config.json").read_text())
    assert config["arfm"]["solver"]["lam"] == "auto"
    argv = ["lerobot-plugin", str(src), str(tmp_path / "n"), "--labels", str(labels), "--lam", "2"]
    assert main(argv) == 0
    assert json.loads((tmp_path / "n" / "config.json").read_text())["arfm"]["solver"]["lam"] == 2


def watched(method="arfm", lam=5e-4):
    """What the plugin's _watch reads of a policy: its config's section and the monitor state."""
    arfm = SimpleNamespace(method=method, solver=AlphaSolverConfig(lam=lam))
    return SimpleNamespace(
        config=SimpleNamespace(arfm=arfm), _arfm_monitor=None, _arfm_warned=set()
    )


def test_the_plugin_warns_once_per_condition_through_logging(caplog):
    from arfm.policies.lerobot.plugin.modeling_arfm import _ArfmForward

    policy = watched()
    with caplog.at_level(logging.WARNING, logger="arfm.policies.lerobot.plugin.modeling_arfm"):
        for _ in range(49):  # one short of the monitor's 50-step window
            _ArfmForward._watch(policy, {"arfm_alpha": 0.01, "arfm_ess_frac": 0.99})
        assert caplog.records == []
        for _ in range(200):
            _ArfmForward._watch(policy, {"arfm_alpha": 0.01, "arfm_ess_frac": 0.99})
        (record,) = caplog.records
        message = record.getMessage()
        assert message.startswith("arfm: training steps 1-50: ARFM is plain flow matching")
        assert "Fix: --policy.arfm.solver.lam=auto, or a larger λ" in message
        # Off the floor and back again: a second episode, but the plugin said it already.
        for alpha in [0.7] * 50 + [0.01] * 50:
            _ArfmForward._watch(policy, {"arfm_alpha": alpha, "arfm_ess_frac": 0.99})
        assert len(policy._arfm_monitor.episodes) == 2 and len(caplog.records) == 1
