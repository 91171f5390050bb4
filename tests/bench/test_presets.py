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


def test_the_pixels_preset_trains_the_cameras_policy_on_the_demo_tasks_with_lam_auto():
    from arfm.bench.config import BenchConfig
    from arfm.bench.presets import DEMO_TASKS
    from arfm.bench.protocols import pipeline_config
    from arfm.bench.stages import train_config
    from arfm.train.presets import get_preset

    cfg = BenchConfig(protocol="sampling", preset="pixels-demo4", seeds=(0,), out="o")
    assert cfg.suites == ("goal",)
    base = pipeline_config(cfg, "goal", 0)
    assert (base.tasks, base.image_size, base.lam, base.target_ess) == (
        DEMO_TASKS,
        64,
        "auto",
        0.37,
    )
    run = train_config(base, "d", "arfm", "o")
    assert run.policy.obs_mode == "pixels" and run.policy.image_size == base.image_size
    assert run.data.augment and run.run.steps == 4000
    assert (run.objective.solver.lam, run.objective.solver.target_ess) == ("auto", 0.37)
    # the bench's optimisation: flat learning rate and EMA, so a checkpoint is a shorter run
    assert run.optim == get_preset("bench").optim and run.optim.final_lr == run.optim.lr
    # --target_ess overrides the preset's; elsewhere the presets keep the solver's default
    other = BenchConfig(protocol="sampling", preset="pixels-demo4", seeds=(0,), out="o",
                        target_ess=0.6)  # fmt: skip
    assert pipeline_config(other, "goal", 0).target_ess == 0.6
    state = BenchConfig(protocol="sampling", preset="state-go4k", seeds=(0,), out="o")
    assert pipeline_config(state, "goal", 0).target_ess == 0.8
