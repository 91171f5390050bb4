"""The objectives' settings (``--objective.arfm.*``, ``--objective.rwr.*``), importable without
torch."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ARFMConfig:
    """arfm's settings beside Algorithm 1's (``--objective.arfm.paper_exp_energy``)."""

    paper_exp_energy: bool = False
    """Weight by softmax(alpha* exp(R)) as Algorithm 2 prints it instead of softmax(alpha* R) (docs/algorithm.md calls it a typo)."""


@dataclass(frozen=True)
class RWRConfig:
    """rwr's settings (``--objective.rwr.beta``)."""

    beta: float = 1.0
    """Temperature beta: weights softmax(R / beta), i.e. a fixed alpha = 1 / beta (1 on standardised advantages is their standard deviation)."""
