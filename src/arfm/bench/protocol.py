"""What a protocol of `arfm bench` decides (:class:`Protocol`), and its units (:class:`Unit`).

A :class:`Protocol` names its noise levels, the suites it runs on, its units (what is trained
per suite and seed), the demonstrations its datasets need and its report. By default its work
is the bench's unit work (:mod:`arfm.bench.protocols`): every unit trained once per (suite,
seed) and evaluated at every noise level, resumable per file (:mod:`arfm.bench.layout`). A
protocol whose work is something else (continual's stage sequences) overrides the work hooks
wholesale: ``plan``, ``check``, ``check_run_lengths``, ``run``, ``recorded`` and ``report``.

Each protocol is one module and one entry of :data:`arfm.bench.registry.PROTOCOLS`
(docs/design.md, "How to add a protocol").
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from arfm.bench import protocols
from arfm.objectives.registry import method_names

if TYPE_CHECKING:
    from arfm.bench.config import BenchConfig
    from arfm.bench.presets import BenchPreset
    from arfm.bench.stages import PipelineConfig


@dataclass(frozen=True)
class Unit:
    """A run of a protocol that trains differently from its method's defaults (an ablation arm, a
    few-shot k, a way of drawing frames), trained per suite and seed like a plain method: a name
    and dotted :class:`arfm.train.config.TrainConfig` settings, applied over those of the
    preset and the pipeline (:func:`arfm.bench.stages.train_config`)."""

    name: str
    """The run folder's name: what --arms and --dry_run show."""
    method: str
    """The objective it trains (arfm.objectives.registry)."""
    train: tuple[tuple[str, Any], ...] = ()
    """(dotted TrainConfig field, value) pairs, e.g. ("objective.solver.lam", 0.5)."""

    def setting(self, dotted: str) -> Any:
        """The value the unit gives the TrainConfig field ``dotted`` (None where it sets none)."""
        return dict(self.train).get(dotted)

    def configure(self, base: PipelineConfig) -> PipelineConfig:
        """The unit's stage settings, from those of its (suite, seed)."""
        return replace(base, train=(*base.train, *self.train))


Entry = tuple[str, str, "Unit | None"]
"""One unit of a run: (run folder name, method, unit or None for the method as it is)."""


def entries(units: Iterable[Unit], methods: tuple[str, ...]) -> list[Entry]:
    """The units of ``methods``, in the units' order (--methods splits a protocol's units)."""
    return [(u.name, u.method, u) for u in units if u.method in methods]


@dataclass(frozen=True)
class Report:
    """What a protocol's report holds: the tables.md text (before the bench's notes on missing
    evaluations and wall time), the units that lack an evaluation, and the pooled SRs of
    results.json."""

    text: str
    missing: list[str]
    pooled: dict


class Protocol:
    """One experiment of `arfm bench`: what it decides about a :class:`BenchConfig` (cfg)."""

    name: str
    """The --protocol name."""
    noise: tuple[float, ...]
    """Action-noise sigmas every unit is evaluated at."""
    cell: str = "one method, suite and noise level"
    """What one cell of its tables pools the seeds of (the report's "How this was run")."""
    arm_tables: bool = False
    """Whether its tables can be of some of its units alone (``--report_only --arms``)."""

    def default_methods(self) -> tuple[str, ...]:
        """--methods when none are given: every method registered."""
        return method_names()

    def suites(self, cfg: BenchConfig) -> tuple[str, ...]:
        """The suites of the run: --suite, else :meth:`preset_suites`."""
        return (cfg.suite,) if cfg.suite else self.preset_suites(cfg.scale)

    def preset_suites(self, preset: BenchPreset) -> tuple[str, ...]:
        """The suites of a preset the protocol runs on without --suite: every one."""
        return preset.suites

    def units(self, cfg: BenchConfig) -> list[Entry]:
        """The units of the protocol and --methods, before --arms: each method as it is."""
        return [(m, m, None) for m in cfg.methods]

    def episodes_per_task(self, preset: BenchPreset) -> int:
        """Demonstrations collected per task of a suite's dataset: the preset's."""
        return preset.episodes_per_task

    def check_options(self, cfg: BenchConfig) -> None:
        """Refuse options the protocol does not take, or values it cannot run, before any work."""
        if cfg.sequences:
            raise ValueError("--sequences is an option of --protocol continual")
        suites = cfg.scale.suites
        if cfg.suite is not None and cfg.suite not in suites:
            raise ValueError(
                f"--suite {cfg.suite}: preset {cfg.preset} has the suites {', '.join(suites)}"
            )
        if cfg.arms:
            known = [name for name, _, _ in cfg.all_units]
            unknown = [a for a in cfg.arms if a not in known]
            if unknown:
                raise ValueError(
                    f"--arms: {', '.join(unknown)} not among the {self.name} runs of these "
                    f"--methods: {', '.join(known)}"
                )

    def tables(self, cfg: BenchConfig, results: dict) -> str:
        """The tables.md text from the results (:func:`protocols.load_results`), writing the
        plots it shows or that go beside it. Every protocol that keeps the default
        :meth:`report` defines it (continual replaces the report instead)."""
        raise NotImplementedError(f"protocol {self.name} has no tables")

    # ------------------------------------------------------------------------- the work
    def plan(self, cfg: BenchConfig) -> list[dict]:
        """Every unit of work with whether it is done (``--dry_run``)."""
        return protocols.plan_units(cfg)

    def check(self, cfg: BenchConfig) -> None:
        """Every configuration the run builds, and the evaluations it would reuse, before any
        work."""
        self.check_run_lengths(cfg)
        protocols.check_units(cfg)

    def check_run_lengths(self, cfg: BenchConfig) -> None:
        """Stop where evaluations under --out are of runs of another length than the preset's."""
        protocols.check_unit_lengths(cfg)

    def run(self, cfg: BenchConfig, on_done: Callable[[str], None] | None = None) -> None:
        """Collect, label, train and evaluate what is missing; ``on_done(key)`` after each unit
        (arfm.bench.parallel.run_tasks)."""
        protocols.run_units(cfg, on_done)

    def recorded(self, cfg: BenchConfig) -> tuple[list[Path], list[Path]]:
        """The training summaries and evaluation JSONs of the run's units that exist (what its
        report's "How this was run" counts)."""
        return protocols.unit_records(cfg)

    def report(self, cfg: BenchConfig) -> Report:
        results = protocols.load_results(cfg)
        return Report(
            self.tables(cfg, results), protocols.missing_results(cfg), protocols.pooled(results)
        )


class FirstSuiteProtocol(Protocol):
    """A protocol of one suite: --suite, else the preset's first (the ablation, the sampling
    protocol)."""

    def preset_suites(self, preset: BenchPreset) -> tuple[str, ...]:
        return preset.suites[:1]
