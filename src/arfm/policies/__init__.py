"""Flow policies behind one protocol (:class:`FlowPolicy`): the built-in pi0_mini and its
ReinboT and RECAP-style variants."""

from arfm.policies.pi0_mini import Pi0Mini, Pi0MiniConfig
from arfm.policies.protocol import FlowPolicy
from arfm.policies.recap import RecapConfig, RecapPi0Mini
from arfm.policies.reinbot import ReinboTConfig, ReinboTPi0Mini

__all__ = [
    "FlowPolicy",
    "Pi0Mini",
    "Pi0MiniConfig",
    "RecapConfig",
    "RecapPi0Mini",
    "ReinboTConfig",
    "ReinboTPi0Mini",
]
