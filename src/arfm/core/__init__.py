"""arfm.core: the mathematics of ARFM on tensors — importable on its own by any training loop.

No I/O, no LeRobot, nothing else of arfm. Modules:

- :mod:`arfm.core.flow`     the flow-matching time convention (x_t, u_t, time sampling, Euler)
- :mod:`arfm.core.returns`  return-to-go and the leave-one-out advantage R*
- :mod:`arfm.core.alpha`    the adaptive scaling factor alpha* (Algorithm 1) and J(alpha)
- :mod:`arfm.core.lam_auto` lambda from a target ESS fraction (``lam="auto"``), its running state
- :mod:`arfm.core.weights`  uniform (fm), fixed-alpha (rwr) and adaptive (arfm) weights
- :mod:`arfm.core.reduce`   the one masked, weighted reduction of per-sample losses
- :mod:`arfm.core.settings` the solver's settings and constants, importable without torch
- :mod:`arfm.core.lazy`     package namespaces that import a name's module on first use

The names below are imported when first used, so that ``import arfm.core.settings`` (which the
command line reads for its options) does not load torch.

A training step with ARFM, in any loop::

    per_sample = per_sample_mse(v_pred, target_velocity(actions, noise), action_is_pad)  # [B]
    w, stats = arfm_weights(advantages, per_sample, lam=5e-4)                           # [B]
    loss = weighted_loss(per_sample, w)

With ``lam="auto"`` pass ``calibrator=LamCalibrator(target_ess=0.8)`` (one per run, checkpointed
with it: it holds running means of the batch statistics).
"""

from arfm.core.lazy import exports

_NAMES = {
    "AlphaSolverConfig": "arfm.core.settings",
    "LamCalibrator": "arfm.core.lam_auto",
    "arfm_weights": "arfm.core.weights",
    "euler_integrate": "arfm.core.flow",
    "fixed_alpha_weights": "arfm.core.weights",
    "interpolate": "arfm.core.flow",
    "leave_one_out_advantage": "arfm.core.returns",
    "masked_mean": "arfm.core.reduce",
    "objective_j": "arfm.core.alpha",
    "per_sample_mse": "arfm.core.reduce",
    "return_to_go": "arfm.core.returns",
    "sample_time": "arfm.core.flow",
    "solve_alpha": "arfm.core.alpha",
    "target_velocity": "arfm.core.flow",
    "uniform_weights": "arfm.core.weights",
    "weighted_loss": "arfm.core.reduce",
}
__all__ = sorted(_NAMES)
__getattr__, __dir__ = exports(__name__, _NAMES)
