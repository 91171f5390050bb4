"""arfm.core: the mathematics of ARFM on tensors — importable on its own by any training loop.

No I/O, no LeRobot, nothing else of arfm. Modules:

- :mod:`arfm.core.flow`     the flow-matching time convention (x_t, u_t, time sampling, Euler)
- :mod:`arfm.core.returns`  return-to-go and the leave-one-out advantage R*
- :mod:`arfm.core.alpha`    the adaptive scaling factor alpha* (Algorithm 1) and J(alpha)
- :mod:`arfm.core.lam_auto` lambda from a target ESS fraction (``lam="auto"``), its running state
- :mod:`arfm.core.weights`  uniform (fm), fixed-alpha (rwr) and adaptive (arfm) weights
- :mod:`arfm.core.reduce`   the one masked, weighted reduction of per-sample losses

A training step with ARFM, in any loop::

    per_sample = per_sample_mse(v_pred, target_velocity(actions, noise), action_is_pad)  # [B]
    w, stats = arfm_weights(advantages, per_sample, lam=5e-4)                           # [B]
    loss = weighted_loss(per_sample, w)

With ``lam="auto"`` pass ``calibrator=LamCalibrator(target_ess=0.8)`` (one per run, checkpointed
with it: it holds running means of the batch statistics).
"""

from arfm.core.alpha import AlphaSolverConfig, objective_j, solve_alpha
from arfm.core.flow import euler_integrate, interpolate, sample_time, target_velocity
from arfm.core.lam_auto import LamCalibrator
from arfm.core.reduce import masked_mean, per_sample_mse, weighted_loss
from arfm.core.returns import leave_one_out_advantage, return_to_go
from arfm.core.weights import arfm_weights, fixed_alpha_weights, uniform_weights

__all__ = [
    "AlphaSolverConfig",
    "LamCalibrator",
    "arfm_weights",
    "euler_integrate",
    "fixed_alpha_weights",
    "interpolate",
    "leave_one_out_advantage",
    "masked_mean",
    "objective_j",
    "per_sample_mse",
    "return_to_go",
    "sample_time",
    "solve_alpha",
    "target_velocity",
    "uniform_weights",
    "weighted_loss",
]
