"""The protocol registry: every protocol of the bench is one entry, and a new protocol is one
class and one entry (docs/design.md, "How to add a protocol")."""

import dataclasses
import re

import pytest

from arfm.bench import protocols
from arfm.bench.config import BenchConfig
from arfm.bench.protocol import Protocol, Unit, entries
from arfm.bench.registry import PROTOCOLS
from arfm.cli import main

NAMES = ("multitask", "perturbation", "fewshot", "continual", "ablation", "sampling")


def test_the_registry_holds_every_protocol_by_its_name_in_order():
    assert tuple(PROTOCOLS) == NAMES
    for name, protocol in PROTOCOLS.items():
        assert isinstance(protocol, Protocol) and protocol.name == name
        cfg = BenchConfig(protocol=name, preset="ci", seeds=(0,), out="nowhere")
        assert cfg.definition is protocol and cfg.noise == protocol.noise


def test_an_unknown_protocol_is_refused_with_the_list_of_names():
    told = f"--protocol must be one of {NAMES}, got 'toy'"
    with pytest.raises(ValueError, match=re.escape(told)):
        BenchConfig(protocol="toy", preset="ci", out="nowhere")


@dataclasses.dataclass(frozen=True)
class Quick(Unit):
    """A toy unit: its method trained for a quarter of the preset's steps."""

    def configure(self, base):
        return dataclasses.replace(base, steps=max(1, base.steps // 4), noise=Toy.noise)


class Toy(Protocol):
    """One noise level, one unit per method, on the preset's suites."""

    name = "toy"
    noise = (0.05,)

    def units(self, cfg):
        return entries([Quick(f"{m}-quick", m) for m in cfg.methods], cfg.methods)


@pytest.fixture
def toy(monkeypatch):
    monkeypatch.setitem(PROTOCOLS, "toy", Toy())


def test_a_registered_protocol_plans_its_units_without_running_anything(toy, tmp_path):
    out = tmp_path / "toy"
    cfg = BenchConfig(
        protocol="toy", preset="ci", seeds=(0, 1), out=str(out), methods=("fm", "arfm")
    )
    assert cfg.suites == ("tiny",) and cfg.noise == (0.05,)
    assert cfg.names == ["fm-quick", "arfm-quick"]
    items = protocols.plan(cfg)
    assert [i["what"] for i in items] == [
        "collect tiny", "label tiny",
        "train tiny fm-quick seed 0", "eval tiny fm-quick seed 0 noise 0.05",
        "train tiny fm-quick seed 1", "eval tiny fm-quick seed 1 noise 0.05",
        "train tiny arfm-quick seed 0", "eval tiny arfm-quick seed 0 noise 0.05",
        "train tiny arfm-quick seed 1", "eval tiny arfm-quick seed 1 noise 0.05",
    ]  # fmt: skip
    assert not any(i["done"] for i in items)
    protocols.check_bench(cfg)  # every configuration it would build
    assert not out.exists()
    # the shared options work for it as for the built-in protocols
    assert dataclasses.replace(cfg, arms=("arfm-quick",)).names == ["arfm-quick"]
    with pytest.raises(ValueError, match="--arms: fm not among the toy runs of these --methods"):
        dataclasses.replace(cfg, arms=("fm",))
    with pytest.raises(ValueError, match="--sequences is an option of --protocol continual"):
        dataclasses.replace(cfg, sequences=("G2>G1+O1",))


def test_the_command_line_offers_a_registered_protocol(toy, tmp_path, capsys):
    out = tmp_path / "toy"
    args = ["bench", "--protocol", "toy", "--preset", "ci", "--seeds", "0", "--out", str(out)]
    assert main([*args, "--methods", "fm", "--dry_run"]) == 0
    listed = capsys.readouterr().out
    assert "[todo] train tiny fm-quick seed 0" in listed and "0 of 4 done" in listed
    assert not out.exists()
