"""Training objectives, one file each: fm (pi0), rwr, arfm, reinbot. See :mod:`arfm.objectives.base`."""

from arfm.core.lazy import exports

_NAMES = {
    "AdaptiveReinforcedFlowMatching": "arfm.objectives.arfm",
    "FlowMatching": "arfm.objectives.fm",
    "Objective": "arfm.objectives.base",
    "ReinboTFlowMatching": "arfm.objectives.reinbot",
    "RewardWeightedRegression": "arfm.objectives.rwr",
}
__all__ = sorted(_NAMES)
__getattr__, __dir__ = exports(__name__, _NAMES)
