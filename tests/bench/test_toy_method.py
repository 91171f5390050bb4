"""A method is one objective plus one registry entry: registered, it trains with `arfm train`,
runs in the bench, is planned by the demo and is accepted by the lerobot-train plugin."""

import json

import pytest

from arfm.objectives.registry import METHODS, MethodSpec, register


def _build_toy(objective_config):
    from arfm.objectives.fm import FlowMatching

    return FlowMatching(name="toy")


@pytest.fixture
def toy():
    spec = MethodSpec("toy", "a toy method: uniform weights under its own name", _build_toy)
    register(spec)
    yield spec
    del METHODS["toy"]


def test_a_name_is_registered_once_and_joins_the_defaults(toy):
    from arfm.bench.config import BenchConfig
    from arfm.train.cli import add_arguments

    with pytest.raises(ValueError, match="'toy' is registered already"):
        register(toy)
    assert "toy" in BenchConfig("multitask", "ci", (0,), "o").methods  # every method
    assert "toy" in BenchConfig("continual", "ci", (0,), "o").methods
    import argparse

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert "toy." in " ".join(parser.format_help().split())  # --method's help lists it


@pytest.mark.slow
@pytest.mark.sim
def test_a_registered_method_trains_benches_demos_and_reaches_the_plugin(
    toy, ci_bench_out, tmp_path
):
    from arfm import config as cfg_io
    from arfm.bench.cli import demo_arguments
    from arfm.bench.config import BenchConfig
    from arfm.bench.protocols import run_bench
    from arfm.bench.stages import PipelineConfig, check_pipeline
    from arfm.cli import main
    from arfm.train.checkpoint import CONFIG_FILE, load_config

    out = ci_bench_out("bench")
    data = out / "data" / "tiny"
    # arfm train
    run = tmp_path / "train"
    argv = ["train", "--preset", "tiny", "--method", "toy", "--dataset", str(data)]
    assert main([*argv, "--steps", "2", "--out", str(run), "--progress", "false"]) == 0
    assert load_config(run / CONFIG_FILE).objective.method == "toy"
    assert len((run / "train_log.jsonl").read_text().splitlines()) == 2
    # arfm bench: trained, evaluated and tabulated
    cfg = BenchConfig(
        "multitask", "ci", (0,), str(out), methods=("toy",), workers=1, progress=False
    )
    text = run_bench(cfg).read_text()
    assert "| toy |" in text
    evaluation = out / "eval" / "tiny" / "toy" / "seed0" / "noise0.json"
    assert json.loads(evaluation.read_text())["eval/n_episodes"] > 0
    # arfm demo: its options take it and every stage configuration builds with it
    import argparse

    parser = argparse.ArgumentParser()
    demo_arguments(parser)
    args = parser.parse_args(["--methods", "fm,toy", "--out", str(tmp_path / "demo")])
    demo = cfg_io.build(PipelineConfig, args)
    assert demo.methods == ("fm", "toy")
    check_pipeline(demo, tmp_path / "demo")
    # the lerobot-train plugin's section builds its objective
    from arfm.policies.lerobot.plugin import PluginObjective

    assert PluginObjective(method="toy").objective().build().name == "toy"
