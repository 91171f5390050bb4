"""The bench presets and the bench setting (docs/benchmark.md, "The bench setting")."""

from arfm.bench.presets import BENCH_N_ACTION_STEPS, BENCH_PRESETS, BENCH_STEPS


def test_every_preset_uses_the_bench_setting_or_says_why_not():
    for name, preset in BENCH_PRESETS.items():
        assert preset.uses_the_setting != bool(preset.not_the_setting), name
    chosen = BENCH_PRESETS["state-go4k"]
    assert chosen.uses_the_setting
    assert (chosen.steps, chosen.n_action_steps) == (BENCH_STEPS, BENCH_N_ACTION_STEPS) == (4000, 5)
    # the same data and evaluation as the committed comparison, at the setting
    before = BENCH_PRESETS["state-go"]
    assert (chosen.suites, chosen.episodes_per_task, chosen.eval_episodes_per_task) == (
        before.suites, before.episodes_per_task, before.eval_episodes_per_task,
    )  # fmt: skip
    assert not before.uses_the_setting and "8000" in before.not_the_setting
