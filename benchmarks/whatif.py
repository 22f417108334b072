"""What-if measurements for the "(b) drivers" benchmark: candidate speed-ups tried
by patching classes in this process only (no source file changes), one
subprocess per variant, run one after another.

    python benchmarks/whatif.py [--robots 10] [--duration 20] [--variants baseline immutable ...]

Variants (combine with '+', e.g. immutable+discrete_plant):
  baseline        the code as it is
  immutable       frozen interface/state dataclasses get `__deepcopy__ = return self`,
                  so Value[object].Clone (every unrestricted update's state copy,
                  every set_value) no longer deep-copies immutable values
  discrete_plant  MultibodyPlantConfig(use_sampled_output_ports=False): the plant
                  steps as a discrete update, not an unrestricted one, so the
                  simulator stops re-querying every system's witness functions
                  after each plant step
  custody_rate    PackageCustody's geometry_pose recomputed at most once per
                  custody period (0.05 s) instead of at every plant step, where
                  SceneGraph's pose update for the (filtered) contact query pulls it.
                  An estimate only: the cache lives on the system, not the context.
  slow_rates      factory.DRIVER_PERIOD 0.05 -> 0.1 s (base and arm drivers, custody,
                  protective fields) and BATTERY_PERIOD 0.1 -> 0.5 s: the lever of event rates
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
FROZEN_MODULES = ("troca_drake.interfaces", "troca_drake.systems.arm_driver", "troca_drake.systems.base_driver",
                  "troca_drake.systems.packages", "troca_drake.systems.scripted", "troca_drake.systems.display")


def patch_immutable() -> None:
    for name in FROZEN_MODULES:
        module = importlib.import_module(name)
        for value in vars(module).values():
            if (isinstance(value, type) and dataclasses.is_dataclass(value) and value.__module__ == name
                    and value.__dataclass_params__.frozen):
                value.__deepcopy__ = lambda self, memo: self


def patch_discrete_plant() -> None:
    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
    from troca_drake import factory

    def add_plant(builder, scenario):
        return AddMultibodyPlant(MultibodyPlantConfig(
            time_step=scenario.time_step, discrete_contact_approximation=factory.PLANT_SOLVER,
            use_sampled_output_ports=False), builder)
    factory.add_plant = add_plant


def patch_no_plant_collision() -> None:
    """The plant registers no proximity geometry, so it never evaluates the contact query."""
    from pydrake.multibody.plant import MultibodyPlant
    from troca_drake.systems import world
    world._Registrar.solid_orig = world._Registrar.solid
    def solid(self, name, X, shape, color, collide=True):
        return world._Registrar.solid_orig(self, name, X, shape, color, collide=False)
    world._Registrar.solid = solid
    MultibodyPlant.RegisterCollisionGeometry = lambda *a, **k: None
    import troca_drake.paths as paths, tempfile, re
    text = re.sub(r"<collision.*?</collision>", "", paths.MIR100_URDF.read_text(), flags=re.S)
    tmp = Path(tempfile.mkdtemp()) / "mir100.urdf"
    tmp.write_text(text)
    paths.MIR100_URDF = tmp


def patch_custody_rate() -> None:
    from troca_drake.systems.packages import PackageCustody
    original = PackageCustody._calc_geometry_pose

    def cached(self, context, output):
        key = (int(context.get_time() / 0.05 + 1e-9), id(self._custody(context)))
        memo = getattr(self, "_whatif_memo", None)
        if memo is not None and memo[0] == key:
            output.set_value(memo[1])
            return
        original(self, context, output)
        self._whatif_memo = (key, output.get_value().Clone() if hasattr(output.get_value(), "Clone")
                             else output.get_value())
    PackageCustody._calc_geometry_pose = cached


def patch_slow_rates() -> None:
    from troca_drake import factory
    factory.DRIVER_PERIOD = 0.1
    factory.BATTERY_PERIOD = 0.5


PATCHES = {"slow_rates": patch_slow_rates, "baseline": lambda: None, "immutable": patch_immutable,
           "discrete_plant": patch_discrete_plant, "custody_rate": patch_custody_rate,
           "no_plant_collision": patch_no_plant_collision}


def child(variant: str, robots: int, duration: float) -> None:
    for part in variant.split("+"):
        PATCHES[part]()
    sys.path.insert(0, str(HERE))
    from fleet import fleet_scenario
    from rtf import measure_drivers
    m = measure_drivers(fleet_scenario(robots, duration=duration), duration)
    print(json.dumps({"variant": variant, "robots": robots, "rtf": m.rtf, "wall_s": m.wall_s,
                      "failure": m.failure, "notes": m.notes}))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, default=10)
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--variants", nargs="+", default=[
        "baseline", "immutable", "discrete_plant", "custody_rate", "slow_rates",
        "immutable+discrete_plant+custody_rate", "immutable+discrete_plant+custody_rate+slow_rates"])
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        child(args.child, args.robots, args.duration)
        return 0
    print(f"1-min load average at start: {os.getloadavg()[0]:.2f}\n")
    print("| variant | robots | RTF | wall s | solver failure | notes |\n| --- | ---: | ---: | ---: | --- | --- |")
    for variant in args.variants:
        out = subprocess.run([sys.executable, __file__, "--child", variant, "--robots", str(args.robots),
                              "--duration", str(args.duration)], capture_output=True, text=True)
        if out.returncode != 0:
            print(f"| {variant} | {args.robots} | - | - | crashed: {out.stderr.strip().splitlines()[-1:]} | |")
            continue
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"| {variant} | {r['robots']} | {r['rtf']:.1f} | {r['wall_s']:.2f} | "
              f"{r['failure'] or 'no'} | {'; '.join(r['notes'])} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
