"""Shared fixtures: the one_cell scenario, its YAML text, and one finished scripted run."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parents[1]
ONE_CELL = ROOT / "scenarios" / "one_cell.yaml"


@pytest.fixture(scope="session")
def one_cell_path() -> Path:
    return ONE_CELL


@pytest.fixture(scope="session")
def one_cell_text() -> str:
    """The YAML text of one_cell, for inline variants via load_scenario(data=...)."""
    return ONE_CELL.read_text()


@pytest.fixture(scope="session")
def one_cell():
    from troca_drake.scenario import load_scenario
    return load_scenario(str(ONE_CELL))


@pytest.fixture(scope="session")
def one_cell_factory(one_cell):
    """build(one_cell) with the scripted controller and no logger (read-only use)."""
    from troca_drake.factory import build
    return build(one_cell)


@pytest.fixture(scope="session")
def scripted_run(tmp_path_factory):
    """A full 60 s scripted run of one_cell (replay off), run once per session."""
    from troca_drake import simulation
    from troca_drake.scenario import load_scenario
    scenario = load_scenario(str(ONE_CELL), overrides=["duration=60"])
    out = tmp_path_factory.mktemp("one_cell_run")
    return simulation.run(scenario, out_dir=out, replay=False, progress=False)
