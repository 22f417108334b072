"""The Python API for a run: scenario -> simulation -> outputs and a result object.

    from troca_drake import simulation
    scenario = simulation.load("scenarios/one_cell.yaml", overrides=["duration=30"])
    result = simulation.run(scenario, out_dir="out/one_cell")
    print(result.metrics["deliveries"])

The command line (`troca run`) is a thin layer over `run`.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import math
import os
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator

from troca_drake import plots
from troca_drake.factory import TRACE_PERIOD, DRIVER_PERIOD, Factory, build
from troca_drake.scenario import Scenario, load_scenario
from troca_drake.systems.general_manager import check_invariants
from troca_drake.systems.slam import ate_rmse
from troca_drake.systems.world import static_obstacles


@dataclass
class RunResult:
    """What a run produced: simulation metrics (deterministic) and wall-clock timing."""

    scenario: Scenario
    metrics: dict
    timing: dict
    out_dir: Path | None = None
    files: list[str] = field(default_factory=list)

    def metric(self, dotted: str):
        """A metric by dotted path, e.g. result.metric("robots.troca_1.distance_m")."""
        value = self.metrics
        for key in dotted.split("."):
            value = value[key]
        return value


def load(path: str | os.PathLike, overrides: list[str] | None = None) -> Scenario:
    """Load and validate a scenario file, with `key=value` overrides."""
    return load_scenario(str(path), overrides=overrides or [])


def _set(tree: dict, dotted: str, value) -> None:
    keys = dotted.split(".")
    for key in keys[:-1]:
        tree = tree.setdefault(key, {})
    tree[keys[-1]] = value


def _clean(value):
    """Round floats so metrics.json reads well; exact repeatability is unaffected."""
    if isinstance(value, float):
        return float(f"{value:.6g}") if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def collect_metrics(factory: Factory, context) -> dict:
    """The run's metrics as a nested dict, from the diagram context alone."""
    scenario = factory.scenario
    custody_ctx = factory.custody.GetMyContextFromRoot(context)
    custody = factory.custody.GetOutputPort("custody").Eval(custody_ctx)
    flat = {
        "scenario": scenario.name,
        "seed": scenario.seed,
        "sim_time_s": context.get_time(),
        "deliveries": custody.deliveries,
        "deliveries_to_destination": custody.delivered_to_destination,
        "packages.total": len(custody.packages),
        "packages.unaccounted": factory.custody.unaccounted(custody),
        "packages.picks": custody.picks,
        "packages.failed_picks": custody.failed_picks,
        "packages.places": custody.places,
    }
    flat.update(factory.metrics.summary(factory.metrics.GetMyContextFromRoot(context)))
    ops = factory.operations
    registry = ops.gm.registry(ops.gm.GetMyContextFromRoot(context))
    flat.update(ops.gm.metrics(ops.gm.GetMyContextFromRoot(context)))
    # No request is ever lost: the GM's own invariant check, over the final registry.
    flat["gm_invariants"] = len(check_invariants(registry))
    flat.update(ops.network.metrics(ops.network.GetMyContextFromRoot(context)))
    hours = context.get_time() / 3600.0
    if hours > 0 and factory.robots:
        flat["deliveries_per_robot_hour"] = flat["requests.delivered"] / (hours * len(factory.robots))
    if ops.demand is not None:
        demand = ops.demand.GetOutputPort("demand").Eval(ops.demand.GetMyContextFromRoot(context))
        flat["demand.planned"] = ops.demand.planned
        flat["demand.arrived"] = len(demand.arrivals)
        flat["demand.deferred"] = demand.deferred
        flat["packages.arrivals"] = custody.arrivals
        flat["packages.departures"] = custody.departures
    if factory.humans is not None:
        truth = factory.humans.GetOutputPort("humans").Eval(factory.humans.GetMyContextFromRoot(context))
        flat.update(inventory_metrics(truth.perturbations, registry.discrepancies, context.get_time()))
    if factory.tag_metrics is not None:
        flat.update(factory.tag_metrics.summary(factory.tag_metrics.GetMyContextFromRoot(context)))
    flat.update(slam_metrics(factory, context))
    flat.update(mind_metrics(factory, context))
    for name, hw in factory.robots.items():
        battery_ctx = hw.battery.GetMyContextFromRoot(context)
        final = float(hw.battery.GetOutputPort("battery").Eval(battery_ctx)[0])
        flat[f"robots.{name}.final_battery"] = final
        # FleetMetrics samples the battery before its own update at the same instant.
        flat[f"robots.{name}.min_battery"] = min(flat[f"robots.{name}.min_battery"], final)
        flat[f"robots.{name}.energy_wh"] = float(hw.battery.GetOutputPort("energy_used").Eval(battery_ctx)[0]) / 3600.0
        if name in factory.controllers and hasattr(factory.controllers[name], "progress"):
            progress = factory.controllers[name].progress(factory.controllers[name].GetMyContextFromRoot(context))
            flat[f"robots.{name}.commands_succeeded"] = progress.succeeded
            flat[f"robots.{name}.commands_failed"] = progress.failed
    tree: dict = {}
    for key in sorted(flat):
        _set(tree, key, flat[key])
    return _clean(tree)


def _trace(factory: Factory, context, key: str) -> np.ndarray:
    """A logged vector trace as rows (x, y, t)."""
    log = factory.traces[key].FindLog(context)
    return np.c_[log.data()[0], log.data()[1], log.sample_times()]


def slam_metrics(factory: Factory, context) -> dict:
    """ATE of SLAM and of raw odometry against ground truth, per robot and fleet-wide."""
    out, slam_err, odo_err, n = {}, 0.0, 0.0, 0
    for name in factory.slams:
        truth = _trace(factory, context, f"{name}.base_state")
        if len(truth) < 2:
            continue
        # slam_pose at t estimates the pose at t - DRIVER_PERIOD (it reads the driver's
        # odometry one driver period late): compare it with the truth at that time.
        estimate = _trace(factory, context, f"{name}.slam_pose")
        estimate[:, 2] -= DRIVER_PERIOD
        slam = ate_rmse(truth, estimate)
        odometry = ate_rmse(truth, _trace(factory, context, f"{name}.odometry"))
        out[f"robots.{name}.slam.ate_rmse_m"] = slam
        out[f"robots.{name}.slam.odometry_ate_rmse_m"] = odometry
        slam_err, odo_err, n = slam_err + slam ** 2 * len(truth), odo_err + odometry ** 2 * len(truth), n + len(truth)
        degraded = factory.robots[name].outputs["slam_degraded"]
        out[f"robots.{name}.slam.degraded_at_end"] = bool(
            degraded.Eval(degraded.get_system().GetMyContextFromRoot(context))[0] > 0.5)
    if n:
        out["slam.ate_rmse_m"] = math.sqrt(slam_err / n)
        out["slam.odometry_ate_rmse_m"] = math.sqrt(odo_err / n)
    return out


REPORT_WITHIN = 600.0   # s, a perturbation counts as reported when a robot reports it this soon


def net_perturbations(perturbations, discrepancies) -> tuple[list, int]:
    """The perturbations a registry has to follow, and how many put-downs were undone.

    A person's put-down of package P at L (``moved`` or ``returned``) that a take of P from L
    (``removed``) undoes before any robot reported P leaves nothing to report of its own:
    a ``returned`` then taken again leaves P carried away, as it was; a ``moved`` from A
    then taken again is P removed from A, from its first take (seed 19: 212 lay on a shelf
    for 15 s between two people's hands, then was carried 659 s out of every camera's sight)."""
    out, undone = [], 0
    for p in sorted(perturbations, key=lambda q: q.time):
        last = next((k for k in range(len(out) - 1, -1, -1) if out[k].package == p.package), None)
        prev = out[last] if last is not None else None
        if p.kind == "removed" and prev is not None and prev.kind in ("moved", "returned") \
                and prev.target == p.source \
                and not any(d.tag == p.package and prev.start <= d.time < p.time for d in discrepancies):
            undone += 1
            if prev.kind == "returned":
                del out[last]
            else:
                out[last] = dataclasses.replace(p, source=prev.source, taken_at=prev.start)
            continue
        out.append(p)
    return out, undone


def inventory_metrics(perturbations, discrepancies, t_end: float) -> dict:
    """How many of the people's perturbations the robots reported to the GM, and how fast.

    A perturbation of package P begun at time t (``Perturbation.start``: a moved
    package's take, when its place went empty) is reported by the first robot
    discrepancy about P (missing where it was, misplaced where it went) at or
    after t; within REPORT_WITHIN it counts as reported.  Perturbations younger
    than REPORT_WITHIN at the end of the run and not yet reported are left out
    of `inventory.due` (they still had time).  Put-downs undone before anyone
    reported them are netted out first (``net_perturbations``; `inventory.undone`)."""
    perturbations, undone = net_perturbations(perturbations, discrepancies)
    delays, due = [], 0
    for p in perturbations:
        first = min((d.time for d in discrepancies if d.tag == p.package and d.time >= p.start), default=None)
        delay = None if first is None else first - p.start
        if delay is not None and delay <= REPORT_WITHIN:
            delays.append(delay)
            due += 1
        elif t_end - p.start >= REPORT_WITHIN:
            due += 1
    out = {"inventory.perturbations": len(perturbations), "inventory.due": due,
           "inventory.reported": len(delays), "inventory.undone": undone}
    if delays:
        out.update({"inventory.report_delay_s.mean": sum(delays) / len(delays),
                    "inventory.report_delay_s.max": max(delays)})
    return out


def mind_metrics(factory: Factory, context) -> dict:
    """Per TROCA agent: time under each winning plan, each drive's mean and max, its own
    benchmark and traffic counts, and the share of the open floor its lasers swept
    (`map.coverage`: the fleet's union of those sweeps)."""
    from troca_drake.mind.agent import PLAN_SLOTS
    from troca_drake.mind.motivation import MOTIVATIONAL_CODELETS
    out = {}
    swept, open_mask = None, None
    for name in factory.robots:
        if f"{name}.mind.plan" not in factory.traces:
            continue
        perception = factory.controllers[name].GetSubsystemByName(f"{name}.PerceptionCodelet")
        memory = perception.memory_value(perception.GetMyContextFromRoot(context))
        open_mask = perception.params.open_mask
        mine = memory.coverage & open_mask
        out[f"mind.{name}.map_coverage"] = float(mine.sum() / max(1, open_mask.sum()))
        swept = mine if swept is None else (swept | mine)
        plan = factory.traces[f"{name}.mind.plan"].FindLog(context).data()[0]
        for k, slot in enumerate(PLAN_SLOTS):
            out[f"mind.{name}.plan_time_s.{slot}"] = float(np.sum(plan == k) * TRACE_PERIOD)
        out[f"mind.{name}.plan_time_s.none"] = float(np.sum(plan < 0) * TRACE_PERIOD)
        agent = factory.controllers[name]
        perception = agent.GetSubsystemByName(f"{name}.PerceptionCodelet")
        stats = perception.GetOutputPort("percept").Eval(perception.GetMyContextFromRoot(context))
        if stats is not None:
            for key, value in dataclasses.asdict(stats.value.self_stats).items():
                out[f"mind.{name}.self.{key}"] = value
        avoid = agent.GetSubsystemByName(f"{name}.AvoidCollisionCodelet")
        traffic = avoid.memory_value(avoid.GetMyContextFromRoot(context)).traffic
        for key in ("deadlocks", "detours", "forfeits", "proposals", "yields"):
            out[f"mind.{name}.traffic.{key}"] = int(getattr(traffic, key, 0)) if traffic is not None else 0
        drives = factory.traces[f"{name}.mind.drives"].FindLog(context).data()
        for k, cls in enumerate(MOTIVATIONAL_CODELETS):
            row = drives[k] if drives.shape[1] else np.zeros(1)
            out[f"mind.{name}.drives.{cls.drive_name}.mean"] = float(np.mean(row))
            out[f"mind.{name}.drives.{cls.drive_name}.max"] = float(np.max(row))
    if swept is not None:
        out["map.coverage"] = float(swept.sum() / max(1, open_mask.sum()))
    return out


def _progress_bar(duration: float, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=duration, unit="sim s", mininterval=0.5,
                bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim s [{elapsed}<{remaining}{postfix}]")


def _write_plots(factory: Factory, context, out: Path) -> list[str]:
    scenario = factory.scenario
    no_go = static_obstacles(scenario)
    trajectories, batteries = {}, {}
    t_battery = None
    for name in factory.robots:
        truth = factory.traces[f"{name}.base_state"].FindLog(context)
        odometry = factory.traces[f"{name}.odometry"].FindLog(context)
        battery = factory.traces[f"{name}.battery"].FindLog(context)
        trajectories[name] = {"truth": truth.data()[:2].T, "odometry": odometry.data()[:2].T}
        if f"{name}.slam_pose" in factory.traces:
            trajectories[name]["slam"] = factory.traces[f"{name}.slam_pose"].FindLog(context).data()[:2].T
        batteries[name] = (battery.sample_times(), 100.0 * battery.data()[0])
        t_battery = battery.sample_times()
    files = [plots.plot_trajectory_comparison(out / "trajectories.png", scenario.floor.size, no_go, trajectories,
                                              title=f"{scenario.name}: ground truth, wheel odometry and SLAM")]
    for name, slam in factory.slams.items():
        slam_ctx = slam.GetMyContextFromRoot(context)
        grid = slam.GetOutputPort("occupancy_map").Eval(slam_ctx)
        landmarks = {str(l.tag_id): (l.x, l.y) for l in slam.GetOutputPort("landmarks").Eval(slam_ctx)}
        files.append(plots.plot_occupancy(out / f"map_{name}.png", scenario.floor.size, grid.probability(),
                                          grid.origin_xy, grid.resolution, trajectories[name]["slam"], landmarks,
                                          title=f"{scenario.name}: {name}'s SLAM map"))
    if t_battery is not None:
        files.append(plots.plot_time_series(out / "battery.png", t_battery, batteries, "battery (%)",
                                            title=f"{scenario.name}: battery", ylim=(0, 100)))
    from troca_drake.mind.motivation import MOTIVATIONAL_CODELETS
    for name in factory.robots:
        if f"{name}.mind.drives" in factory.traces:
            log = factory.traces[f"{name}.mind.drives"].FindLog(context)
            series = {cls.drive_name: log.data()[k] for k, cls in enumerate(MOTIVATIONAL_CODELETS)}
            files.append(plots.plot_step_series(out / f"drives_{name}.png", log.sample_times(), series,
                                                "drive activation", title=f"{scenario.name}: {name}'s drives",
                                                ylim=(0, 1.05)))
    return [str(f) for f in files]


def _stage(meshcat, scenario: Scenario) -> None:
    """Camera, lights and grid so the replay opens on the whole, well-lit factory."""
    sx, sy = scenario.floor.size
    span = max(sx, sy)
    # Look down on the floor from above its centre, a little south.
    meshcat.SetCameraPose(camera_in_world=[sx / 2, sy / 2 - 0.35 * span, 0.5 * span],
                          target_in_world=[sx / 2, sy / 2 + 0.05 * span, 0.0])
    meshcat.SetProperty("/Grid", "visible", False)
    meshcat.SetProperty("/Axes", "visible", False)
    meshcat.SetProperty("/Lights/AmbientLight/<object>", "intensity", 0.9)
    meshcat.SetProperty("/Lights/FillLight/<object>", "intensity", 0.6)
    meshcat.SetProperty("/Lights/SpotLight/<object>", "intensity", 0.0)


def run(scenario: Scenario, *, out_dir: str | os.PathLike | None = None, controller: str | None = None,
        progress: bool = True, live_meshcat: bool = False, replay: bool = True) -> RunResult:
    """Build and simulate `scenario` for scenario.duration; write the run's files to out_dir."""
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    meshcat = None
    if live_meshcat or (out is not None and replay):
        from pydrake.geometry import Meshcat
        meshcat = Meshcat()
        if live_meshcat:
            print(f"Meshcat live view: {meshcat.web_url()}", flush=True)
    wall0 = time.perf_counter()
    factory = build(scenario, controller=controller, meshcat=meshcat,
                    log_path=str(out / "log.mcap") if out is not None else None,
                    db_path=str(out / "gm.sqlite") if out is not None else None)
    build_s = time.perf_counter() - wall0
    if meshcat is not None:
        _stage(meshcat, scenario)
    simulator = Simulator(factory.diagram)
    context = simulator.get_mutable_context()
    if factory.visualizer is not None and out is not None and replay:
        factory.visualizer.StartRecording(set_transforms_while_recording=live_meshcat)
    wall1 = time.perf_counter()
    simulator.Initialize()
    # The diagram's objects live for the whole run: frozen, the cyclic collector stops re-scanning
    # them at every full collection (it never frees them anyway).
    gc.collect()
    gc.freeze()
    bar = _progress_bar(scenario.duration, progress)
    chunk = max(0.5, min(5.0, scenario.duration / 200))
    t = 0.0
    try:
        while t < scenario.duration - 1e-9:
            t = min(scenario.duration, t + chunk)
            simulator.AdvanceTo(t)
            if bar is not None:
                elapsed = time.perf_counter() - wall1
                bar.set_postfix_str(f"RTF {t / elapsed:.1f}x" if elapsed > 0 else "", refresh=False)
                bar.update(t - bar.n)
    finally:
        gc.unfreeze()
    if bar is not None:
        bar.close()
    sim_s = time.perf_counter() - wall1
    metrics = collect_metrics(factory, context)
    timing = {"build_s": build_s, "simulate_s": sim_s,
              "real_time_factor": scenario.duration / sim_s if sim_s > 0 else None,
              "robots": len(scenario.robots),
              # The framework's work, whatever the Python costs: every step re-stamps the time,
              # and one after an unrestricted update recollects every system's witness functions.
              "simulator": {"steps": simulator.get_num_steps_taken(),
                            "unrestricted_updates": simulator.get_num_unrestricted_updates(),
                            "discrete_updates": simulator.get_num_discrete_updates(),
                            "publishes": simulator.get_num_publishes()}}
    result = RunResult(scenario, metrics, timing, out)
    if factory.logger is not None:
        factory.logger.close()
    factory.operations.gm.close(factory.operations.gm.GetMyContextFromRoot(context))
    if out is not None:
        result.files += write_outputs(factory, context, out, metrics, timing, meshcat if replay else None)
    return result


def write_outputs(factory: Factory, context, out: Path, metrics: dict, timing: dict, meshcat) -> list[str]:
    files = []
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    (out / "timing.json").write_text(json.dumps(_clean(timing), indent=2, sort_keys=True) + "\n")
    files += [str(out / "metrics.json"), str(out / "timing.json"), str(out / "log.mcap"), str(out / "gm.sqlite")]
    files += write_diagram(factory, out / "diagram.dot", max_depth=1)
    files += _write_plots(factory, context, out)
    if meshcat is not None and factory.visualizer is not None:
        factory.visualizer.StopRecording()
        factory.visualizer.PublishRecording()
        _stage(meshcat, factory.scenario)
        (out / "replay.html").write_text(meshcat.StaticHtml())
        files.append(str(out / "replay.html"))
    return files


def write_diagram(factory: Factory, dot_path: Path, max_depth: int = 1) -> list[str]:
    """diagram.dot, and diagram.svg where Graphviz's `dot` is installed."""
    dot_path.write_text(factory.diagram.GetGraphvizString(max_depth=max_depth))
    files = [str(dot_path)]
    if shutil.which("dot"):
        svg = dot_path.with_suffix(".svg")
        subprocess.run(["dot", "-Tsvg", str(dot_path), "-o", str(svg)], check=True)
        files.append(str(svg))
    return files


def summary_table(result: RunResult) -> str:
    """A plain-text summary of a run for the terminal."""
    m = result.metrics
    rows = [("scenario", m["scenario"]), ("seed", m["seed"]), ("simulated time", f"{m['sim_time_s']:.1f} s"),
            ("deliveries", m["deliveries"]),
            ("packages (total / unaccounted)", f"{m['packages']['total']} / {m['packages']['unaccounted']}"),
            ("picks (ok / failed)", f"{m['packages']['picks']} / {m['packages']['failed_picks']}"),
            ("collisions", m["safety"]["collisions"])]
    if "requests" in m and m["requests"]["created"]:
        r = m["requests"]
        rows.append(("requests (created / delivered / open)", f"{r['created']} / {r['delivered']} / {r['open']}"))
    if "slam" in m:
        rows.append(("SLAM ATE / odometry ATE", f"{m['slam']['ate_rmse_m']:.3f} m / {m['slam']['odometry_ate_rmse_m']:.3f} m"))
    if "tags" in m:
        rows.append(("AR-tag detections", m["tags"]["detections"]))
    rtf = result.timing.get("real_time_factor")
    rows.append(("real-time factor", f"{rtf:.1f}x" if rtf else "-"))
    for name, r in m["robots"].items():
        rows.append((f"{name}", f"{r['distance_m']:.1f} m, battery min {100 * r['min_battery']:.1f} %"
                                f", final {100 * r['final_battery']:.1f} %"))
    width = max(len(k) for k, _ in rows)
    lines = [f"{'-' * (width + 40)}"] + [f"{k:<{width}}  {v}" for k, v in rows] + [f"{'-' * (width + 40)}"]
    return "\n".join(lines)
