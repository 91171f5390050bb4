"""The settings of :mod:`arfm.core` as plain dataclasses and constants, importable without torch
(the command line builds its options and help from them)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

TimeDistribution = Literal["beta", "uniform"]
"""How flow times are drawn in training (arfm.core.flow.sample_time)."""

LAM_AUTO = "auto"


def auto_constant(target_ess: float) -> float:
    """c_e = 4 sqrt(x) e^{2x} - 2 sqrt(x) e^x at x = -ln(target_ess)."""
    if not 0 < target_ess < 1:
        raise ValueError(f"target_ess must be in (0, 1), got {target_ess}")
    x = -math.log(target_ess)
    return 2 * math.sqrt(x) * math.exp(x) * (2 * math.exp(x) - 1)


@dataclass(frozen=True)
class AlphaSolverConfig:
    """Settings of the alpha* bisection (paper Table "Training hyperparameters")."""

    lam: float | Literal["auto"] = 5e-4
    """lambda: exchange rate between the RL signal and the gradient variance (loss^2 per advantage); auto: c_e * mean(sigma_L^2) / mean(sigma_R) over the run, so that a batch with average statistics has ESS fraction target_ess (docs/algorithm.md)."""
    alpha_min: float = 0.01
    """Lower end of the admissible range of alpha."""
    alpha_max: float = 5.0
    """Upper end of the admissible range of alpha."""
    iters: int = 20
    """M: number of bisection iterations (fixed; early stop only freezes the bracket)."""
    tol: float = 1e-5
    """epsilon: stop refining once |F(x_mid)| < tol."""
    paper_literal_range: bool = False
    """Bisect on the paper's printed [sigma_R^2 alpha_min, sigma_R^2 alpha_max] instead of [alpha_min^2 sigma_R^2, alpha_max^2 sigma_R^2]."""
    target_ess: float = 0.8
    """lam auto: the ESS fraction of softmax(alpha R) that an average batch gets, in (0, 1)."""
    auto_decay: float = 0.99
    """lam auto: decay d of the bias-corrected running means of sigma_L^2 and sigma_R (about 1 / (1 - d) steps; 0: the current batch alone)."""

    def __post_init__(self) -> None:
        if self.lam == LAM_AUTO:
            auto_constant(self.target_ess)  # raises on a target outside (0, 1)
            if not 0 <= self.auto_decay < 1:
                raise ValueError(f"auto_decay must be in [0, 1), got {self.auto_decay}")
        elif isinstance(self.lam, str) or not (self.lam > 0 and self.lam < float("inf")):
            raise ValueError(f"lam must be a finite number > 0 or 'auto', got {self.lam!r}")
        if not self.alpha_min >= 0:
            raise ValueError(f"alpha_min must be >= 0, got {self.alpha_min}")
        if not self.alpha_max < float("inf"):
            raise ValueError(f"alpha_max must be finite, got {self.alpha_max}")
        if self.alpha_min > self.alpha_max:
            raise ValueError(
                f"alpha_min ({self.alpha_min}) must not exceed alpha_max ({self.alpha_max})"
            )
        if isinstance(self.iters, bool) or not isinstance(self.iters, int) or self.iters < 1:
            raise ValueError(f"iters must be an integer >= 1, got {self.iters!r}")
        if not self.tol >= 0:
            raise ValueError(f"tol must be >= 0, got {self.tol}")


#: The solver's defaults for LeRobot's pi0 / pi05 / smolvla on every route (arfm train
#: --policy.type lerobot:*, the lerobot-train plugin, arfm lerobot-plugin): lam auto, since on
#: their per-sample losses the paper's 5e-4 keeps alpha* at alpha_min, where the weights are
#: uniform and ARFM trains as plain flow matching. pi0_mini's presets keep their calibrated lam.
LEROBOT_SOLVER = AlphaSolverConfig(lam=LAM_AUTO)
