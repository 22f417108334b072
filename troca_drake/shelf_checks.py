"""Which shelf slots an inventory pass checks, for a scenario's shelves.

The Exploration codelet's inventory pass drives along a shelf face
(`mind.multistep.shelf_passes`).  A slot is checked when the cameras have it in
close view: its tag read, and a package standing there in clear view past the
boards and lips (`mind.perception.locations_viewed`).  `pass_checks` places the
first robot at evenly spaced poses of each pass, runs the cameras' geometric
model there, and collects the slots in close view: what a scenario's shelf
geometry lets the robots keep in inventory.  No simulation runs.
"""

from __future__ import annotations

import numpy as np

from troca_drake.factory import build, static_map
from troca_drake.mind.multistep import shelf_passes
from troca_drake.mind.perception import FactoryMap, locations_viewed
from troca_drake.scenario import Scenario, locations
from troca_drake.systems.camera import GeometricTagDetector


def pass_checks(scenario: Scenario, samples: int = 11) -> dict[str, tuple[frozenset, frozenset]]:
    """{shelf: (slots checked on its pass, all its slots)}, the first robot at `samples`
    poses from the pass's start to its end."""
    factory = build(scenario, controller="none")
    detector = next(s for s in factory.diagram.GetSystems() if isinstance(s, GeometricTagDetector))
    context = factory.diagram.CreateDefaultContext()
    plant_context = factory.plant.GetMyMutableContextFromRoot(context)
    robot = next(iter(factory.robots))
    base = factory.robots[robot].handles.base
    fmap = FactoryMap.from_scenario(scenario, robot, static_map(scenario))
    slots = [loc.name for loc in locations(scenario) if loc.kind == "shelf_slot"]
    out = {}
    for shelf, start, end in shelf_passes(fmap):
        viewed = set()
        for f in np.linspace(0.0, 1.0, samples):
            pose = np.array(start) + f * (np.array(end) - np.array(start))
            factory.plant.SetPositions(plant_context, base, pose)
            after = context.Clone()
            factory.diagram.CalcForcedUnrestrictedUpdate(context, after.get_mutable_state())
            detections = detector.GetMyContextFromRoot(after).get_abstract_state(0).get_value()
            viewed |= {name for name, _ in locations_viewed(detections, tuple(pose), fmap)}
        mine = frozenset(name for name in slots if name.startswith(shelf + "."))
        out[shelf] = (frozenset(viewed) & mine, mine)
    return out
