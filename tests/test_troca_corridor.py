"""Robots among robots (the mind's part 2): a head-on meeting in a corridor gets resolved.

Two TROCA robots each carry a package to the far end of a 16 x 4 m corridor,
so they meet head-on halfway.  The one with the younger request steps aside
(negotiated over `intent` / `negotiate` messages), the other passes, and both
deliver without touching anything.
"""

from __future__ import annotations

import json

from troca_drake import simulation
from troca_drake.scenario import load_scenario

CORRIDOR = """
name: corridor
seed: 3
duration: 100.0
time_step: 0.01
controller: troca
floor: {size: [16.0, 4.0], wall_height: 2.0, wall_thickness: 0.2}
cells:
  - name: cell_w
    polygon: [[0.0, 0.0], [1.2, 0.0], [1.2, 4.0], [0.0, 4.0]]
    height: 1.5
    spots:
      - {name: w_spot, tag: 1, pose: [0.95, 2.0, 0.0], role: both, height: 0.5}
  - name: cell_e
    polygon: [[14.8, 0.0], [16.0, 0.0], [16.0, 4.0], [14.8, 4.0]]
    height: 1.5
    spots:
      - {name: e_spot, tag: 2, pose: [15.05, 2.0, 180.0], role: both, height: 0.5}
packages:
  - {tag: 200, contents: west_to_east, location: w_spot, destination: e_spot}
  - {tag: 201, contents: east_to_west, location: e_spot, destination: w_spot}
robots:
  - {name: troca_1, tag: 40, pose: [11.0, 2.0, 0.0], slots: 4}
  - {name: troca_2, tag: 41, pose: [5.0, 2.0, 180.0], slots: 4}
"""


def test_a_head_on_corridor_meeting_is_resolved(tmp_path):
    simulation.run(load_scenario(data=CORRIDOR), out_dir=tmp_path, progress=False, replay=False)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["requests"]["created"] == 2 and m["requests"]["delivered"] == 2
    assert m["safety"]["collisions"] == 0 and m["packages"]["unaccounted"] == 0
    traffic = [m["mind"][r]["traffic"] for r in ("troca_1", "troca_2")]
    # They did meet: one proposed and the other yielded; no deadlock was needed to break it.
    assert sum(t["proposals"] for t in traffic) > 0 and sum(t["yields"] for t in traffic) > 0
    assert sum(t["deadlocks"] for t in traffic) == 0
