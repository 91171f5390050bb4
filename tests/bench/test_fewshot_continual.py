"""The few-shot and continual protocols: their plans, parser, k-shot selection, forgetting
arithmetic, and tiny runs end to end."""

import json

import pytest

from arfm.bench import continual, fewshot
from arfm.bench.config import BenchConfig
from arfm.bench.protocols import plan, run_bench
from arfm.data.chunks import FrameStore, Selection
from arfm.data.episodes import open_dataset
from tests.data.builders import metaworld_like

# ----------------------------------------------------------------------------- the parser


def test_a_stage_sequence_parses_into_suites_and_k():
    stages = continual.parse_sequence("L10 -> L5+G5>L2+G2+O2")
    assert [s.parts for s in stages] == [
        (("long", 10),),
        (("long", 5), ("goal", 5)),
        (("long", 2), ("goal", 2), ("object", 2)),
    ]
    assert [s.text for s in stages] == ["L10", "L5+G5", "L2+G2+O2"]
    assert continual.folder("L30 -> L15+G15") == "L30_L15+G15"
    assert continual.demands(["L30>L15+G15", "L10>L5+G5>L2+G2+O2"]) == {
        "long": 30,
        "goal": 15,
        "object": 2,
    }
    assert continual.seen(stages, 0) == ["long"]
    assert continual.seen(stages, 2) == ["long", "goal", "object"]
    assert continual.first_stage(stages) == {"long": 0, "goal": 1, "object": 2}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("L30>X5", "no suite has the letter 'X'"),
        ("L30>L0+G5", "asks for 0 demonstrations"),
        ("L30>L-3", "asks for -3 demonstrations"),
        ("L30>>G5", "stage 2 is empty"),
        ("L30>", "stage 2 is empty"),
        ("L30>L+G5", "'L' in stage 2 is not a suite letter and a number"),
        ("L30>L5+", "an empty part"),
        ("L30>L5+L2", "names suite L twice"),
        ("L30", "has one stage"),
        ("", "is empty"),
    ],
)
def test_bad_stage_sequences_are_refused_with_the_reason(text, message):
    with pytest.raises(ValueError, match=message):
        continual.parse_sequence(text)
    with pytest.raises(ValueError, match=message):  # the bench refuses them before any work
        BenchConfig(protocol="continual", preset="ci", seeds=(0,), out="x", sequences=(text,))


def test_a_k_larger_than_the_collected_dataset_is_refused_before_work(tmp_path):
    from arfm.bench.protocols import check_bench

    data = tmp_path / "out" / "data" / "goal" / "meta"
    data.mkdir(parents=True)
    (data / "arfm_collection.json").write_text(json.dumps({"episodes_per_task": 2}))
    cfg = BenchConfig(
        protocol="continual", preset="ci", seeds=(0,), out=str(tmp_path / "out"),
        sequences=("G3>G1+O1",),
    )  # fmt: skip
    with pytest.raises(
        ValueError, match=r"asks for 3 demonstrations per goal task, but .* holds 2"
    ):
        check_bench(cfg)


# ----------------------------------------------------------------------------- forgetting


def _result(successes):
    return {"eval/tasks": {"t": {"successes": successes}}}


def test_forgetting_is_nbt_of_each_suite_first_learned_before_the_last_stage():
    stages = continual.parse_sequence("L10>L5+G5>L2+G2+O2")
    # SR (one seed, 10 episodes): L 0.6 -> 0.5 -> 0.3; G 0.7 -> 0.8 (improves: clipped); O 0.2
    sr = {0: {"long": 6}, 1: {"long": 5, "goal": 7}, 2: {"long": 3, "goal": 8, "object": 2}}
    by_stage = {
        i: {s: {0: _result([1] * k + [0] * (10 - k))} for s, k in row.items()}
        for i, row in sr.items()
    }
    per_suite, total = continual.forgetting(stages, by_stage)
    assert per_suite == pytest.approx({"long": 0.3, "goal": 0.0})
    # the slow formula: 1/(T-1) * sum over the stages before the last of max(0, SR_i - SR_i^T)
    assert total == pytest.approx((max(0, 0.6 - 0.3) + max(0, 0.7 - 0.8)) / 2)


def test_forgetting_compares_a_suite_on_the_seeds_both_of_its_stages_hold():
    stages = continual.parse_sequence("G2>G1+O1")
    ten = lambda k: _result([1] * k + [0] * (10 - k))  # noqa: E731
    # seed 1 has its first stage only (a partial run): NBT on seed 0 alone, 0.8 -> 0.6
    by_stage = {
        0: {"goal": {0: ten(8), 1: ten(2)}},
        1: {"goal": {0: ten(6)}, "object": {0: ten(5)}},
    }
    per_suite, total = continual.forgetting(stages, by_stage)
    assert per_suite == pytest.approx({"goal": 0.2}) and total == pytest.approx(0.2)
    assert continual.forgetting(stages, by_stage, {1}) == ({}, None)  # seed 1: nothing to compare


def test_the_nbt_spread_is_that_of_each_seeds_drop_unclipped(tmp_path):
    spec = continual.Spec(tmp_path, ("G2>G1+O1",), ("fm",), (0, 1), base=None)
    ten = lambda k: _result([1] * k + [0] * (10 - k))  # noqa: E731
    # seed 0 drops 80 -> 60, seed 1 gains 40 -> 60: pooled 60 -> 60, NBT 0; the drops +20 and
    # -20 have sd 28.3 (the clipped 20 and 0 would have 14.1)
    by_stage = {
        0: {"goal": {0: ten(8), 1: ten(4)}},
        1: {"goal": {0: ten(6), 1: ten(6)}, "object": {0: ten(5), 1: ten(5)}},
    }
    text = continual.tables(spec, {"G2>G1+O1": {"fm": by_stage}})
    row = next(r for r in text.splitlines() if r.startswith("| fm |"))
    assert row.endswith("| 0.0 ±28.3 | 56.7 |")  # Avg SR (60 + 60 + 50) / 3
    assert continual.suite_srs(continual.parse_sequence("G2>G1+O1"), by_stage, {1}) == {
        "goal": pytest.approx((0.4, 0.6))
    }


def test_the_continual_table_reports_nbt_and_avg_sr_of_hand_made_results(tmp_path):
    spec = continual.Spec(tmp_path, ("G2>G1+O1",), ("fm", "arfm"), (0, 1), base=None)
    r = {  # method -> stage -> suite -> {seed: successes of 4 episodes}
        "fm": {0: {"goal": {0: 4, 1: 2}}, 1: {"goal": {0: 1, 1: 1}, "object": {0: 2, 1: 2}}},
        "arfm": {0: {"goal": {0: 2, 1: 2}}, 1: {"goal": {0: 3, 1: 3}, "object": {0: 0, 1: 4}}},
    }
    results = {
        "G2>G1+O1": {
            m: {
                i: {s: {k: _result([1] * v + [0] * (4 - v)) for k, v in seeds.items()}
                    for s, seeds in by_suite.items()}
                for i, by_suite in by_stage.items()
            }
            for m, by_stage in r.items()
        }
    }  # fmt: skip
    text = continual.tables(spec, results)
    # fm: G 6/8 = 75% after stage 1, 2/8 = 25% after stage 2: NBT 50; per seed 75 and 25
    # (std 35.4); Avg SR = (75 + 25 + 50) / 3 = 50.0. arfm: G 50 -> 75: NBT 0; Avg SR 58.3.
    assert "| fm | 75.0 [40.9, 92.9] ±35.4 | 25.0 [7.1, 59.1] ±0.0 | 50.0" in text
    assert "| 50.0 ±35.4 | 50.0 |" in text
    assert "| arfm |" in text and "| 0.0 ±0.0 | 58.3 |" in text  # both seeds gained 25
    assert "| fm | 50.0 | 50.0 |" in text and "| arfm | 0.0 | 58.3 |" in text
    # arfm − fm: Avg SR +8.3, NBT −50.0, each with the seed bootstrap's interval
    from arfm.bench.report import points
    from arfm.eval.metrics import seed_bootstrap_statistic

    diffs = continual.difference_table(spec, results)
    row = next(line for line in diffs.splitlines() if line.startswith("| G2>G1+O1 | arfm − fm |"))
    cells = {  # per seed: (successes, episodes) of the columns G after 1, G after 2, O after 2
        "arfm": [[(2, 4), (3, 4), (0, 4)], [(2, 4), (3, 4), (4, 4)]],
        "fm": [[(4, 4), (1, 4), (2, 4)], [(2, 4), (1, 4), (2, 4)]],
    }
    d, low, high = seed_bootstrap_statistic(cells["arfm"], cells["fm"], lambda sr: sr.mean(-1))
    assert d == pytest.approx(7 / 12 - 1 / 2)
    # NBT: how far G fell from after stage 1 to after stage 2 (columns 0 and 1), clipped at 0
    import numpy as np

    def nbt(sr):
        return np.maximum(0.0, sr[..., 0] - sr[..., 1])

    n_d, n_low, n_high = seed_bootstrap_statistic(cells["arfm"], cells["fm"], nbt)
    assert n_d == pytest.approx(0.0 - 0.5)
    assert f"| {points(n_d)} [{points(n_low)}, {points(n_high)}] | 2 |" in row
    assert f"| +8.3 [{points(low)}, {points(high)}] | -50.0 [" in row and row.endswith("| 2 |")


# ----------------------------------------------------------------------------- few-shot


def test_k_shot_selection_takes_exactly_k_per_task_nested_and_deterministic(tmp_path):
    root = metaworld_like(tmp_path / "ds", episodes_per_profile=3, length=6, size=16)
    meta = open_dataset(root)

    def episodes(k):
        store = FrameStore(root, ["observation.state"], 2, Selection(episodes_per_task=k), False)
        per_task = {}
        for e in store.episodes:
            per_task.setdefault(meta.episode(e).tasks[0], []).append(e)
        return per_task

    one, two, four = episodes(1), episodes(2), episodes(4)
    assert {len(v) for v in four.values()} == {4} and {len(v) for v in two.values()} == {2}
    for task in four:
        assert one[task] == two[task][:1] and two[task] == four[task][:2]  # nested, in order
    assert episodes(4) == four  # the same every time
    # the first k of a task mix qualities: the builder rotates 3 profiles per task
    profiles = json.loads((root / "meta" / "arfm_collection.json").read_text())["episodes"]
    profile_of = {p["episode_index"]: p["profile"] for p in profiles}
    assert all(len({profile_of[e] for e in eps[:3]}) == 3 for eps in four.values())


def test_the_fewshot_differences_pair_each_method_with_fm_at_the_same_k():
    from arfm.bench.fewshot import shot_comparisons as comparisons

    assert comparisons(("fm", "rwr", "arfm"), (10, 30)) == [
        ("rwr-k30", "fm-k30"), ("arfm-k30", "fm-k30"), ("arfm-k30", "rwr-k30"),
        ("rwr-k10", "fm-k10"), ("arfm-k10", "fm-k10"), ("arfm-k10", "rwr-k10"),
    ]  # fmt: skip
    assert comparisons(("arfm",), (10,)) == []


def test_the_fewshot_plan_has_every_method_at_every_k_and_noise():
    cfg = BenchConfig(protocol="fewshot", preset="state-go", seeds=(0, 1, 2), out="nowhere")
    assert cfg.suites == ("long",) and cfg.noise == (0.1, 0.15, 0.2)
    items = [i["what"] for i in plan(cfg)]
    assert items[:2] == ["collect long", "label long"]
    for m in cfg.methods:
        for k in (10, 20, 30):
            for seed in (0, 1, 2):
                assert f"train long {m}-k{k} seed {seed}" in items
                for s in ("0.1", "0.15", "0.2"):
                    assert f"eval long {m}-k{k} seed {seed} noise {s}" in items
    assert len(items) == 2 + len(cfg.methods) * 3 * 3 * 4
    shot = {s.name: s for s in fewshot.shots(("arfm",), (10, 20))}["arfm-k20"]
    assert shot.k == 20
    from arfm.bench.protocols import pipeline_config
    from arfm.bench.stages import train_config

    base = pipeline_config(cfg, "long", 0)
    assert base.episodes_per_task == 35  # collected: the preset's, at least the largest k
    assert train_config(shot.configure(base), "d", "arfm", "o").data.episodes_per_task == 20


# ----------------------------------------------------------------------------- end to end


@pytest.mark.slow
@pytest.mark.sim
def test_a_tiny_fewshot_bench_runs_and_reports(tmp_path, ci_bench_out):
    cfg = BenchConfig(
        protocol="fewshot", preset="ci", seeds=(0,), out=str(ci_bench_out("f")),
        methods=("fm", "arfm"), progress=False, workers=1,
    )  # fmt: skip
    text = run_bench(cfg).read_text()
    assert "| method | 2-shot | 1-shot | average |" in text
    assert "| fm |" in text and "| arfm |" in text and "fewshot.png" in text
    assert "## Differences at each k (tiny)" in text
    assert "| σ ∈ {0.1, 0.15, 0.2} | arfm-k2 − fm-k2 |" in text
    assert (tmp_path / "f" / "fewshot.png").stat().st_size > 0
    assert all(item["done"] for item in plan(cfg))
    trained = json.loads(
        (tmp_path / "f" / "runs" / "tiny" / "arfm-k1" / "seed0" / "train_config.json").read_text()
    )
    assert trained["data"]["episodes_per_task"] == 1


@pytest.mark.slow
@pytest.mark.sim
def test_a_tiny_continual_bench_fine_tunes_stage_after_stage_and_reports(tmp_path):
    from safetensors.torch import load_file

    from arfm.data.labels import LabelTable
    from arfm.train.checkpoint import resolve_checkpoint

    out = tmp_path / "c"
    cfg = BenchConfig(
        protocol="continual", preset="ci", seeds=(0,), out=str(out), methods=("fm", "arfm"),
        progress=False, workers=1, jobs=2,  # the two chains side by side, one thread each
    )  # fmt: skip
    text = run_bench(cfg).read_text()
    assert "| method | after G2: G | after G1+O1: G | after G1+O1: O | G NBT ↓ | Avg SR ↑ |" in text
    assert "| arfm |" in text
    assert BenchConfig(protocol="continual", preset="ci", seeds=(0,), out="x").methods == (
        "fm", "rwr", "arfm", "fm_adv", "arfm_adv", "reinbot", "recap",
    )  # fmt: skip
    assert (out / "continual_G2_G1+O1.png").stat().st_size > 0
    assert all(item["done"] for item in plan(cfg))
    # The two-suite stage trains on one merged dataset that carries both suites' labels.
    merged = out / "data" / "stages" / "G1+O1"
    assert sorted(open_dataset(merged).tasks.values()) == sorted(
        [*open_dataset(out / "data" / "goal").tasks.values(),
         *open_dataset(out / "data" / "object").tasks.values()]
    )  # fmt: skip
    assert len(LabelTable.load(merged)) == open_dataset(merged).total_frames
    # Each suite keeps the label settings its stages began with, as in every protocol.
    from arfm.bench.stages import label_settings

    for suite in ("goal", "object"):
        kept = json.loads((out / "eval" / suite / "labels.json").read_text())["settings"]
        labels = LabelTable.load(out / "data" / suite).metadata["config"]
        assert kept == label_settings(labels)
    record = json.loads((merged / "meta" / "arfm_collection.json").read_text())
    assert sorted(t["name"] for t in record["tasks"]) == ["coffee-push-v3", "door-unlock-v3"]
    # Stage 2 started from stage 1's final (EMA) weights.
    stage = out / "runs" / "continual" / "G2_G1+O1" / "fm" / "seed0"
    config = json.loads((stage / "stage2" / "train_config.json").read_text())
    assert config["run"]["init_from"] == str(stage / "stage1")
    assert (
        json.loads((stage / "stage1" / "train_config.json").read_text())["run"]["init_from"] == ""
    )
    from arfm import config as cfg_io
    from arfm.eval.loaders import training_suite
    from arfm.train.config import TrainConfig

    # `arfm eval --checkpoint` on a stage of several suites asks for --suite; on one, knows it.
    assert training_suite(cfg_io.from_dict(TrainConfig, config)) == (None, None)
    first = json.loads((stage / "stage1" / "train_config.json").read_text())
    assert training_suite(cfg_io.from_dict(TrainConfig, first)) == ("goal", ("door-unlock-v3",))
    evaluated = out / "eval" / "continual" / "G2_G1+O1" / "fm" / "seed0"
    stage_files = ["goal.json", "object.json", "train_summary.json"]
    assert sorted(p.name for p in (evaluated / "stage2").iterdir()) == stage_files
    # each stage's training summary records its steps, their time and the machine, which the
    # report counts: 2 methods x 2 stages; 2 x (1 + 2) evaluations
    summary = json.loads((evaluated / "stage2" / "train_summary.json").read_text())
    assert summary["steps"] == 6 and summary["train_seconds"] > 0 and summary["machine"]["cores"]
    assert "## How this was run" in text and "4 trainings of 6 steps" in text
    assert "| G2>G1+O1 | arfm − fm |" in text  # the seed-bootstrap differences
    assert "6 evaluations" in text
    # A second invocation finds everything done and trains nothing.
    before = load_file(str(resolve_checkpoint(stage / "stage2") / "model.safetensors"))
    run_bench(cfg)
    after = load_file(str(resolve_checkpoint(stage / "stage2") / "model.safetensors"))
    assert all((before[k] == after[k]).all() for k in before)
    # Cut short after stage 1 (stage 2's run and evaluations gone): the next invocation keeps
    # stage 1 as it is and trains stage 2 again from it, to the same weights.
    import shutil

    stage1 = resolve_checkpoint(stage / "stage1") / "model.safetensors"
    mark = stage1.stat().st_mtime_ns
    shutil.rmtree(stage / "stage2")
    shutil.rmtree(evaluated / "stage2")
    run_bench(cfg)
    assert stage1.stat().st_mtime_ns == mark
    again = load_file(str(resolve_checkpoint(stage / "stage2") / "model.safetensors"))
    assert all((before[k] == again[k]).all() for k in before)
    assert sorted(p.name for p in (evaluated / "stage2").iterdir()) == stage_files
