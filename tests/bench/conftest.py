"""Bench fixtures: the `ci` preset's `tiny` dataset, collected and labelled once per session."""

import shutil

import pytest


@pytest.fixture(scope="session")
def _ci_tiny_data(tmp_path_factory):
    from arfm.bench.config import BenchConfig
    from arfm.bench.protocols import prepare_suite

    root = tmp_path_factory.mktemp("ci-bench")
    cfg = BenchConfig(protocol="multitask", preset="ci", seeds=(0,), out=str(root), progress=False)
    return prepare_suite(cfg, "tiny")


@pytest.fixture
def ci_bench_out(_ci_tiny_data, tmp_path):
    """An --out for a `ci`-preset bench on `tiny` that already holds the suite's collected and
    labelled dataset (a copy: the protocol under test reuses it as a resumed bench would, and
    collects nothing). The end-to-end tests of collection and labelling make their own."""

    def make(name: str):
        out = tmp_path / name
        shutil.copytree(_ci_tiny_data, out / "data" / "tiny")
        return out

    return make
