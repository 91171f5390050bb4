"""The weighting monitor on hand-made diagnostic sequences, and in arfm train's loop."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from arfm.core.settings import AlphaSolverConfig
from arfm.train.diagnostics import DIAGNOSTICS_FILE, RunMonitor, WeightingMonitor
from tests.train.conftest import tiny_config

FLOOR = float(torch.tensor(0.01, dtype=torch.float32))  # alpha_min as the solver logs it


def rows(alphas, ess=0.9, start=1):
    return [
        {"step": start + i, "train/alpha": a, "train/ess_frac": ess} for i, a in enumerate(alphas)
    ]


def feed(monitor, seq):
    """The warnings each row returns, by step (only the steps that warn)."""
    out = {}
    for row in seq:
        said = monitor.update(row)
        if said:
            out[row["step"]] = said
    return out


def small(lam=5e-4, **kw):
    return WeightingMonitor(AlphaSolverConfig(lam=lam), window=10, share=0.9, min_rows=5, **kw)


def test_alpha_at_its_floor_warns_once_per_episode():
    m = small()
    # Steps 1-10: 9 of 10 at the floor (step 3 is not): the first full window begins an episode.
    seq = rows([FLOOR, FLOOR, 0.5, *[FLOOR] * 7])
    said = feed(m, seq)
    assert list(said) == [10] and len(said[10]) == 1
    line = said[10][0]
    assert line.startswith("steps 1-10: ARFM is plain flow matching at this λ (λ = 0.0005)")
    assert "in 9 of the last 10 logged steps" in line
    assert "Fix: --objective.solver.lam auto, or a larger λ" in line
    # Steps 11-14 still at the floor: the same episode, no new warning.
    assert feed(m, rows([FLOOR] * 4, start=11)) == {}
    # Steps 15-20 off the floor. The window of step 19 (10-19) still has 5 of 10 at the floor,
    # which keeps the episode; step 20's (11-20) has 4, fewer than half: it ends.
    assert feed(m, rows([0.5] * 6, start=15)) == {}
    assert m.active == {}
    # Steps 21-29 at the floor: the window of step 29 (20-29) has 9 of 10, a second episode.
    said = feed(m, rows([FLOOR] * 9, start=21))
    assert list(said) == [29] and said[29][0].startswith("steps 20-29: ")
    assert [(e.condition, e.first_step, e.last_step) for e in m.episodes] == [
        ("alpha_min", 1, 14),
        ("alpha_min", 20, 29),
    ]


def test_below_the_share_or_off_the_bound_says_nothing():
    # 8 of 10 at the floor is below 90%.
    assert feed(small(), rows([FLOOR] * 4 + [0.5, 0.5] + [FLOOR] * 4)) == {}
    # 1% above the floor is a solved alpha*, not the clip.
    assert feed(small(), rows([0.0101] * 10)) == {}
    # A window not yet full says nothing, however clear.
    assert feed(small(), rows([FLOOR] * 9)) == {}


def test_alpha_at_its_ceiling_and_a_low_ess_have_their_own_words():
    said = feed(small(lam=10.0), rows([5.0] * 10))
    (line,) = said[10]
    assert "alpha* sat at its ceiling alpha_max = 5 in 10 of the last 10 logged steps" in line
    assert "Fix: --objective.solver.lam auto, or a smaller λ" in line

    m = small()
    said = feed(m, rows([1.0] * 10, ess=0.05))
    (line,) = said[10]
    assert line.startswith("steps 1-10: ARFM's weights concentrate on a few samples")
    assert "ESS/B below 0.1 in 10 of the last 10 logged steps (mean 0.050)" in line
    # ESS/B of exactly 0.1 is not below it.
    assert feed(small(), rows([1.0] * 10, ess=0.1)) == {}
    # Both at once: alpha* at the ceiling and the weights on a few samples.
    said = feed(small(lam=10.0), rows([5.0] * 10, ess=0.02))
    assert len(said[10]) == 2


def test_lam_auto_names_the_target_ess_and_the_plugin_spells_its_flags():
    (line,) = feed(small(lam="auto"), rows([FLOOR] * 10))[10]
    assert "(λ auto)" in line and "a lower --objective.solver.target_ess ... (now 0.8)" in line
    assert "lam auto" not in line
    m = small(flags="--policy.arfm.solver.", sep="=")
    (line,) = feed(m, rows([FLOOR] * 10))[10]
    assert "Fix: --policy.arfm.solver.lam=auto, or a larger λ" in line


def test_a_run_shorter_than_a_window_is_judged_at_its_end():
    m = small()
    assert feed(m, rows([FLOOR] * 6)) == {}
    (line,) = m.finish()
    assert line.startswith("steps 1-6: ARFM is plain flow matching") and "6 of the last 6" in line
    too_short = small()  # fewer logged steps than min_rows: no verdict
    feed(too_short, rows([FLOOR] * 4))
    assert too_short.finish() == []
    fine = small()
    feed(fine, rows([0.7] * 6))
    assert fine.finish() == []


def test_the_run_monitor_replays_a_resumed_log_and_records_the_run(tmp_path, capsys):
    log = tmp_path / "train_log.jsonl"
    log.write_text("".join(json.dumps(r) + "\n" for r in rows([FLOOR] * 60)))
    monitor = RunMonitor(AlphaSolverConfig(), tmp_path, replay=log)
    assert capsys.readouterr().err == ""  # replayed quietly: it was said in the first part
    for row in rows([FLOOR] * 5, start=61):
        monitor.log(row)
    assert capsys.readouterr().err == ""  # the same episode goes on
    monitor.close()
    err = capsys.readouterr().err
    assert "arfm train: warning: ARFM's weighting was off in 1 stretch(es)" in err
    assert "arfm train: warning: steps 1-65: ARFM is plain flow matching" in err  # 50-step window
    record = json.loads((tmp_path / DIAGNOSTICS_FILE).read_text())
    assert record["logged_steps"] == 65
    assert [(e["condition"], e["first_step"], e["last_step"]) for e in record["episodes"]] == [
        ("alpha_min", 1, 65)
    ]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("solver", "condition"),
    [
        ({"lam": 5e-4}, "alpha_min"),
        ({"lam": 1e6, "alpha_max": 0.5}, "alpha_max"),
        ({"lam": "auto"}, None),
    ],
)
def test_arfm_train_records_whether_its_weighting_was_off(
    labelled_dataset, tmp_path, capsys, solver, condition
):
    """12 steps of the tiny pi0_mini: the paper's lambda keeps alpha* at its floor on these
    losses, a huge one above a low ceiling, auto between them (its target ESS is 0.8)."""
    from arfm.train.loop import Trainer

    cfg = tiny_config(labelled_dataset, tmp_path / "run", steps=12)
    solver = dataclasses.replace(cfg.objective.solver, **solver)
    cfg = dataclasses.replace(cfg, objective=dataclasses.replace(cfg.objective, solver=solver))
    Trainer(cfg, progress=False).fit()
    record = json.loads((tmp_path / "run" / DIAGNOSTICS_FILE).read_text())
    assert record["logged_steps"] == 12
    assert [e["condition"] for e in record["episodes"]] == ([condition] if condition else [])
    err = capsys.readouterr().err
    assert ("ARFM's weighting was off" in err) == (condition is not None)


@pytest.mark.slow
def test_fm_runs_have_no_weighting_to_watch(labelled_dataset, tmp_path):
    from arfm.train.loop import Trainer

    Trainer(tiny_config(labelled_dataset, tmp_path / "fm", "fm", steps=2), progress=False).fit()
    assert not (tmp_path / "fm" / DIAGNOSTICS_FILE).exists()
