"""Variants of the TROCA mind's one_cell run (issue: the mind, part 1, "Done when"): a robot
that starts with a low battery goes to charge and never falls below 5 %, and two runs of the
same scenario and seed are byte-identical.  Apart from the 20-minute run of
test_troca_one_cell.py so that the test runner's workers can take them in parallel.
"""

from __future__ import annotations

import json

import pytest
import yaml

from troca_drake import simulation
from troca_drake.scenario import load_scenario
from test_troca_one_cell import troca_variant


def test_low_battery_goes_to_charge_and_never_below_five_percent(one_cell_text, tmp_path):
    text = troca_variant(one_cell_text, duration=240.0)
    raw = yaml.safe_load(text)
    raw["robots"][0]["battery"]["initial"] = 0.15
    scenario = load_scenario(data=yaml.safe_dump(raw))
    simulation.run(scenario, out_dir=tmp_path, progress=False, replay=False)
    m = json.loads((tmp_path / "metrics.json").read_text())
    robot = m["robots"]["troca_1"]
    assert robot["min_battery"] >= 0.05
    assert robot["final_battery"] > 0.15            # it reached the charger and charged
    assert m["mind"]["troca_1"]["plan_time_s"]["GoToEnergySpot"] > 100.0
    assert m["mind"]["troca_1"]["drives"]["Energy"]["max"] == pytest.approx(0.9)


def test_troca_runs_are_byte_identical(one_cell_text, tmp_path):
    """Same scenario and seed, the TROCA mind (with Soar's System 2): identical files."""
    text = troca_variant(one_cell_text, duration=40.0)
    outs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        simulation.run(load_scenario(data=text), out_dir=out, progress=False, replay=False)
        outs.append(out)
    for name in ("metrics.json", "log.mcap"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name
    m = json.loads((outs[0] / "metrics.json").read_text())
    assert m["mind"]["troca_1"]["plan_time_s"]["ProvideTransportation"] > 0
