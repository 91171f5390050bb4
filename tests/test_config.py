import argparse
import dataclasses
import json
from dataclasses import dataclass, field

import pytest

from arfm import config as cfg_io
from arfm.train.cli import add_arguments, build_config
from arfm.train.config import TrainConfig
from arfm.train.presets import PRESETS


@dataclass(frozen=True)
class Inner:
    rate: float = 0.5
    """How fast."""
    name: str | None = None
    """An optional name."""


@dataclass(frozen=True)
class Outer:
    inner: Inner = field(default_factory=Inner)
    """Nested."""
    tags: tuple[str, ...] = ()
    """Some tags."""
    on: bool = False
    """A switch."""


def test_field_docs_become_help_and_options_apply():
    parser = argparse.ArgumentParser()
    cfg_io.add_arguments(parser, Outer, Outer())
    assert "How fast." in parser.format_help()
    args = parser.parse_args(
        ["--inner.rate", "2", "--tags", "a,b", "--on", "true", "--inner.name", "none"]
    )
    out = cfg_io.apply_arguments(Outer(), args)
    assert out == Outer(Inner(2.0, None), ("a", "b"), True)
    with pytest.raises(SystemExit):
        parser.parse_args(["--on", "maybe"])


@dataclass(frozen=True)
class Needs:
    where: str
    """A required field."""
    inner: Inner = field(default_factory=Inner)
    """Nested."""
    on: bool = True
    """A switch."""


def test_a_config_with_required_fields_is_built_from_options():
    parser = argparse.ArgumentParser()
    cfg_io.add_arguments(parser, Needs, Needs("x"), required=("where",), extra_help={"on": "Hm."})
    text = parser.format_help()
    assert "A switch. Hm. (default: True)" in text
    assert cfg_io.build(Needs, parser.parse_args(["--where", "a"])) == Needs("a")
    argv = ["--where", "b", "--inner.rate", "3", "--on", "false"]
    built = cfg_io.build(Needs, parser.parse_args(argv))
    assert built == Needs("b", Inner(3.0), False)
    # A boolean option without a value means true; with one, that value.
    assert cfg_io.build(Needs, parser.parse_args(["--where", "c", "--on"])).on is True
    assert cfg_io.build(Needs, parser.parse_args(["--where", "c", "--on", "false"])).on is False
    with pytest.raises(SystemExit):  # --where is required
        parser.parse_args([])


def test_every_preset_round_trips_through_json():
    for preset in PRESETS.values():
        assert cfg_io.from_dict(TrainConfig, cfg_io.to_dict(preset)) == preset


def test_unknown_keys_in_saved_configs_are_refused():
    data = cfg_io.to_dict(TrainConfig())
    data["optim"]["learning_rate"] = 1.0
    with pytest.raises(ValueError, match="learning_rate"):
        cfg_io.from_dict(TrainConfig, data)


def test_a_saved_config_of_the_wrong_shape_is_a_value_error_naming_the_section():
    data = cfg_io.to_dict(TrainConfig())
    with pytest.raises(ValueError, match="TrainConfig: expected a JSON object, got list"):
        cfg_io.from_dict(TrainConfig, [1])
    with pytest.raises(ValueError, match="RunConfig: expected a JSON object, got list"):
        cfg_io.from_dict(TrainConfig, {**data, "run": [1]})
    with pytest.raises(ValueError, match=r"RunConfig: .*'<' not supported"):  # met by a check
        cfg_io.from_dict(TrainConfig, {**data, "run": {**data["run"], "steps": "abc"}})
    tasks = {**data["data"], "tasks": 3}
    with pytest.raises(ValueError, match=r"DataConfig.tasks: expected a list, got 3"):
        cfg_io.from_dict(TrainConfig, {**data, "data": tasks})


def test_train_cli_shortcuts_and_dotted_options_override_the_preset():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(
        ["--preset", "tiny", "--steps", "7", "--seed", "3", "--method", "rwr",
         "--objective.solver.lam", "0.05", "--optim.ema_decay", "0.99", "--tasks", "a,b"]
    )  # fmt: skip
    cfg = build_config(args)
    assert (cfg.run.steps, cfg.run.seed, cfg.objective.method) == (7, 3, "rwr")
    assert cfg.objective.solver.lam == 0.05 and cfg.optim.ema_decay == 0.99
    assert cfg.data.tasks == ("a", "b") and cfg.policy == PRESETS["tiny"].policy
    help_text = parser.format_help()
    common, full = help_text.split("all options")
    assert "--objective.solver.lam FLOAT|{auto}, --lam FLOAT|{auto}" in common
    assert "--objective.solver.lam" not in full
    assert "--optim.lr" in help_text and "Peak learning rate" in help_text


def test_invalid_values_are_refused_at_construction(capsys):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    for argv in (["--steps", "0"], ["--objective.solver.lam", "-1"], ["--batch_size", "0"]):
        with pytest.raises(ValueError):
            build_config(parser.parse_args(["--preset", "tiny", *argv]))
    with pytest.raises(SystemExit):  # an unknown preset: the parser names the presets
        parser.parse_args(["--preset", "huge"])
    assert "--preset: 'huge' is not one of tiny, demo, bench" in capsys.readouterr().err


def test_a_conditioned_baseline_is_refused_with_advantage_sampling():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    for method, fitted in (("recap", "indicator thresholds"), ("reinbot", "return normalisation")):
        argv = ["--preset", "tiny", "--method", method, "--data.sampling", "advantage"]
        with pytest.raises(ValueError, match=f"fits its .*{fitted}.*--data.sampling uniform"):
            build_config(parser.parse_args(argv))
        assert build_config(parser.parse_args(argv[:4])).objective.method == method
    fm = build_config(parser.parse_args(["--preset", "tiny", "--method", "fm", *argv[4:]]))
    assert fm.data.sampling == "advantage"


def test_flat_objective_fields_are_refused_by_name_in_a_file_and_on_the_command_line(capsys):
    saved = cfg_io.to_dict(TrainConfig())
    saved["objective"].update(rwr_beta=0.25)
    with pytest.raises(ValueError, match="unknown ObjectiveConfig fields: rwr_beta"):
        cfg_io.from_dict(TrainConfig, saved)
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    with pytest.raises(SystemExit):
        parser.parse_args(["--objective.rwr_beta", "0.25"])
    assert "--objective.rwr_beta" in capsys.readouterr().err
    new = build_config(
        parser.parse_args(
            ["--objective.rwr.beta", "0.25", "--objective.arfm.paper_exp_energy", "true"]
        )
    )
    assert new.objective.rwr.beta == 0.25 and new.objective.arfm.paper_exp_energy


def test_the_policy_to_train_is_policy_type_as_in_lerobot_train():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    new = build_config(parser.parse_args(["--policy.type", "lerobot:pi05", "--lerobot.tiny", "1"]))
    assert new.lerobot.kind == "pi05" and new.policy_name == "lerobot:pi05"
    with pytest.raises(SystemExit):  # a prefix of several options is not one of them
        parser.parse_args(["--policy", "lerobot:pi05"])
    assert build_config(parser.parse_args(["--policy.type", "pi0_mini"])).lerobot.kind == ""


def test_train_help_shows_the_values_of_the_preset_it_is_asked_about(capsys):
    from arfm.cli import main
    from arfm.train.presets import get_preset

    shown = {}
    for preset in ("tiny", "bench"):
        with pytest.raises(SystemExit):
            main(["train", "--preset", preset, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        shown[preset] = text
        assert f"preset {preset}'s values" in text
        steps, lr = get_preset(preset).run.steps, get_preset(preset).optim.lr
        assert f"Optimisation steps. (default: {steps})" in text
        assert f"--optim.lr FLOAT Peak learning rate. (default: {lr})" in text
    assert get_preset("tiny").run.steps != get_preset("bench").run.steps


def test_config_path_replays_a_saved_run_with_the_options_given_on_top(tmp_path):
    from arfm.train.checkpoint import CONFIG_FILE, save_config

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    saved = build_config(
        parser.parse_args(["--preset", "tiny", "--method", "rwr", "--optim.lr", "3e-4"])
    )
    save_config(tmp_path / CONFIG_FILE, saved)
    for path in (tmp_path / CONFIG_FILE, tmp_path):  # the file or the run folder
        again = build_config(parser.parse_args(["--config_path", str(path)]))
        assert again == saved
    moved = build_config(parser.parse_args(["--config_path", str(tmp_path), "--run.seed", "7"]))
    assert moved == dataclasses.replace(saved, run=dataclasses.replace(saved.run, seed=7))
    with pytest.raises(ValueError, match="--preset or --config_path, not both"):
        build_config(parser.parse_args(["--config_path", str(tmp_path), "--preset", "tiny"]))
    with pytest.raises(FileNotFoundError, match="no such file"):
        build_config(parser.parse_args(["--config_path", str(tmp_path / "nope")]))
    broken = cfg_io.to_dict(saved)
    broken["optim"]["learning_rate"] = 1.0
    (tmp_path / "bad.json").write_text(json.dumps(broken))
    with pytest.raises(ValueError, match=r"bad.json: unknown OptimConfig fields: learning_rate"):
        build_config(parser.parse_args(["--config_path", str(tmp_path / "bad.json")]))


def test_a_union_option_says_what_it_takes_and_optim_betas_are_checked():
    import argparse
    from typing import Literal

    from arfm.train.config import OptimConfig

    parse, _ = cfg_io.leaf_parser(float | Literal["auto"])
    assert parse("auto") == "auto" and parse("2.5") == 2.5
    with pytest.raises(argparse.ArgumentTypeError, match=r"'abc' is not a number or auto$"):
        parse("abc")
    optional, _ = cfg_io.leaf_parser(float | Literal["auto"] | None)
    assert optional("none") is None
    with pytest.raises(argparse.ArgumentTypeError, match="'abc' is not a number or auto or none"):
        optional("abc")
    with pytest.raises(ValueError, match=r"optim\.beta1 must be in \[0, 1\), got 1\.5"):
        OptimConfig(beta1=1.5)
