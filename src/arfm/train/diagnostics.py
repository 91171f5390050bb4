"""Whether ARFM's weighting does anything: alpha* held at a clip bound, or weights too uneven.

ARFM's weights are softmax(alpha* R*). With alpha* at alpha_min they are uniform to within
alpha_min * R* (0.01 * a few), so the run is plain flow matching whatever lambda says; at
alpha_max the clip, not Algorithm 1, sets the weighting; with an effective sample size below a
tenth of the batch each step learns from a few samples. None of these stops a run, and each is
easy to miss in a log of numbers, so :class:`WeightingMonitor` reads the logged diagnostics
(``train/alpha``, ``train/ess_frac``) and says so when

    a condition holds in at least ``share`` (90%) of the last ``window`` (50) logged steps,

once per episode of it: an episode begins then and ends when fewer than half of the window's
steps show the condition (the gap keeps a condition that flickers around 90% from warning again
and again). A run that logs fewer steps than a window is judged over all of them when it ends
(from ``min_rows`` steps on). The fix named depends on lambda: a number or ``auto``.
"""

from __future__ import annotations

import json
import math
import sys
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from arfm.core.settings import LAM_AUTO, AlphaSolverConfig
from arfm.io import atomic_write_json

DIAGNOSTICS_FILE = "train_diagnostics.json"
#: ESS/B below this: a step's gradient rests on less than a tenth of its batch.
MIN_ESS = 0.1
#: Relative distance to a bound within which alpha* counts as held there (the solver returns
#: the bound itself, as float32).
BOUND_RTOL = 1e-4
CONDITIONS = ("alpha_min", "alpha_max", "low_ess")


@dataclass
class Episode:
    """A stretch of logged steps over which a condition held."""

    condition: str
    """alpha_min, alpha_max or low_ess."""
    first_step: int
    """The first step of the window in which it was first seen."""
    last_step: int
    """The last logged step at which it still held."""
    message: str
    """What it means and what to do."""


class WeightingMonitor:
    """Feed it each logged row (:meth:`update`); it returns the warnings of conditions that have
    just begun, and keeps every :attr:`episodes`. ``flags`` spells the options in the fixes:
    ``--objective.solver.`` (arfm train) or ``--policy.arfm.solver.`` (the lerobot-train plugin),
    with ``sep`` between an option and its value."""

    def __init__(
        self,
        solver: AlphaSolverConfig,
        *,
        window: int = 50,
        share: float = 0.9,
        min_rows: int = 10,
        flags: str = "--objective.solver.",
        sep: str = " ",
    ) -> None:
        if window < 1 or not 0 < share <= 1 or min_rows < 1:
            raise ValueError("window and min_rows must be >= 1 and share in (0, 1]")
        self.solver, self.window, self.share, self.min_rows = solver, window, share, min_rows
        self.flags, self.sep = flags, sep
        self.start = math.ceil(share * window)  # steps of a full window that begin an episode
        self.rows: deque[tuple[int, dict[str, bool], float]] = deque(maxlen=window)
        self.seen = 0
        self.active: dict[str, Episode] = {}
        self.episodes: list[Episode] = []

    def shows(self, row: dict) -> dict[str, bool]:
        """Which conditions the logged ``row`` shows."""
        alpha, ess = row["train/alpha"], row["train/ess_frac"]
        lo, hi = self.solver.alpha_min, self.solver.alpha_max
        return {
            "alpha_min": alpha <= lo * (1 + BOUND_RTOL),
            "alpha_max": alpha >= hi * (1 - BOUND_RTOL),
            "low_ess": ess < MIN_ESS,
        }

    def update(self, row: dict) -> list[str]:
        """Take the logged ``row`` (its ``step``, ``train/alpha``, ``train/ess_frac``); the
        warnings of the episodes that begin with it."""
        self.rows.append((int(row["step"]), self.shows(row), float(row["train/ess_frac"])))
        self.seen += 1
        if len(self.rows) < self.window:
            return []
        out = []
        for condition in CONDITIONS:
            count = sum(shown[condition] for _, shown, _ in self.rows)
            episode = self.active.get(condition)
            if episode is not None:
                if 2 * count < len(self.rows):
                    del self.active[condition]
                elif self.rows[-1][1][condition]:
                    episode.last_step = self.rows[-1][0]
            elif count >= self.start:
                out.append(self._begin(condition, count))
        return out

    def finish(self) -> list[str]:
        """At the end of the run: a run shorter than a window is judged over all its logged
        steps; then one line per episode of the run."""
        if self.seen < self.window and self.seen >= self.min_rows:
            for condition in CONDITIONS:
                count = sum(shown[condition] for _, shown, _ in self.rows)
                if count >= math.ceil(self.share * len(self.rows)):
                    self._begin(condition, count)
        return [f"steps {e.first_step}-{e.last_step}: {e.message}" for e in self.episodes]

    def record(self) -> dict:
        """The run's episodes, for train_diagnostics.json."""
        return {
            "rule": (
                f"a condition held in at least {self.share:.0%} of {self.window} consecutive "
                f"logged steps (alpha* within {BOUND_RTOL:g} of alpha_min or alpha_max, or "
                f"ESS/B below {MIN_ESS:g})"
            ),
            "logged_steps": self.seen,
            "episodes": [vars(e) for e in self.episodes],
        }

    # ------------------------------------------------------------------ messages
    def _begin(self, condition: str, count: int) -> str:
        steps = [s for s, _, _ in self.rows]
        message = self._message(condition, count, len(steps))
        episode = Episode(condition, steps[0], steps[-1], message)
        self.active[condition] = episode
        self.episodes.append(episode)
        return f"steps {steps[0]}-{steps[-1]}: {message}"

    def _flag(self, name: str, value: str) -> str:
        return f"{self.flags}{name}{self.sep}{value}"

    def _message(self, condition: str, count: int, n: int) -> str:
        s, auto = self.solver, self.solver.lam == LAM_AUTO
        lam = "λ auto" if auto else f"λ = {s.lam:g}"
        held = f"in {count} of the last {n} logged steps"
        if condition == "alpha_min":
            fix = (
                f"a lower {self._flag('target_ess', '...')} (now {s.target_ess:g}), or check "
                "that the advantages vary (arfm label)"
                if auto
                else f"{self._flag('lam', 'auto')}, or a larger λ"
            )
            return (
                f"ARFM is plain flow matching at this λ ({lam}): alpha* sat at its floor "
                f"alpha_min = {s.alpha_min:g} {held}, where the weights are uniform. Fix: {fix}"
            )
        if condition == "alpha_max":
            fix = (
                f"a higher {self._flag('target_ess', '...')} (now {s.target_ess:g})"
                if auto
                else f"{self._flag('lam', 'auto')}, or a smaller λ"
            )
            return (
                f"alpha* sat at its ceiling alpha_max = {s.alpha_max:g} {held} ({lam}): the "
                f"clip, not Algorithm 1, sets ARFM's weighting. Fix: {fix}"
            )
        mean = sum(ess for _, _, ess in self.rows) / len(self.rows)
        fix = (
            f"a higher {self._flag('target_ess', '...')} (now {s.target_ess:g})"
            if auto
            else f"{self._flag('lam', 'auto')}, or a smaller λ"
        )
        return (
            f"ARFM's weights concentrate on a few samples ({lam}): ESS/B below {MIN_ESS:g} {held} "
            f"(mean {mean:.3f}), so a step learns from a small part of its batch. Fix: {fix}"
        )


class RunMonitor:
    """:class:`WeightingMonitor` in ``arfm train``'s loop: warnings on stderr as episodes begin,
    their list again when the run ends, and ``OUT/train_diagnostics.json``. A resumed run first
    replays its log (cut back to the checkpoint), so its record is that of one straight run."""

    def __init__(self, solver: AlphaSolverConfig, out: Path, replay: Path | None = None) -> None:
        self.monitor = WeightingMonitor(solver)
        self.out = out
        if replay is not None and replay.is_file():
            for line in replay.read_text().splitlines():
                row = json.loads(line) if line else {}
                if "train/alpha" in row:
                    self.monitor.update(row)

    @classmethod
    def open(cls, config, out: Path, log: Path, resumed: bool) -> RunMonitor | None:
        """The monitor of a run of ``config`` (a TrainConfig) in ``out`` whose log is ``log``
        (None: its objective is not arfm, whose diagnostics it reads)."""
        if config.objective.method != "arfm":
            return None
        return cls(config.objective.solver, out, log if resumed else None)

    def log(self, row: dict) -> None:
        warn(self.monitor.update(row))

    def close(self) -> None:
        lines = self.monitor.finish()
        if lines:
            warn([f"ARFM's weighting was off in {len(lines)} stretch(es) of this run:", *lines])
        atomic_write_json(self.out / DIAGNOSTICS_FILE, self.monitor.record())


def warn(lines: list[str], prefix: str = "arfm train: warning: ") -> None:
    """Print ``lines`` on stderr without breaking a progress bar."""
    from tqdm.auto import tqdm

    for line in lines:
        tqdm.write(prefix + line, file=sys.stderr)
