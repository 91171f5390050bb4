"""The sampling protocol: its arms, their training settings, and a tiny run end to end."""

import json
import re
from pathlib import Path

import pytest

from arfm.bench import sampling
from arfm.bench.config import BenchConfig
from arfm.bench.protocols import plan, run_bench
from arfm.bench.stages import PipelineConfig, train_config


def test_the_plan_has_every_arm_and_the_references_keep_the_other_protocols_names():
    cfg = BenchConfig(protocol="sampling", preset="state-go", seeds=(0, 1, 2), out="nowhere")
    assert cfg.suites == ("goal",) and cfg.noise == (0.0, 0.2)
    names = [d.name for d in sampling.draws()]
    assert names[:4] == ["fm", "fm_oracle", "rwr", "arfm"]  # the perturbation runs' folders
    assert set(names[4:]) == {
        "fm-sample-episode-T0.25", "fm-sample-episode-T0.5", "fm-sample-episode-T1",
        "fm_adv", "arfm_adv", "recap",
    }  # fmt: skip
    items = [i["what"] for i in plan(cfg)]
    for name in names:
        for seed in (0, 1, 2):
            assert f"train goal {name} seed {seed}" in items
            assert f"eval goal {name} seed {seed} noise 0.2" in items


def test_methods_split_the_arms_between_processes():
    def names(methods):
        cfg = BenchConfig(protocol="sampling", preset="state-go", out="x", methods=methods)
        return cfg.names

    fm = names(("fm",))
    assert fm == ["fm", "fm-sample-episode-T0.25", "fm-sample-episode-T0.5", "fm-sample-episode-T1"]
    rest = names(("fm_oracle", "rwr", "arfm", "fm_adv", "arfm_adv", "recap"))
    assert set(rest) == {"fm_oracle", "rwr", "arfm", "fm_adv", "arfm_adv", "recap"}
    assert sorted(fm + rest) == sorted(names(()))  # disjoint methods: every arm once
    ablation = BenchConfig(protocol="ablation", preset="state-go", out="x", methods=("rwr",))
    assert ablation.names == ["rwr"]


def test_arms_run_the_named_runs_first_and_unknown_names_are_refused_with_the_list():
    arms = ("fm-sample-episode-T0.5", "arfm_adv")
    cfg = BenchConfig(protocol="sampling", preset="state-go", seeds=(0, 1), out="x", arms=arms)
    assert cfg.names == list(arms)
    trained = [i["what"] for i in plan(cfg) if i["what"].startswith("train")]
    assert trained == [f"train goal {a} seed {s}" for a in arms for s in (0, 1)]
    told = "--arms: fm-sample not among the sampling runs of these --methods: fm, fm-sample-ep"
    with pytest.raises(ValueError, match=re.escape(told)):
        BenchConfig(protocol="sampling", preset="state-go", out="x", methods=("fm",),
                    arms=("fm-sample",))  # fmt: skip
    with pytest.raises(ValueError, match="arfm_adv not among"):  # not of --methods
        BenchConfig(protocol="sampling", preset="state-go", out="x", methods=("fm",),
                    arms=("arfm_adv",))  # fmt: skip
    few = BenchConfig(protocol="fewshot", preset="state-lgo", out="x", arms=("rwr-k10",))
    assert few.names == ["rwr-k10"]
    with pytest.raises(ValueError, match="not an option of --protocol continual"):
        BenchConfig(protocol="continual", preset="ci", out="x", arms=("fm",))


def test_the_suite_of_a_one_suite_protocol_can_be_chosen_among_the_presets():
    cfg = BenchConfig(protocol="sampling", preset="state-go", out="x", suite="object")
    assert cfg.suites == ("object",)
    with pytest.raises(ValueError, match="preset state-go has the suites goal, object"):
        BenchConfig(protocol="sampling", preset="state-go", out="x", suite="long")
    one = BenchConfig(protocol="perturbation", preset="state-go", out="x", suite="object")
    assert one.suites == ("object",)  # a suite at a time
    assert BenchConfig(protocol="perturbation", preset="state-go", out="x").suites == (
        "goal", "object",
    )  # fmt: skip
    few = BenchConfig(protocol="fewshot", preset="state-lgo", out="x")
    assert few.suites == ("long",)  # the preset's few-shot suite, unless --suite says another
    assert BenchConfig(protocol="fewshot", preset="state-lgo", out="x", suite="goal").suites == (
        "goal",
    )
    with pytest.raises(ValueError, match="preset state-lgo has the suites long, goal, object"):
        BenchConfig(protocol="fewshot", preset="state-lgo", out="x", suite="mt10")
    with pytest.raises(ValueError, match="not an option of --protocol continual"):
        BenchConfig(protocol="continual", preset="state-lgo", out="x", suite="goal")


def test_an_arm_sets_only_how_frames_are_drawn():
    base = PipelineConfig()
    by = {d.name: d for d in sampling.draws()}
    ref = train_config(by["rwr"].configure(base), "d", "rwr", "o")
    assert ref == train_config(base, "d", "rwr", "o")  # a reference trains as elsewhere
    data = train_config(by["fm-sample-episode-T0.5"].configure(base), "d", "fm", "o").data
    assert (data.sampling, data.sampling_unit, data.sampling_temperature) == (
        "advantage", "episode", 0.5,
    )  # fmt: skip
    own = train_config(by["arfm_adv"].configure(base), "d", "arfm_adv", "o").data
    assert (own.sampling, own.sampling_unit, own.sampling_temperature) == (
        "advantage", "episode", "auto",
    )  # fmt: skip
    assert own.batch_size == data.batch_size == ref.data.batch_size
    assert by["arfm_adv"].setting_text == "advantage sampling, episode unit, T auto"
    assert by["fm-sample-episode-T0.5"].setting_text == "advantage sampling, episode unit, T = 0.5"
    assert by["rwr"].setting_text == "uniform batches (reference)"
    recap = train_config(by["recap"].configure(base), "d", "recap", "o")
    assert recap.data == ref.data and recap.objective.method == "recap"
    assert by["recap"].setting_text == "uniform batches, conditioned on the improvement indicator"


def _result(successes):
    return {"eval/tasks": {"t": {"successes": successes}}}


def test_the_table_gives_the_gap_each_arm_closes():
    results = {
        "fm": {"0": {0: _result([1, 0, 0, 0])}},
        "fm_oracle": {"0": {0: _result([1, 1, 1, 0])}},
        "fm-sample-episode-T1": {"0": {0: _result([1, 1, 0, 0])}},
    }
    means = {"train/sampled_frac": 0.4, "train/sampling_temperature": 1.0}
    summaries = {"fm-sample-episode-T1": [{"means": means}]}
    text = sampling.sampling_table(results, summaries)
    row = next(r for r in text.splitlines() if r.startswith("| fm-sample-episode-T1 |"))
    # (50 - 25) / (75 - 25) = 0.5 at sigma 0; nothing at 0.2; ESS/B not logged; share 0.4; T 1
    assert "advantage sampling, episode unit, T = 1" in row
    assert row.endswith("| +0.50 | – | – | 0.4 | 1 |")


def test_the_gap_closed_compares_the_seeds_all_three_hold():
    # The arm has seed 0 only, where it scored as fm did: it closed nothing, whatever fm's and
    # the oracle's seed 1 (a partial run).
    results = {
        "fm": {"0": {0: _result([1, 0, 0, 0]), 1: _result([0, 0, 0, 0])}},
        "fm_oracle": {"0": {0: _result([1, 1, 1, 0]), 1: _result([1, 1, 1, 1])}},
        "fm_adv": {"0": {0: _result([1, 0, 0, 0])}},
    }
    assert sampling.gap_closed_at(results, "fm_adv", 0.0) == 0.0
    results["fm_adv"]["0"][1] = _result([1, 1, 1, 1])  # seed 1 in: (5/8 - 1/8) / (7/8 - 1/8)
    assert sampling.gap_closed_at(results, "fm_adv", 0.0) == pytest.approx(2 / 3)
    assert sampling.gap_closed_at(results, "fm_adv", 0.2) is None  # not evaluated there
    results["fm_oracle"]["0"] = results["fm"]["0"]
    assert sampling.gap_closed_at(results, "fm_adv", 0.0) is None  # no gap to close


def test_the_differences_compare_every_arm_with_fm_and_ask_the_protocols_questions():
    names = [d.name for d in sampling.draws()]
    pairs = sampling.comparisons(names)
    assert pairs[: len(names) - 1] == [(n, "fm") for n in names if n != "fm"]
    assert pairs[len(names) - 1 :] == [
        ("fm_adv", "arfm"), ("fm_adv", "fm-sample-episode-T0.25"),
        ("fm_adv", "fm-sample-episode-T0.5"), ("fm_adv", "fm-sample-episode-T1"),
        ("arfm_adv", "fm_adv"), ("recap", "fm_adv"), ("arfm", "rwr"),
    ]  # fmt: skip
    # arms that did not run are in no pair; without fm only the questions remain
    assert sampling.comparisons(["fm_adv", "arfm", "rwr"]) == [("fm_adv", "arfm"), ("arfm", "rwr")]


def test_the_report_gives_each_arms_difference_from_fm_over_both_noise_levels(tmp_path):
    from arfm.bench.report import points, seed_cells
    from arfm.eval.metrics import (
        newcombe_interval,
        paired_state_bootstrap_difference,
        seed_bootstrap_difference,
    )

    cfg = BenchConfig(
        protocol="sampling", preset="ci", seeds=(0, 1), out=str(tmp_path),
        methods=("fm", "fm_adv"),
    )  # fmt: skip
    results = {
        "tiny": {
            "fm": {"0": {0: _result([1, 0, 0, 0]), 1: _result([0, 0, 0, 0])},
                   "0.2": {0: _result([0, 0, 0, 0]), 1: _result([1, 0, 0, 0])}},
            "fm_adv": {"0": {0: _result([1, 1, 1, 0]), 1: _result([1, 1, 0, 0])},
                       "0.2": {0: _result([1, 1, 0, 0]), 1: _result([1, 1, 1, 1])}},
        }
    }  # fmt: skip
    text = sampling.Sampling().tables(cfg, results)
    row = next(r for r in text.splitlines() if r.startswith("| σ ∈ {0, 0.2} | fm_adv − fm |"))
    a = seed_cells(results, ["tiny"], "fm_adv", ["0", "0.2"], [0, 1])
    b = seed_cells(results, ["tiny"], "fm", ["0", "0.2"], [0, 1])
    assert (a, b) == ([(5, 8), (6, 8)], [(1, 8), (1, 8)])
    _, low, high = seed_bootstrap_difference(a, b)
    # (11 - 2) / 16 = +56.25 points (+56.3, halves away from zero), paired seed bootstrap
    assert row.startswith("| σ ∈ {0, 0.2} | fm_adv − fm | +56.3 |")
    assert f"| [{points(low)}, {points(high)}] | [" in row
    # paired over seeds and states: the episode vectors, state j of seed k in both
    ea = [[1, 0, 0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 1, 0, 0, 0]]
    fa = [[1, 1, 1, 0, 1, 1, 0, 0], [1, 1, 0, 0, 1, 1, 1, 1]]
    _, p_low, p_high = paired_state_bootstrap_difference(fa, ea)
    assert row.endswith(f"| [{points(p_low)}, {points(p_high)}] | 2 |")
    # episodes independent: Newcombe's interval on 11/16 against 2/16
    n_low, n_high = newcombe_interval(11, 16, 2, 16)
    assert f"| +56.3 | [{points(n_low)}, {points(n_high)}] |" in row


@pytest.mark.slow
@pytest.mark.sim
def test_a_tiny_sampling_bench_runs_and_logs_the_sampled_share(tmp_path, monkeypatch, ci_bench_out):
    monkeypatch.setattr(sampling, "TEMPERATURES", (1.0,))
    cfg = BenchConfig(
        protocol="sampling", preset="ci", seeds=(0,), out=str(ci_bench_out("s")),
        progress=False, workers=1,
    )  # fmt: skip
    text = run_bench(cfg).read_text()
    for d in sampling.draws():
        assert f"| {d.name} |" in text
    # a run of some arms writes the whole protocol's tables, the others' cells missing
    import dataclasses

    one = dataclasses.replace(cfg, out=str(ci_bench_out("one")), arms=("fm-sample-episode-T1",))
    partial = run_bench(one).read_text()
    assert "| fm-sample-episode-T1 |" in partial and "| arfm_adv |" in partial
    assert "Partial run" in partial
    assert (tmp_path / "s" / "sampling.png").stat().st_size > 0
    log = tmp_path / "s" / "runs" / "tiny" / "fm-sample-episode-T1" / "seed0" / "train_log.jsonl"
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    assert all(0 < r["train/sampled_frac"] < 1 for r in rows)
    # the units' summaries record their step time and machine, which the report counts
    summary = json.loads(
        (tmp_path / "s" / "eval" / "tiny" / "fm" / "seed0" / "train_summary.json").read_text()
    )
    assert summary["train_seconds"] > 0 and summary["machine"]["cores"] >= 1
    assert f"{len(sampling.draws())} trainings of 6 steps" in text
    assert "Machine: " in text and "not recorded" not in text
    uniform = tmp_path / "s" / "runs" / "tiny" / "fm" / "seed0" / "train_log.jsonl"
    assert "train/sampled_frac" not in json.loads(uniform.read_text().splitlines()[0])
    # the table's T is the temperature the sampler drew with (fixed here), – for uniform batches
    table = text.split("## Where the quality signal enters")[1].split("\n\n")[2]
    assert table.splitlines()[0].endswith("| sampled share | T |")
    assert next(r for r in table.splitlines() if r.startswith("| fm-sample-episode-T1 |")).endswith(
        "| 1 |"
    )
    assert next(r for r in table.splitlines() if r.startswith("| fm |")).endswith("| – | – |")


def test_report_only_with_arms_tables_those_arms_alone(tmp_path, capsys):
    import argparse

    from arfm.bench import cli
    from arfm.bench.layout import eval_path

    for arm, k in (("fm", 1), ("fm_adv", 3)):
        for sigma in sampling.NOISE:
            path = eval_path(tmp_path, "tiny", arm, 0, sigma)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(_result([1] * k + [0] * (4 - k))))

    def report(*extra):
        parser = argparse.ArgumentParser()
        cli.add_arguments(parser)
        argv = ["--protocol", "sampling", "--preset", "ci", "--seeds", "0", "--out", str(tmp_path)]
        assert cli.run(parser.parse_args([*argv, "--report_only", "true", *extra])) == 0
        return (tmp_path / "tables.md").read_text()

    whole = report()
    assert "| fm-sample-episode-T1 |" in whole and "Partial run" in whole
    chosen = report("--arms", "fm,fm_adv")
    assert "| fm |" in chosen and "| fm_adv |" in chosen and "Partial run" not in chosen
    assert "| fm-sample-episode-T1 |" not in chosen and "| recap |" not in chosen
    assert "| σ ∈ {0, 0.2} | fm_adv − fm | +50.0 |" in chosen  # 6/8 − 2/8
    config = json.loads((tmp_path / "results.json").read_text())["config"]
    assert config["arms"] == ["fm", "fm_adv"]  # so that the results page rebuilds the same
    # the protocols whose tables are of every unit refuse it, naming why
    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    argv = ["--protocol", "perturbation", "--preset", "ci", "--out", str(tmp_path)]
    assert cli.run(parser.parse_args([*argv, "--report_only", "true", "--arms", "fm"])) == 2
    assert "the perturbation tables are of the whole protocol" in capsys.readouterr().err


def test_keep_copies_what_the_tables_read_and_the_copy_rebuilds_them(tmp_path, capsys):
    import argparse

    from arfm.bench import cli
    from arfm.bench.layout import eval_path, summary_path

    out, kept = tmp_path / "out", tmp_path / "kept"
    for arm, k in (("fm", 1), ("fm_adv", 3)):
        for sigma in sampling.NOISE:
            path = eval_path(out, "tiny", arm, 0, sigma)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(_result([1] * k + [0] * (4 - k))))
        summary = {"steps": 6, "means": {}, "seconds_per_step_median": 0.25, "train_seconds": 1.5}
        summary_path(out, "tiny", arm, 0).write_text(json.dumps(summary))
    (out / "eval" / "tiny" / "labels.json").write_text('{"reward": "default"}')
    checkpoint = out / "runs" / "tiny" / "fm" / "seed0" / "model.safetensors"
    checkpoint.parent.mkdir(parents=True)
    checkpoint.write_bytes(b"weights")

    def bench(*argv):
        parser = argparse.ArgumentParser()
        cli.add_arguments(parser)
        base = ["--protocol", "sampling", "--preset", "ci", "--seeds", "0", "--arms", "fm,fm_adv"]
        return cli.run(parser.parse_args([*base, "--report_only", "true", *argv]))

    assert bench("--out", str(out), "--keep", str(kept)) == 0
    copied = sorted(p.relative_to(kept) for p in kept.rglob("*") if p.is_file())
    wanted = sorted(p.relative_to(out) for p in (out / "eval").rglob("*") if p.is_file())
    assert set(wanted) < set(copied) and not (kept / "runs").exists()  # no checkpoint
    assert set(copied) - set(wanted) == {
        Path(n) for n in ("tables.md", "results.json", "sampling.png")
    }
    for rel in wanted:
        assert (kept / rel).read_bytes() == (out / rel).read_bytes()
    tables = (kept / "tables.md").read_text()
    assert "| σ ∈ {0, 0.2} | fm_adv − fm | +50.0 |" in tables
    assert f"--out {kept}" in tables  # the recorded command rebuilds the copy in place
    assert bench("--out", str(kept)) == 0
    assert (kept / "tables.md").read_text() == tables
    assert bench("--out", str(out), "--keep", str(out)) == 2
    assert "is the bench's --out" in capsys.readouterr().err
    # after a run of some --arms the tables are of the whole protocol, and so is the copy
    from arfm.bench.protocols import keep_results

    cfg = BenchConfig("sampling", "ci", (0,), str(out), arms=("fm",), progress=False)
    keep_results(cfg, tmp_path / "whole", arms=False)
    assert (tmp_path / "whole" / "eval" / "tiny" / "fm_adv" / "seed0" / "noise0.json").is_file()
    keep_results(cfg, tmp_path / "fm", arms=True)
    assert not (tmp_path / "fm" / "eval" / "tiny" / "fm_adv").exists()


def test_keeping_one_seed_or_arm_at_a_time_adds_it_to_the_kept_tables(tmp_path):
    from arfm.bench.layout import eval_path
    from arfm.bench.protocols import check_keep, keep_results

    out, kept = tmp_path / "out", tmp_path / "kept"
    for arm, seed, k in (("fm", 0, 1), ("fm_adv", 0, 3), ("fm", 1, 2), ("fm_oracle", 1, 4)):
        for sigma in sampling.NOISE:
            path = eval_path(out, "tiny", arm, seed, sigma)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(_result([1] * k + [0] * (4 - k))))

    def recorded():
        data = json.loads((kept / "results.json").read_text())
        return data["config"], data["pooled"]["tiny"]

    # the kept tables are of fm and fm_adv, seed 0
    keep_results(BenchConfig("sampling", "ci", (0,), str(out), arms=("fm", "fm_adv")), kept, True)
    config, pooled = recorded()
    assert config["seeds"] == [0] and config["arms"] == ["fm", "fm_adv"]
    assert pooled["fm"]["0"]["n"] == 4
    # a run of seed 1's fm_oracle (its tables: every arm) adds that seed and arm to them
    keep_results(BenchConfig("sampling", "ci", (1,), str(out), arms=("fm_oracle",)), kept)
    config, pooled = recorded()
    assert config["seeds"] == [0, 1] and config["arms"] == ["fm", "fm_adv", "fm_oracle"]
    assert (pooled["fm"]["0"]["successes"], pooled["fm"]["0"]["n"]) == (3, 8)  # 1/4 + 2/4
    assert pooled["fm_oracle"]["0"]["seed_srs"] == [1.0] and "fm-sample-episode-T1" not in pooled
    assert "seeds 0, 1" in (kept / "tables.md").read_text().splitlines()[0]
    # a run of every arm makes them the tables of every arm; one of some --methods keeps the
    # methods the tables had
    keep_results(BenchConfig("sampling", "ci", (1,), str(out)), kept)
    config, pooled = recorded()
    assert config["arms"] == [] and "fm-sample-episode-T1" in pooled
    keep_results(BenchConfig("sampling", "ci", (0,), str(out), methods=("fm_adv",)), kept)
    config, pooled = recorded()
    assert "fm" in config["methods"] and "fm-sample-episode-T1" in pooled
    # a kept folder of another protocol or suite is refused, and nothing in it changes
    before = {p: p.read_bytes() for p in kept.rglob("*") if p.is_file()}
    with pytest.raises(ValueError, match="--protocol sampling, not perturbation"):
        keep_results(BenchConfig("perturbation", "ci", (0,), str(out)), kept)
    assert {p: p.read_bytes() for p in kept.rglob("*") if p.is_file()} == before
    from arfm import config as cfg_io

    objects = tmp_path / "object"
    recorded_object = BenchConfig("sampling", "state-go4k", (0,), str(objects), suite="object")
    objects.mkdir()
    (objects / "results.json").write_text(json.dumps({"config": cfg_io.to_dict(recorded_object)}))
    goal = BenchConfig("sampling", "state-go4k", (0,), str(out), suite="goal")
    with pytest.raises(ValueError, match="suites object, not goal"):
        check_keep(goal, objects)
    # and so does --dry_run, which lists the plan without running it
    import argparse

    from arfm.bench import cli

    parser = argparse.ArgumentParser()
    cli.add_arguments(parser)
    argv = ["--protocol", "sampling", "--preset", "state-go4k", "--suite", "goal", "--seeds", "0"]
    argv += ["--out", str(tmp_path / "plan"), "--keep", str(objects), "--dry_run", "true"]
    assert cli.run(parser.parse_args(argv)) == 2
    # a results.json whose seeds are no integers is named, not a traceback
    data = json.loads((kept / "results.json").read_text())
    data["config"]["seeds"] = "0,1"
    (kept / "results.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="records no bench configuration this arfm reads"):
        check_keep(BenchConfig("sampling", "ci", (0,), str(out)), kept)
