"""TROCA (the MECA mind) against the baseline AGV-fleet controller, same scenario, same seed, side by side.

    python benchmarks/mind_vs_baseline.py [--scenario scenarios/paper_factory.yaml] [--duration 1800]
                                          [--seeds 1] [--first-seed N] [--set KEY=VALUE ...]
                                          [--out benchmarks/results/mind_vs_baseline.md] [--keep DIR]

For every scenario and seed it runs, one after the other in this one process
(2 shared cores: one simulation at a time), the scenario with every robot on
the `baseline` controller and then on `troca`, with the same overrides
(`duration`, `seed` and every --set KEY=VALUE, applied identically to both).
`--seeds N` runs N seeds: the scenario file's seed (or --first-seed) and the
N-1 after it.

Per run it reports deliveries per robot-hour, requests delivered / created (and
of those created in the first two thirds of the run, which had time to be
served), attend time (creation -> pickup) min / mean / max, delivery time
(creation -> delivered) mean, energy per robot and per delivered request,
distance per robot, safety (collisions, protective stops, minimum distance to a
person), inventory detection (perturbations reported / due, mean report delay;
see simulation.inventory_metrics), AR-tag and SLAM figures, the time the TROCA
minds spent under each plan, and the real-time factor; then the ratios TROCA /
baseline.  Every figure except the wall seconds and the RTF is simulated and
deterministic for a seed.  Writes a markdown report to stdout and to --out.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_header import cpu_name, header  # noqa: E402

DEFAULT_SCENARIO = "scenarios/paper_factory.yaml"
DEFAULT_OUT = ROOT / "benchmarks" / "results" / "mind_vs_baseline.md"
CONTROLLERS = ("baseline", "troca")
EARLY_FRACTION = 2.0 / 3.0      # requests created before this fraction of the run had time to be served
TARGET_THROUGHPUT = 0.9         # the target: TROCA throughput >= 0.9 x baseline
IDLE_DISTANCE_M = 5.0           # a robot that drove less than this in a run is flagged idle


# ---- one run ---------------------------------------------------------------------------------


def one_run(scenario_path: Path, controller: str, duration: float, seed: int | None, sets: list[str],
            keep: Path | None = None) -> dict:
    from troca_drake.gm_store import read_table
    from troca_drake.simulation import load, run
    overrides = [f"duration={duration}"] + ([f"seed={seed}"] if seed is not None else []) + list(sets)
    scenario = load(scenario_path, overrides=overrides)
    load_before = os.getloadavg()[0]
    kept = keep / f"{scenario.name}_{scenario.seed}_{controller}" if keep is not None else None
    with (contextlib.nullcontext(str(kept)) if kept is not None else tempfile.TemporaryDirectory()) as out:
        wall = time.perf_counter()
        result = run(scenario, out_dir=out, controller=controller, progress=False, replay=False)
        wall = time.perf_counter() - wall
        requests = read_table(out, "requests")
        tags = read_table(out, "tags")
        discrepancies = read_table(out, "discrepancies")
    return {"controller": controller, "scenario": scenario.name, "seed": scenario.seed, "duration": duration,
            "robot_names": [r.name for r in scenario.robots], "metrics": result.metrics,
            "timing": result.timing, "wall_s": wall, "load": load_before, "requests": requests,
            "unknown_tags": sum(1 for t in tags if t["object_kind"] == "unknown"),
            "discrepancy_robots": sorted({d["robot"] for d in discrepancies}),
            "people": scenario.humans.count if getattr(scenario, "humans", None) is not None else 0,
            "perturbations_per_hour": (scenario.humans.perturbations_per_hour
                                       if getattr(scenario, "humans", None) is not None else 0.0),
            "demand": (f"{scenario.demand.pattern} {scenario.demand.rate_per_hour:g}/h"
                       if scenario.demand.pattern != "none" else "none")}


def _get(tree: dict, dotted: str, default=None):
    for key in dotted.split("."):
        if not isinstance(tree, dict) or key not in tree:
            return default
        tree = tree[key]
    return tree


def figures(r: dict) -> dict:
    """The figures of one run, derived from its metrics and its GM registry."""
    m, duration, names = r["metrics"], r["duration"], r["robot_names"]
    rows = r["requests"]
    early = [q for q in rows if q["created_at"] < EARLY_FRACTION * duration]
    delivered = _get(m, "requests.delivered", 0)
    energy = {n: _get(m, f"robots.{n}.energy_wh", 0.0) for n in names}
    distance = {n: _get(m, f"robots.{n}.distance_m", 0.0) for n in names}
    per_robot_delivered = {n: 0 for n in names}
    for q in rows:
        who = q["robot"] or q["last_robot"]
        if q["status"] == "delivered" and who in per_robot_delivered:
            per_robot_delivered[who] += 1
    total_energy = sum(energy.values())
    due = _get(m, "inventory.due")
    reported = _get(m, "inventory.reported")
    f = {
        "per_robot_hour": _get(m, "deliveries_per_robot_hour", 0.0),
        "created": _get(m, "requests.created", 0), "delivered": delivered,
        "open": _get(m, "requests.open", 0) + _get(m, "requests.claimed", 0) + _get(m, "requests.picked", 0),
        "failed": _get(m, "requests.failed", 0),
        "early_created": len(early), "early_delivered": sum(1 for q in early if q["status"] == "delivered"),
        "attend": _get(m, "requests.attend_time_s") or {}, "delivery": _get(m, "requests.delivery_time_s") or {},
        "energy": energy, "energy_total": total_energy,
        "energy_per_delivery": total_energy / delivered if delivered else None,
        "distance": distance, "per_robot_delivered": per_robot_delivered,
        "min_battery": {n: _get(m, f"robots.{n}.min_battery") for n in names},
        "collisions": _get(m, "safety.collisions", 0), "protective_stops": _get(m, "safety.protective_stops", 0),
        "protective_stop_s": sum(_get(m, f"robots.{n}.protective_stop_s", 0.0) for n in names),
        "min_human": _get(m, "safety.min_human_distance_m"),
        "perturbations": _get(m, "inventory.perturbations"), "due": due, "reported": reported,
        "detection": (reported / due) if due else None,
        "report_delay": _get(m, "inventory.report_delay_s.mean"),
        "discrepancies": _get(m, "inventory.discrepancies", 0),
        "tag_detections": _get(m, "tags.detections"), "tags_identified": _get(m, "tags.identified"),
        "unknown_tags": r["unknown_tags"], "slam_ate": _get(m, "slam.ate_rmse_m"),
        "unaccounted": _get(m, "packages.unaccounted", 0), "invariants": _get(m, "gm_invariants", 0),
        "rtf": r["timing"].get("real_time_factor"), "wall_s": r["wall_s"], "load": r["load"],
        "plan_share": {},
    }
    for n in names:
        plans = _get(m, f"mind.{n}.plan_time_s")
        if plans:
            total = sum(plans.values()) or 1.0
            f["plan_share"][n] = {k: v / total for k, v in plans.items()}
    # Oldest request still not delivered, by its age at the end of the run.
    waiting = [q for q in rows if q["status"] in ("open", "claimed", "picked")]
    f["never_picked"] = [q for q in waiting if q["picked_at"] is None]
    f["oldest_waiting_s"] = max((duration - q["created_at"] for q in waiting), default=None)
    return f


# ---- formatting --------------------------------------------------------------------------------


def _n(v, fmt="{:.0f}", none="-") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return none
    return fmt.format(v)


def _ratio(a, b) -> str:
    if a is None or b is None:
        return "-"
    if b == 0:
        return "n/a (baseline 0)" if a else "n/a (both 0)"
    return f"{a / b:.2f}"


def _per_robot(d: dict, fmt="{:.0f}") -> str:
    return " / ".join(_n(v, fmt) for v in d.values())


def run_table(names: list[str], fb: dict, ft: dict) -> list[str]:
    """Metric rows, baseline | TROCA | TROCA / baseline, for one scenario and seed."""
    def stats(s):
        return f"{_n(s.get('min'))} / {_n(s.get('mean'))} / {_n(s.get('max'))}"

    def frac(a, b):
        return f"{a} / {b}" if b is not None else "-"

    def inv(f):
        if f["due"] is None:
            return "- (no people)"
        return (f"{f['reported']} / {f['due']}" + (f" ({100 * f['detection']:.0f} %)" if f["detection"] is not None else "")
                + f" of {f['perturbations']}")

    def plans(f):
        if not f["plan_share"]:
            return "- (no mind)"
        keys = ("ProvideTransportation", "Exploration", "GoToEnergySpot", "AvoidCollision", "none")
        short = {"ProvideTransportation": "T", "Exploration": "X", "GoToEnergySpot": "E", "AvoidCollision": "A",
                 "none": "-"}
        return "; ".join(" ".join(f"{short[k]} {100 * s.get(k, 0.0):.0f}" for k in keys) for s in f["plan_share"].values())

    robots = " / ".join(names)
    rows = [
        ("deliveries per robot-hour", _n(fb["per_robot_hour"], "{:.2f}"), _n(ft["per_robot_hour"], "{:.2f}"),
         _ratio(ft["per_robot_hour"], fb["per_robot_hour"])),
        ("requests delivered / created", frac(fb["delivered"], fb["created"]), frac(ft["delivered"], ft["created"]),
         _ratio(ft["delivered"], fb["delivered"])),
        (f"of those created in the first 2/3 (< {EARLY_FRACTION * fb.get('_duration', 0):.0f} s)",
         frac(fb["early_delivered"], fb["early_created"]), frac(ft["early_delivered"], ft["early_created"]),
         _ratio(ft["early_delivered"], fb["early_delivered"])),
        ("still open / claimed / picked at the end; GM failures",
         f"{fb['open']}; {fb['failed']}", f"{ft['open']}; {ft['failed']}", ""),
        ("oldest request not delivered (age at end, s)", _n(fb["oldest_waiting_s"]), _n(ft["oldest_waiting_s"]), ""),
        ("attend time min / mean / max (s)", stats(fb["attend"]), stats(ft["attend"]),
         _ratio(ft["attend"].get("mean"), fb["attend"].get("mean")) + " (mean)"),
        ("delivery time mean (s)", _n(fb["delivery"].get("mean")), _n(ft["delivery"].get("mean")),
         _ratio(ft["delivery"].get("mean"), fb["delivery"].get("mean"))),
        (f"requests delivered per robot ({robots})", _per_robot(fb["per_robot_delivered"]),
         _per_robot(ft["per_robot_delivered"]), ""),
        (f"energy per robot ({robots}), Wh", _per_robot(fb["energy"], "{:.1f}"), _per_robot(ft["energy"], "{:.1f}"),
         _ratio(ft["energy_total"], fb["energy_total"]) + " (total)"),
        ("energy per delivered request (Wh)", _n(fb["energy_per_delivery"], "{:.1f}"),
         _n(ft["energy_per_delivery"], "{:.1f}"), _ratio(ft["energy_per_delivery"], fb["energy_per_delivery"])),
        (f"distance per robot ({robots}), m", _per_robot(fb["distance"]), _per_robot(ft["distance"]),
         _ratio(sum(ft["distance"].values()), sum(fb["distance"].values())) + " (total)"),
        ("min battery per robot (%)", _per_robot({k: None if v is None else 100 * v for k, v in fb["min_battery"].items()}),
         _per_robot({k: None if v is None else 100 * v for k, v in ft["min_battery"].items()}), ""),
        ("collisions", str(fb["collisions"]), str(ft["collisions"]), ""),
        ("protective stops (total s held)", f"{fb['protective_stops']} ({fb['protective_stop_s']:.0f} s)",
         f"{ft['protective_stops']} ({ft['protective_stop_s']:.0f} s)", ""),
        ("min distance to a person (m)", _n(fb["min_human"], "{:.2f}"), _n(ft["min_human"], "{:.2f}"), ""),
        ("inventory: perturbations reported / due (of all perturbations)", inv(fb), inv(ft),
         _ratio(ft["reported"], fb["reported"]) + " (reported)" if ft["reported"] is not None else "-"),
        ("inventory: mean report delay (s); discrepancies filed", f"{_n(fb['report_delay'])}; {fb['discrepancies']}",
         f"{_n(ft['report_delay'])}; {ft['discrepancies']}", ""),
        ("AR-tag detections; tags identified; unknown tags at the GM",
         f"{_n(fb['tag_detections'])}; {_n(fb['tags_identified'])}; {fb['unknown_tags']}",
         f"{_n(ft['tag_detections'])}; {_n(ft['tags_identified'])}; {ft['unknown_tags']}",
         _ratio(ft["tags_identified"], fb["tags_identified"]) + " (identified)"),
        ("SLAM ATE (m)", _n(fb["slam_ate"], "{:.3f}"), _n(ft["slam_ate"], "{:.3f}"), ""),
        ("mind: time under plan, % (T transport, X explore, E energy, A avoid, - none), per robot",
         plans(fb), plans(ft), ""),
        ("packages unaccounted; GM invariant violations", f"{fb['unaccounted']}; {fb['invariants']}",
         f"{ft['unaccounted']}; {ft['invariants']}", ""),
        ("real-time factor (wall s; 1-min load at start)",
         f"{_n(fb['rtf'], '{:.2f}')} ({fb['wall_s']:.0f} s; {fb['load']:.1f})",
         f"{_n(ft['rtf'], '{:.2f}')} ({ft['wall_s']:.0f} s; {ft['load']:.1f})", _ratio(ft["rtf"], fb["rtf"])),
    ]
    out = ["| metric | baseline | TROCA | TROCA / baseline |", "| --- | --- | --- | --- |"]
    out += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    return out


def ratios(fb: dict, ft: dict) -> dict:
    def r(a, b):
        return None if a is None or b in (None, 0) else a / b
    return {"throughput": r(ft["per_robot_hour"], fb["per_robot_hour"]),
            "attend": r(ft["attend"].get("mean"), fb["attend"].get("mean")),
            "energy_per_delivery": r(ft["energy_per_delivery"], fb["energy_per_delivery"]),
            "detection": r(ft["detection"], fb["detection"]),
            "detection_troca": ft["detection"], "detection_baseline": fb["detection"],
            "explore_share": (sum(s.get("Exploration", 0.0) for s in ft["plan_share"].values())
                              / len(ft["plan_share"])) if ft["plan_share"] else None}


def ratio_sentence(rt: dict, fb: dict, ft: dict) -> str:
    def x(v, fmt="{:.2f}"):
        return "undefined" if v is None else fmt.format(v)
    det_t = "n/a (no perturbations due)" if rt["detection_troca"] is None else \
        f"{ft['reported']}/{ft['due']} = {100 * rt['detection_troca']:.0f} %"
    det_b = f"{fb['reported']}/{fb['due']} = {100 * rt['detection_baseline']:.0f} %" \
        if rt["detection_baseline"] is not None else "n/a (no perturbations due)"
    if fb["perturbations"] and not fb["reported"] and not fb["discrepancies"]:
        det_b = (f"0 (it reported none of the {fb['perturbations']} perturbations and filed no discrepancy; "
                 f"{fb['due']} counted due)")
    if (fb["perturbations"] and not fb["reported"]) or rt["detection_baseline"] == 0:
        det_ratio = ("the baseline reports no inventory discrepancies at all (0), so the detection ratio "
                     "TROCA / baseline is undefined (TROCA's detection over 0)")
    else:
        det_ratio = f"ratio {x(rt['detection'])}"
    met = rt["throughput"] is not None and rt["throughput"] >= TARGET_THROUGHPUT
    explore = "" if rt["explore_share"] is None else \
        f" TROCA robots spent on average {100 * rt['explore_share']:.0f} % of the run under the Exploration plan."
    return (f"TROCA / baseline: throughput (deliveries per robot-hour) {x(rt['throughput'])}, "
            f"mean attend time {x(rt['attend'])}, energy per delivery {x(rt['energy_per_delivery'])}; "
            f"inventory detection TROCA {det_t} vs baseline {det_b}: {det_ratio}.{explore} "
            f"Target (the issue): TROCA throughput >= {TARGET_THROUGHPUT} x baseline while also keeping the "
            f"inventory and exploring -- throughput {'met' if met else 'NOT met'} "
            f"({x(rt['throughput'])} {'>=' if met else '<'} {TARGET_THROUGHPUT}).")


def oddities(c: str, r: dict, f: dict) -> list[str]:
    """Things in the metrics worth a second look."""
    notes = []
    if f["created"] and f["delivered"] == 0:
        notes.append(f"{c}: no request delivered at all ({f['created']} created)")
    if f["early_created"] > f["early_delivered"]:
        notes.append(f"{c}: {f['early_created'] - f['early_delivered']} request(s) created in the first 2/3 "
                     "of the run not delivered by the end")
    for q in f["never_picked"]:
        age = r["duration"] - q["created_at"]
        if age > r["duration"] / 3:
            by = f" by {q['robot']} since {q['claimed_at']:.0f} s" if q["status"] == "claimed" and q["robot"] else ""
            notes.append(f"{c}: request {q['request_id']} (tag {q['tag']}, {q['pickup']} -> {q['destination']}) "
                         f"never picked, {q['status']}{by}, {age:.0f} s old at the end")
    for n, d in f["distance"].items():
        if d < IDLE_DISTANCE_M:
            notes.append(f"{c}: {n} drove only {d:.1f} m (idle)")
        elif f["created"] and f["per_robot_delivered"].get(n, 0) == 0:
            notes.append(f"{c}: {n} drove {d:.0f} m but delivered no request")
    for n, b in f["min_battery"].items():
        if b is not None and b < 0.1:
            notes.append(f"{c}: {n}'s battery fell to {100 * b:.0f} %")
    if f["collisions"]:
        notes.append(f"{c}: {f['collisions']} collision(s)")
    if f["unaccounted"]:
        notes.append(f"{c}: {f['unaccounted']} package(s) unaccounted")
    if f["invariants"]:
        notes.append(f"{c}: {f['invariants']} GM invariant violation(s)")
    if f["failed"]:
        notes.append(f"{c}: {f['failed']} failure report(s) to the GM")
    for n, s in f["plan_share"].items():
        if s.get("none", 0.0) > 0.25:
            notes.append(f"{c}: {n} had no winning plan {100 * s['none']:.0f} % of the time")
    if f["perturbations"] is not None and f["discrepancies"] > 3 * max(1, f["perturbations"]):
        notes.append(f"{c}: {f['discrepancies']} inventory discrepancies filed for {f['perturbations']} "
                     "perturbation(s): most are not caused by people")
    for n, s in f["plan_share"].items():
        top = max((k for k in s if k != "none"), key=lambda k: s[k], default=None)
        if top is not None and top != "ProvideTransportation" and s[top] > 0.5:
            notes.append(f"{c}: {n} spent {100 * s[top]:.0f} % of the run under {top} "
                         f"(transport {100 * s.get('ProvideTransportation', 0.0):.0f} %), "
                         f"drove {f['distance'][n]:.0f} m, delivered {f['per_robot_delivered'].get(n, 0)}")
    if f["due"] and not f["reported"]:
        notes.append(f"{c}: none of the {f['due']} due inventory perturbations reported")
    return notes


# ---- main ----------------------------------------------------------------------------------------


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", nargs="+", default=[DEFAULT_SCENARIO],
                    help="scenario file(s), relative to the repository root or absolute")
    ap.add_argument("--duration", type=float, default=1800.0, help="simulated seconds per run")
    ap.add_argument("--seeds", type=int, default=1, help="how many seeds per scenario")
    ap.add_argument("--first-seed", type=int, default=None, help="first seed (default: the scenario file's)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="scenario override applied identically to both controllers (repeatable)")
    ap.add_argument("--out", default=str(DEFAULT_OUT))
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR",
                    help="keep each run's output (metrics.json, log.mcap, gm.sqlite, plots) in DIR/<scenario>_<seed>_<controller>")
    args = ap.parse_args(argv)
    argv_list = list(argv if argv is not None else sys.argv[1:])

    from troca_drake.simulation import load
    load0 = os.getloadavg()
    sections, all_notes, all_ratios, seeds_run = [], [], [], []
    for spec in args.scenario:
        path = Path(spec) if Path(spec).is_absolute() else ROOT / spec
        first = args.first_seed if args.first_seed is not None else load(path, overrides=args.sets).seed
        for seed in range(first, first + args.seeds):
            seeds_run.append(f"{path.stem} {seed}")
            runs = {}
            for c in CONTROLLERS:
                print(f"# {path.name} seed {seed}: {c} for {args.duration:g} s ...", file=sys.stderr, flush=True)
                r = one_run(path, c, args.duration, seed, args.sets, args.keep)
                runs[c] = (r, figures(r))
                f = runs[c][1]
                print(f"#   {f['delivered']}/{f['created']} delivered, {f['per_robot_hour']:.2f} per robot-hour, "
                      f"RTF {_n(f['rtf'], '{:.2f}')}, wall {f['wall_s']:.0f} s", file=sys.stderr, flush=True)
            (rb, fb), (rt_, ft) = runs["baseline"], runs["troca"]
            fb["_duration"] = args.duration
            rat = ratios(fb, ft)
            all_ratios.append(rat)
            notes = oddities("baseline", rb, fb) + oddities("TROCA", rt_, ft)
            all_notes += [f"{rb['scenario']} seed {seed}: {n}" for n in notes]
            sections += [f"## {rb['scenario']}, seed {seed}", "",
                         f"{len(rb['robot_names'])} robot(s), {args.duration:g} simulated s, demand {rb['demand']}, "
                         f"{rb['people']} people, {rb['perturbations_per_hour']:g} inventory perturbations per hour.",
                         ""] + run_table(rb["robot_names"], fb, ft) + ["", ratio_sentence(rat, fb, ft), ""]
            if notes:
                sections += ["Worth a second look (from the metrics):", ""] + [f"- {n}" for n in notes] + [""]

    if len(all_ratios) > 1:
        def mean(key):
            vals = [r[key] for r in all_ratios if r[key] is not None]
            return f"{sum(vals) / len(vals):.2f}" if vals else "undefined"
        sections += ["## Mean ratios over all runs", "",
                     f"TROCA / baseline, mean over {len(all_ratios)} scenario-seed pairs: throughput "
                     f"{mean('throughput')}, attend time {mean('attend')}, energy per delivery "
                     f"{mean('energy_per_delivery')}; inventory detection TROCA {mean('detection_troca')} "
                     f"(fraction of due perturbations reported) vs baseline {mean('detection_baseline')}.", ""]

    import pydrake
    drake = getattr(pydrake, "__version__", None)
    if drake is None:
        from importlib.metadata import version
        drake = version("drake")
    cpu = cpu_name()
    load1 = os.getloadavg()
    lines = header("TROCA (MECA mind) vs the baseline AGV-fleet controller", "mind_vs_baseline.py", argv_list) + [
        f"- cpu: {cpu}; python {platform.python_version()}, drake {drake}",
        f"- load average (1, 5, 15 min) before: {', '.join(f'{v:.2f}' for v in load0)}; "
        f"after: {', '.join(f'{v:.2f}' for v in load1)} (2 shared cores: the RTF and wall s depend on it; "
        "every other figure is simulated and deterministic for the seed)",
        f"- scenario(s): {', '.join(args.scenario)}; overrides for both controllers: "
        f"`duration={args.duration:g}`" + "".join(f", `{s}`" for s in args.sets) + f"; seeds: {', '.join(seeds_run)}",
        "",
        "Both controllers run the same scenario, seed and overrides, one after the other in one process. "
        "Deliveries per robot-hour = delivered requests (the scenario's initial registry requests included) / "
        "(robots x simulated hours).  Attend = creation -> pickup, delivery = creation -> delivered (GM registry). "
        "\"First 2/3\" = requests created before 2/3 of the run (they had time to be served).  Energy per "
        "delivery = the fleet's energy / delivered requests.  Inventory: a person's perturbation (package taken "
        "or moved) is reported when a robot files a discrepancy about that package within 600 s; `due` leaves "
        "out those younger than 600 s at the end and not yet reported.  The baseline controller files no "
        "discrepancies by design, so its detection is 0 and the detection ratio is undefined.",
        "",
        f"Target (the issue): TROCA throughput >= {TARGET_THROUGHPUT} x baseline while also keeping the inventory "
        "and exploring.",
        "",
    ] + sections
    text = "\n".join(lines).rstrip() + "\n"
    print(text)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
