"""Each method is defined once (arfm.objectives.registry) and every entry point reads it."""

import argparse
import typing

import pytest

from arfm.objectives.registry import (
    METHOD_NAMES,
    METHODS,
    PAPER_METHODS,
    get_method,
    method_names,
    plugin_method_error,
)

LEROBOT_METHODS = method_names("lerobot")
PLUGIN_METHODS = method_names("plugin")


def test_every_entry_point_offers_the_registry_s_methods():
    from arfm import config as cfg_io
    from arfm.bench.cli import add_arguments
    from arfm.bench.config import BenchConfig
    from arfm.bench.stages import PipelineConfig
    from arfm.policies.lerobot import cli as plugin_cli
    from arfm.train.config import ObjectiveConfig

    assert method_names() == METHOD_NAMES  # nothing registered beyond the built-in ones
    assert BenchConfig("multitask", "ci", (0,), "o").methods == METHOD_NAMES
    assert set(PipelineConfig().methods) < set(METHOD_NAMES)  # the demo's comparison
    assert set(PAPER_METHODS) < set(METHOD_NAMES)
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--protocol", "multitask"])
    assert cfg_io.build(BenchConfig, args).methods == METHOD_NAMES
    assert PLUGIN_METHODS == ("fm", "rwr", "arfm")
    parser = argparse.ArgumentParser()
    plugin_cli.add_arguments(parser)
    args = parser.parse_args(["src", "dst", "--method", "reinbot"])
    assert plugin_cli.run(args) == 2  # not available inside lerobot-train
    with pytest.raises(
        ValueError, match=r"objective\.method must be one of fm, fm_oracle, rwr, arfm"
    ):
        ObjectiveConfig(method="ppo")
    assert [m for m in METHOD_NAMES if not get_method(m).advantages] == ["fm", "fm_oracle"]
    for name in METHOD_NAMES:
        assert ObjectiveConfig(method=name).build().name == name


def test_the_specs_say_where_a_method_runs():
    assert get_method("fm_oracle").profiles == ("clean", "pauses")
    assert get_method("reinbot").policy == "reinbot" and "reinbot" not in LEROBOT_METHODS
    assert "fm_oracle" in LEROBOT_METHODS and "fm_oracle" not in PLUGIN_METHODS
    assert all(spec.summary for spec in METHODS.values())
    assert get_method("recap").policy == "recap" and "recap" not in LEROBOT_METHODS
    for name, base in (("fm_adv", "fm"), ("arfm_adv", "arfm")):
        # the sampler's methods: train and bench; inside lerobot-train as a resampled dataset
        spec = get_method(name)
        assert dict(spec.data)["sampling"] == "advantage" and name in LEROBOT_METHODS
        assert name not in PLUGIN_METHODS
        told = plugin_method_error("policy.arfm.method", name)
        assert "arfm resample" in told and f"then {base} on DATA-adv" in told
    assert "arfm resample" not in plugin_method_error("--method", "reinbot")
    with pytest.raises(ValueError, match="unknown method 'ppo'; the methods are fm, fm_oracle"):
        get_method("ppo")


def test_the_plugin_section_nests_the_objectives_own_configs():
    """One definition of the solver's and rwr's settings: the plugin's section holds the very
    configs arfm train's --objective.* holds (their defaults are written once, there)."""

    from arfm.policies.lerobot.plugin import PluginObjective
    from arfm.train.config import ObjectiveConfig

    section, objective = (
        typing.get_type_hints(PluginObjective),
        typing.get_type_hints(ObjectiveConfig),
    )
    assert section["solver"] is objective["solver"] and section["rwr"] is objective["rwr"]
    # with LeRobot's solver defaults (lambda auto), as arfm train gives a LeRobot policy
    from arfm.core.settings import LEROBOT_SOLVER

    expected = ObjectiveConfig(method="rwr", solver=LEROBOT_SOLVER)
    assert PluginObjective(method="rwr").objective() == expected
