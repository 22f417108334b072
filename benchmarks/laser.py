"""Cost of the S300 scanners on paper_factory (3 robots, then 10)."""
import copy, math, time
import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.analysis import Simulator
from troca_drake.scenario import load_scenario, Robot
from troca_drake import factory
from troca_drake.systems import world as W, robot as R, laser as L


def build(sc):
    b = DiagramBuilder()
    plant, sg = factory.add_plant(b, sc)
    w = W.add_world(plant, sc, scene_graph=sg)
    hs = [R.add_robot(plant, r.name, (r.pose[0], r.pose[1], math.radians(r.pose[2]))) for r in sc.robots]
    plant.Finalize()
    for h in hs:
        R.add_robot_footprint(plant, sg, h)
    custody = factory.add_packages(b, sg, plant, sc, w, hs)
    L.add_lasers(b, plant, sg, {h.name: h for h in hs}, sc)
    lasers = [s for s in b.GetSystems() if isinstance(s, L.S300Scanners)][0]
    d = b.Build()
    ctx = d.CreateDefaultContext()
    cc = custody.GetMyContextFromRoot(ctx)
    for h in hs:
        custody.GetInputPort(f"{h.name}.gripper_event").FixValue(cc, None)
    return d, ctx, lasers


def timeit(f, n=50, repeats=7):
    f()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def main():
    # The scanners alone: no people or demand, whose systems this bare build does not wire.
    base = load_scenario("scenarios/paper_factory.yaml", overrides=["humans.count=0", "demand.pattern=none"])
    extra = [(8.0, 12.0, 0.0), (15.0, 9.0, 45.0), (20.0, 12.0, -90.0), (25.0, 15.0, 180.0),
             (32.0, 10.0, 90.0), (36.0, 14.0, 30.0), (30.0, 7.5, 0.0)]
    for n_robots in (3, 10):
        sc = copy.deepcopy(base)
        for i, (x, y, yaw) in enumerate(extra[:n_robots - 3]):
            sc.robots.append(Robot(name=f"troca_{4 + i}", tag=33 + i, pose=[x, y, yaw]))
        d, ctx, lasers = build(sc)
        lctx = lasers.GetMyContextFromRoot(ctx)
        query = lasers.get_query_input_port().Eval(lctx)
        sec = lasers.section(query.inspector())
        K = 2 * n_robots
        t_true = timeit(lambda: lasers.true_ranges(query))
        t_dyn = timeit(lambda: sec.dynamic_segments(query))
        state = lasers.AllocateDiscreteVariables()
        t_event = timeit(lambda: lasers._update(lctx, state))
        # Also: the event through the simulator (12.5 Hz) vs. nothing else to do.
        sim = Simulator(d, ctx)
        sim.Initialize()
        print(f"{n_robots} robots, {K} scanners: static segments {len(sec.static_segments)}, "
              f"dynamic geometries {len(sec.dynamic_ids)}")
        print(f"  dynamic cut {t_dyn*1e3:.3f} ms; all-scanner cast (true ranges) {t_true*1e3:.3f} ms "
              f"= {t_true/K*1e3:.3f} ms/scan; full event (noise, state) {t_event*1e3:.3f} ms "
              f"= {t_event/K*1e3:.3f} ms/scan; per simulated second at 12.5 Hz: {12.5*t_event*1e3:.1f} ms")
        ports = [lasers.GetOutputPort(f"{r.name}.scan_front") for r in sc.robots]
        sim.AdvanceTo(0.01)
        t_out = timeit(lambda: [p.Eval(lctx) for p in ports], 50)
        # one-scanner cast for the paper's "per scan" figure
        xy, yaw = np.array([[10.445, 10.29]]), np.array([math.pi / 4])
        segs = np.vstack([sec.static_segments, sec.dynamic_segments(query)[0]])
        t_one = timeit(lambda: L.cast_many(xy, yaw, segs, one_sided=True))
        t_one2 = timeit(lambda: L.cast_many(xy, yaw, segs, one_sided=False))
        print(f"  single-scanner cast {t_one*1e3:.3f} ms (two-sided {t_one2*1e3:.3f} ms); "
              f"output eval (cached) {t_out*1e6/len(ports):.1f} us/port")


main()
