"""The bench presets: the scale of an `arfm bench` run (suites, demonstrations, training length,
evaluation episodes) and the grids of the protocols that have one (few-shot k, continual stage
sequences). docs/benchmark.md says what each preset was chosen for."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

from arfm.core.settings import AlphaSolverConfig

BENCH_LAM = 10.0
"""ARFM's lambda on the losses of the `bench` training preset, calibrated from training
diagnostics alone, (4e^2 - 2e) sigma_L^2 / sigma_R of a calibration run, so that alpha* is on
average RWR's fixed alpha = 1 (results/perturbation-state-go-without-e/lambda_calibration.json,
docs/benchmark.md); the paper's 5e-4 would pin alpha* at alpha_min there."""
DEMO_PRESET_LAM = 1.0
"""ARFM's lambda for the bench presets that train with the `demo` training preset."""
BENCH_STEPS = 4000
"""The bench setting's training length (`bench` training preset): the shortest length of the
learning curve at which every reinforced method has turned its advantages into success
(docs/benchmark.md, "The bench setting")."""
BENCH_N_ACTION_STEPS = 5
"""The bench setting's chunk execution: actions executed per predicted chunk at evaluation."""

DEMO_TASKS: tuple[str, ...] = (
    "plate-slide-v3", "plate-slide-back-v3", "faucet-close-v3", "door-unlock-v3",
)  # fmt: skip
"""`arfm demo`'s tasks: the four `goal` tasks with the widest gap between fm_oracle and fm on the
learning curve at 2000 steps (evaluation seed 1, which the demo does not evaluate on). Chosen by
the oracle's lead alone, which does not look at any reinforced method: a task that every method
solves, or none, cannot show what the advantages add (docs/benchmark.md)."""
DEMO_METHODS: tuple[str, ...] = ("fm", "fm_oracle", "fm_adv", "arfm")
"""`arfm demo`'s methods: plain flow matching, the oracle reference, the recipe and ARFM."""
RECIPE = "fm_adv"
"""The recipe the measurements recommend (advantage sampling at a temperature chosen from the
data, docs/results.md): the demo's report leads with its difference from fm, the README's
headline table (tools/results_page.py) with its row."""
DEMO_STEPS = BENCH_STEPS // 2
"""`arfm demo`'s training length: on half of the suite's tasks, half of BENCH_STEPS gives every
task as many training samples as the bench setting does."""


@dataclass(frozen=True, kw_only=True)
class BenchPreset:
    """The scale of a bench run (built by keyword)."""

    suites: tuple[str, ...]
    """Suites, each trained and evaluated on its own."""
    episodes_per_task: int
    """Demonstrations collected per task."""
    image_size: int
    """Camera size of the datasets (for the image reward components)."""
    train_preset: str
    """Training preset of pi0_mini."""
    steps: int
    """Training steps per run."""
    lam: float | Literal["auto"]
    """ARFM's lambda (BENCH_LAM with the bench training preset, DEMO_PRESET_LAM with demo's;
    auto where no calibration on the preset's losses exists: calibrated to target_ess)."""
    target_ess: float = AlphaSolverConfig.target_ess
    """lam auto: the ESS fraction an average batch gets (also the bench's --lam auto default)."""
    eval_episodes_per_task: int
    """Evaluation episodes per task and noise level."""
    n_action_steps: int | None = None
    """Evaluation: actions executed per predicted chunk (none: the policy's own, 10)."""
    eval_max_steps: int | None = None
    """Evaluation: every episode's step limit (none: each task's own)."""
    tasks: tuple[str, ...] = ()
    """Restrict every suite to these tasks (empty: all)."""
    suite_tasks: dict[str, tuple[str, ...]] = dataclasses.field(default_factory=dict)
    """Restrict these suites to these tasks (over ``tasks``)."""
    fewshot_suite: str = "long"
    """The suite of the few-shot protocol (the paper: its long-horizon suite)."""
    fewshot_k: tuple[int, ...] = (10, 20, 30)
    """Demonstrations per task of the few-shot protocol."""
    continual: tuple[str, ...] = ("L30>L15+G15", "L20>L10+G10", "L10>L5+G5>L2+G2+O2")
    """Stage sequences of the continual protocol (the paper's three)."""
    ablation_lambdas: tuple[float, ...] = (5e-5, 5e-4, 5e-3, 5e-2, 5e-1, 5.0)
    """The ablation's lambda grid (default: the paper's, decades around its 5e-4)."""
    ablation_targets: tuple[float, ...] = (0.6, 0.8, 0.9)
    """The ablation's lam-auto target ESS fractions."""
    ablation_iters: tuple[int, ...] = (1, 5, 10, 20)
    """The ablation's bisection lengths M (at the preset's lambda)."""
    not_the_setting: str = ""
    """Why the preset trains or evaluates otherwise than the bench setting (BENCH_STEPS steps of
    the `bench` training preset, BENCH_N_ACTION_STEPS actions per chunk); empty: it uses it."""

    @property
    def uses_the_setting(self) -> bool:
        return (self.train_preset, self.steps, self.n_action_steps) == (
            "bench", BENCH_STEPS, BENCH_N_ACTION_STEPS,
        )  # fmt: skip


BENCH_PRESETS: dict[str, BenchPreset] = {
    # For tests: seconds.
    "ci": BenchPreset(
        suites=("tiny",),
        episodes_per_task=3,
        image_size=32,
        train_preset="tiny",
        steps=6,
        lam=DEMO_PRESET_LAM,
        eval_episodes_per_task=2,
        eval_max_steps=40,  # a 6-step policy fails: its episodes would run to the 150-step limit
        fewshot_suite="tiny",
        fewshot_k=(1, 2),
        continual=("G2>G1+O1",),
        ablation_lambdas=(5e-4, 5.0),
        ablation_targets=(0.8,),
        ablation_iters=(1, 20),
        suite_tasks={"goal": ("door-unlock-v3",), "object": ("coffee-push-v3",)},
        not_the_setting="tests: seconds, not success",
    ),
    # Four goal tasks at a small scale (the demo training preset, 1000 steps), for several seeds.
    "state-goal4": BenchPreset(
        suites=("goal",),
        episodes_per_task=30,
        image_size=32,
        train_preset="demo",
        steps=1000,
        lam=DEMO_PRESET_LAM,
        eval_episodes_per_task=20,
        tasks=("door-lock-v3", "door-unlock-v3", "handle-press-v3", "handle-pull-v3"),
        not_the_setting="the scale of the literal-reward runs in docs/results.md (the demo "
        "training preset at 1000 steps)",
    ),
    # The comparison of methods at the bench setting: the full goal and object suites, 35
    # demonstrations per task (5 per corruption profile), the bench training preset for
    # BENCH_STEPS, BENCH_N_ACTION_STEPS actions per chunk, 20 evaluation episodes per task and
    # seed; lambda = 10 from training diagnostics only (docs/benchmark.md, "The bench setting").
    "state-go4k": BenchPreset(
        suites=("goal", "object"),
        episodes_per_task=35,
        image_size=32,
        train_preset="bench",
        steps=BENCH_STEPS,
        lam=BENCH_LAM,
        eval_episodes_per_task=20,
        n_action_steps=BENCH_N_ACTION_STEPS,
        fewshot_suite="goal",  # long is at the floor at this scale (docs/results.md)
        continual=("G20>G10+O10",),  # the paper's L20>L10+G10 one suite along
        # the ablation where the bench setting makes it informative (docs/benchmark.md,
        # "Bench presets"): a decade either side of BENCH_LAM (below 5e-3 alpha* sits at its
        # floor and arfm is fm, measured), auto at the calibration's and the default target,
        # and M from one bisection step to the default 20
        ablation_lambdas=(1.0, BENCH_LAM, 100.0),
        ablation_targets=(0.37, 0.8),
        ablation_iters=(1, 5, 20),
    ),
    # state-go4k's data and evaluation at 8000 steps and 10 actions per chunk: the setting of the
    # comparison in results/perturbation-state-go-without-e and results/perturbation-state-go,
    # chosen before the weighted methods' and the sampler's learning curves were measured.
    "state-go": BenchPreset(
        suites=("goal", "object"),
        episodes_per_task=35,
        image_size=32,
        train_preset="bench",
        steps=8000,
        lam=BENCH_LAM,
        eval_episodes_per_task=20,
        not_the_setting="results/perturbation-state-go-without-e and results/perturbation-state-go "
        "were run with it (8000 steps, 10 actions per chunk), before the bench setting was "
        "measured",
    ),
    # Pixels mode: the demo's four goal tasks with the cameras as the policy's input, 64 px (the
    # pixels policy's size), the bench-pixels training preset at 4000 steps of batch 32 (as many
    # samples per task as the demo), lambda auto at target e^-1, which reproduces the bench's
    # calibration on state losses (docs/results.md, "λ auto on the bench data") for losses of
    # another scale.
    "pixels-demo4": BenchPreset(
        suites=("goal",),
        episodes_per_task=35,
        image_size=64,
        train_preset="bench-pixels",
        steps=4000,
        lam="auto",
        target_ess=0.37,
        eval_episodes_per_task=20,
        n_action_steps=BENCH_N_ACTION_STEPS,
        tasks=DEMO_TASKS,
        not_the_setting="pixels mode (the cameras as input, the bench-pixels training preset): "
        "4000 steps of batch 32 give each of the four tasks the demo's samples; whether that "
        "length suffices is for a pixels learning curve to say (docs/benchmark.md)",
    ),
    # The few-shot, continual and ablation protocols (and a three-suite perturbation run): long,
    # goal and object, 35 demonstrations per task, the bench training preset at 2000 steps, 5
    # evaluation episodes per task and seed, n_action_steps 5 (why, with the figures:
    # docs/benchmark.md, "Bench presets").
    "state-lgo": BenchPreset(
        suites=("long", "goal", "object"),
        episodes_per_task=35,
        image_size=32,
        train_preset="bench",
        steps=2000,
        lam=BENCH_LAM,
        eval_episodes_per_task=5,
        n_action_steps=5,
        not_the_setting="2000 steps, chosen for cost: measured too short for the batch weights to "
        "pay (rwr and arfm level with fm there); the committed few-shot, continual and ablation "
        "results were run with it",
    ),
    # One whole suite, state mode: about an hour on 2 CPU cores.
    "state-goal": BenchPreset(
        suites=("goal",),
        episodes_per_task=20,
        image_size=32,
        train_preset="demo",
        steps=1000,
        lam=DEMO_PRESET_LAM,
        eval_episodes_per_task=20,
        not_the_setting="the demo training preset at 1000 steps: about an hour on 2 CPU cores",
    ),
    # The three disjoint suites, state mode: a few hours on 2 CPU cores.
    "state": BenchPreset(
        suites=("goal", "object", "long"),
        episodes_per_task=30,
        image_size=32,
        train_preset="demo",
        steps=2000,
        lam=DEMO_PRESET_LAM,
        eval_episodes_per_task=30,
        not_the_setting="the demo training preset at 2000 steps: a few hours on 2 CPU cores",
    ),
}
