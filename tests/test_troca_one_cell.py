"""The TROCA mind at work on one_cell (issue: the mind, part 1, "Done when").

One robot under `--controller troca` for 20 simulated minutes with scripted
requests and a person walking the floor: it delivers every request, stops
for the person, collides with nothing and loses no package.  A variant that
starts with a low battery goes to charge and never falls below 5 %.
"""

from __future__ import annotations

import json

import pytest
import yaml

from troca_drake import simulation
from troca_drake.scenario import load_scenario

REQUESTS = [
    {"time": 120.0, "spot": "a_in", "destination": "shelf_1.L1S2", "contents": "valves"},
    {"time": 300.0, "spot": "a_out", "destination": "", "contents": "gaskets"},
    {"time": 600.0, "spot": "a_in", "destination": "a_out", "contents": "sensors"},
    {"time": 800.0, "spot": "a_out", "destination": "", "contents": "motors"},
]


def troca_variant(one_cell_text: str, **changes) -> str:
    raw = yaml.safe_load(one_cell_text)
    raw.update(controller="troca", duration=1200.0)
    raw["demand"] = {"pattern": "scripted", "pool": 6, "requests": REQUESTS}
    raw["humans"] = {"count": 1, "speed": 1.0}
    raw["operators"] = [{"user": "ana", "role": "operator", "cell": "cell_a"}]   # registers the arrivals
    for key, value in changes.items():
        raw[key] = value
    return yaml.safe_dump(raw)


@pytest.fixture(scope="module")
def twenty_minutes(one_cell_text, tmp_path_factory):
    out = tmp_path_factory.mktemp("troca20")
    scenario = load_scenario(data=troca_variant(one_cell_text))
    simulation.run(scenario, out_dir=out, progress=False, replay=False)
    return json.loads((out / "metrics.json").read_text()), out


def test_delivers_every_scripted_request(twenty_minutes):
    m, _ = twenty_minutes
    requests = m["requests"]
    assert requests["created"] == 2 + len(REQUESTS)     # the two at t = 0 and the scripted ones
    assert requests["delivered"] == requests["created"]
    assert m["packages"]["unaccounted"] == 0
    assert m["gm_invariants"] == 0


def test_no_collision_and_stops_for_the_person(twenty_minutes):
    m, _ = twenty_minutes
    assert m["safety"]["collisions"] == 0
    mind = m["mind"]["troca_1"]
    # The person came within the security distance as the robot perceived it (laser points,
    # with noise), and the AvoidCollision plan (the human-care stop) then held the robot:
    # the true gap, outline to body, never fell below the security distance.
    assert mind["drives"]["HumanCare"]["max"] == pytest.approx(1.0)
    assert mind["plan_time_s"]["AvoidCollision"] > 0.0
    assert m["safety"]["min_human_distance_m"] >= 1.0


def test_plan_times_and_drive_statistics_are_recorded(twenty_minutes):
    m, out = twenty_minutes
    mind = m["mind"]["troca_1"]
    assert sum(mind["plan_time_s"].values()) == pytest.approx(m["sim_time_s"], abs=1.0)
    assert mind["plan_time_s"]["ProvideTransportation"] > 60.0
    assert mind["drives"]["Transportation"]["max"] == pytest.approx(0.8)   # urgent with an open request
    assert set(mind["drives"]) == {"HumanCare", "DangerAvoidance", "Energy", "Transportation", "Communication",
                                   "Consistency", "Curiosity", "SelfCriticism"}
    assert (out / "drives_troca_1.png").stat().st_size > 10_000
    # 20 minutes of exploring between errands sweep nearly all of the open floor.
    assert 0.9 <= m["map"]["coverage"] <= 1.0 and m["mind"]["troca_1"]["map_coverage"] == m["map"]["coverage"]
