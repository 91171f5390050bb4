"""The protocols of `arfm bench` by name, in the order ``--help`` lists them: one entry per
protocol module (docs/design.md, "How to add a protocol")."""

from __future__ import annotations

from arfm.bench.ablation import Ablation
from arfm.bench.continual import Continual
from arfm.bench.fewshot import FewShot
from arfm.bench.multitask import Multitask, Perturbation
from arfm.bench.protocol import Protocol
from arfm.bench.sampling import Sampling

PROTOCOLS: dict[str, Protocol] = {
    p.name: p for p in (Multitask(), Perturbation(), FewShot(), Continual(), Ablation(), Sampling())
}
