"""The options of one `arfm bench` invocation (:class:`BenchConfig`): which protocol of
:data:`arfm.bench.registry.PROTOCOLS`, at which preset's scale (:mod:`arfm.bench.presets`).
What depends on the protocol (noise levels, suites, units, default methods, option checks) the
configuration asks of the protocol."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from arfm.bench.presets import BENCH_PRESETS, BenchPreset
from arfm.bench.protocol import Entry, Protocol
from arfm.bench.registry import PROTOCOLS
from arfm.config import check_unique
from arfm.objectives.registry import check_methods


@dataclass(frozen=True)
class BenchConfig:
    """One `arfm bench` invocation (every field is its option of the same name)."""

    protocol: Literal[tuple(PROTOCOLS)]
    """Which experiment of the paper."""
    preset: Literal[tuple(BENCH_PRESETS)] = "state-goal"
    """Scale of the run (suites, demonstrations, training length, evaluation episodes)."""
    seeds: tuple[int, ...] = (0, 1, 2)
    """Training seeds (comma-separated)."""
    out: str = "runs/bench"
    """Output folder (resumable: a re-run does only what is missing)."""
    methods: tuple[str, ...] = ()
    """Methods to compare, comma-separated (empty: every method; continual: all but fm_oracle, see arfm.bench.continual; ablation, sampling: the arms of these methods); fm_oracle is the oracle reference, fm on the clean and pauses demonstrations."""
    workers: int = 2
    """Simulation, labelling and evaluation processes."""
    jobs: int = 0
    """Trainings (with their evaluations) run at once, each in its own process with cores / jobs threads and workers / jobs evaluation workers (0: one per core; 1: one after the other in this process); a small pi0_mini uses a second thread poorly (arfm.bench.parallel)."""
    progress: bool = True
    """Show progress bars."""
    lam: float | Literal["auto"] | None = None
    """ARFM's lambda instead of the preset's: a number, or auto (calibrated to target_ess); a run folder keeps the lambda it was trained with."""
    target_ess: float | None = None
    """lam auto: the ESS fraction of softmax(alpha R) that an average batch gets (none: the preset's, 0.8 unless it says otherwise)."""
    suite: str | None = None
    """The one suite to run on, one of the preset's: ablation and sampling (none: the preset's first), fewshot (none: the preset's few-shot suite, long), multitask and perturbation (none: every suite of the preset; a suite at a time lets two processes, or sessions, take the suites in the order wanted)."""
    sequences: tuple[str, ...] = ()
    """continual: stage sequences instead of the preset's, comma-separated, e.g. L30>L15+G15,L10>L5+G5>L2+G2+O2 (suite letters L, G, O and demonstrations per task)."""
    arms: tuple[str, ...] = ()
    """Only these runs of the protocol, comma-separated, by the names --dry_run lists (e.g. fm-sample-episode-T0.5, arfm-lam0.5, rwr-k10; empty: every run of --methods), to run the ones that matter first or split a protocol between processes; not for continual. Tables list the others as missing (sampling with --report_only: tables of these arms alone)."""

    def __post_init__(self) -> None:
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"--protocol must be one of {tuple(PROTOCOLS)}, got {self.protocol!r}")
        if self.preset not in BENCH_PRESETS:
            raise ValueError(
                f"unknown bench preset {self.preset!r}; presets: {', '.join(BENCH_PRESETS)}"
            )
        if not self.seeds:
            raise ValueError("--seeds needs at least one seed, e.g. 0,1,2")
        check_unique(self.seeds, "--seeds")
        check_unique(self.arms, "--arms")
        check_unique(self.sequences, "--sequences")
        if self.jobs < 0:
            raise ValueError(f"--jobs must be >= 0 (0: one per core), got {self.jobs}")
        if not self.methods:
            object.__setattr__(self, "methods", self.definition.default_methods())
        check_methods(self.methods)
        check_unique(self.methods, "--methods")
        self.definition.check_options(self)

    @property
    def definition(self) -> Protocol:
        """The protocol of the run, from the registry."""
        return PROTOCOLS[self.protocol]

    @property
    def scale(self) -> BenchPreset:
        """The bench preset of the run."""
        return BENCH_PRESETS[self.preset]

    @property
    def noise(self) -> tuple[float, ...]:
        return self.definition.noise

    @property
    def suites(self) -> tuple[str, ...]:
        """The suites of the run (--suite, else the protocol's choice among the preset's)."""
        return self.definition.suites(self)

    @property
    def units(self) -> list[Entry]:
        """(name of the run folder, method, unit or None): what is trained per seed and suite
        (a unit sets its own pipeline options: ``unit.configure(base)``); --arms keeps some."""
        found = self.all_units
        return [u for u in found if u[0] in self.arms] if self.arms else found

    @property
    def all_units(self) -> list[Entry]:
        """The units of the protocol and --methods, before --arms."""
        return self.definition.units(self)

    @property
    def names(self) -> list[str]:
        return [name for name, _, _ in self.units]
