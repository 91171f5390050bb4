"""Flow policies behind one protocol (:class:`FlowPolicy`): the built-in pi0_mini and its
ReinboT and RECAP-style variants."""

from arfm.core.lazy import exports

_NAMES = {
    "FlowPolicy": "arfm.policies.protocol",
    "Pi0Mini": "arfm.policies.pi0_mini",
    "Pi0MiniConfig": "arfm.policies.settings",
    "RecapConfig": "arfm.policies.settings",
    "RecapPi0Mini": "arfm.policies.recap",
    "ReinboTConfig": "arfm.policies.settings",
    "ReinboTPi0Mini": "arfm.policies.reinbot",
}
__all__ = sorted(_NAMES)
__getattr__, __dir__ = exports(__name__, _NAMES)
