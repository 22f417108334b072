"""System 2 plan latency: one SoarPlanner reused over varied problems of 1-4 packages.

    python benchmarks/soar_latency.py [--problems 300] [--seed 7] [--out benchmarks/results/soar_latency.md]

Problems (seeded, reproducible): a 40 x 20 m floor, 4 deck slots, 2-3 chargers;
80 % "transport" with 1-4 packages split at random between deliveries on board and
granted pickups (a pickup only while a slot is free for it), the battery drawn so that
about a third need a charge first; 10 % "charge"; 10 % "explore" with 2-6 targets.
Latency is the wall time of ``SoarPlanner.plan`` (validation, input-link WMEs, init-soar,
the Soar run, reading the output-link), after 20 warm-up plans.

Soar's transport order is greedy (the shortest leg from where the plan is, at every
decision).  For comparison the file also reports how far its travel is from the optimum
over every feasible order (a branch-and-bound search here in the benchmark, same legs,
same slot rules), from the same start (the charger when the plan charges first).
"""

from __future__ import annotations

import argparse
import math
import os
import random
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmarks.report_header import header  # noqa: E402
from troca_drake.mind.system2.planning import (Delivery, Pickup, Place, PlanningProblem, SoarPlanner,  # noqa: E402
                                               Target, leg_lengths, validate)

SLOTS = 4
W, H = 40.0, 20.0


def random_place(rng, name):
    return Place(name, round(rng.uniform(0, W), 2), round(rng.uniform(0, H), 2))


def random_problem(rng: random.Random, i: int) -> PlanningProblem:
    x, y = round(rng.uniform(0, W), 2), round(rng.uniform(0, H), 2)
    chargers = tuple(random_place(rng, f"charger_{k}") for k in range(rng.choice((2, 3))))
    epm = 0.002
    roll = rng.random()
    if roll < 0.1:
        return PlanningProblem("charge", x, y, battery=rng.uniform(0.05, 0.3), energy_per_m=epm, chargers=chargers)
    if roll < 0.2:
        targets = tuple(Target(f"target_{k}", *(round(rng.uniform(0, W), 2), round(rng.uniform(0, H), 2)),
                               age=float(rng.choice((30, 60, 120, 300))), unknown=rng.choice((0.0, 0.2, 0.5)))
                        for k in range(rng.randint(2, 6)))
        return PlanningProblem("explore", x, y, battery=rng.uniform(0.05, 1.0), energy_per_m=epm,
                               chargers=chargers, targets=targets)
    n = rng.randint(1, 4)
    n_deliveries = rng.randint(0, n)
    slots = list(range(SLOTS))
    rng.shuffle(slots)
    deliveries = tuple(Delivery(100 * i + k, 1000 + k, slots[k], random_place(rng, f"shelf_{i}_{k}"))
                       for k in range(n_deliveries))
    free = tuple(sorted(slots[n_deliveries:]))
    pickups = tuple(Pickup(100 * i + 50 + k, 2000 + k, random_place(rng, f"pick_{i}_{k}"),
                           random_place(rng, f"drop_{i}_{k}")) for k in range(n - n_deliveries))
    battery = rng.choice((rng.uniform(0.06, 0.15), rng.uniform(0.3, 1.0), rng.uniform(0.3, 1.0)))
    return PlanningProblem("transport", x, y, battery=battery, energy_per_m=epm, reserve=0.05, free_slots=free,
                           deliveries=deliveries, pickups=pickups, chargers=chargers)


def optimal_travel(problem: PlanningProblem, start: str) -> float:
    """The shortest travel over every feasible order of the transport tasks (branch and bound)."""
    legs = leg_lengths(problem, validate(problem))
    deliveries = [d.destination.name for d in problem.deliveries]
    pickups = [(p.pickup.name, p.destination.name) for p in problem.pickups]
    best = [math.inf]

    def dfs(at, travel, delivered, state, free):
        # state[k]: 0 not picked, 1 on board, 2 placed
        if travel >= best[0]:
            return
        if all(delivered) and all(s == 2 for s in state):
            best[0] = travel
            return
        for k, name in enumerate(deliveries):
            if not delivered[k]:
                delivered[k] = True
                dfs(name, travel + legs[(at, name)], delivered, state, free + 1)
                delivered[k] = False
        for k, (pick, drop) in enumerate(pickups):
            if state[k] == 0 and free > 0:
                state[k] = 1
                dfs(pick, travel + legs[(at, pick)], delivered, state, free - 1)
                state[k] = 0
            elif state[k] == 1:
                state[k] = 2
                dfs(drop, travel + legs[(at, drop)], delivered, state, free + 1)
                state[k] = 1

    dfs(start, 0.0, [False] * len(deliveries), [0] * len(pickups), len(problem.free_slots))
    return best[0]


def pct(values, q):
    s = sorted(values)
    return s[min(len(s) - 1, max(0, math.ceil(q * len(s)) - 1))]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", type=int, default=300)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                  "results", "soar_latency.md"))
    args = ap.parse_args(argv)
    if args.problems < 200:
        ap.error("--problems must be at least 200")
    rng = random.Random(args.seed)
    problems = [random_problem(rng, i) for i in range(args.problems)]

    load_before = os.getloadavg()
    t0 = time.perf_counter()
    planner = SoarPlanner()
    create_ms = (time.perf_counter() - t0) * 1e3
    for p in problems[:20]:
        planner.plan(p)
    rows = []
    for p in problems:
        t, c = time.perf_counter(), time.process_time()
        plan = planner.plan(p)
        ms, cpu = (time.perf_counter() - t) * 1e3, (time.process_time() - c) * 1e3
        rows.append((p, plan, ms, cpu))
    again = [planner.plan(p) for p in problems[:50]]
    planner.close()
    load_after = os.getloadavg()
    deterministic = all(a == r[1] for a, r in zip(again, rows))

    def line(label, sel):
        ms = [r[2] for r in sel]
        dec = [r[1].decisions for r in sel]
        cpu = [r[3] for r in sel]
        return (f"| {label} | {len(sel)} | {statistics.median(ms):.2f} | {pct(ms, 0.95):.2f} | {max(ms):.2f} | "
                f"{statistics.median(cpu):.2f} | {statistics.median(dec):.0f} | {max(dec)} |")

    lines = header("System 2 (Soar) plan latency", "soar_latency.py", argv) + [
        f"- python {sys.version.split()[0]}; soar-sml 9.6.5; {args.problems} problems, seed {args.seed}; "
        f"one SoarPlanner reused (created in {create_ms:.1f} ms incl. sourcing troca.soar), 20 warm-up plans",
        f"- load average (1, 5, 15 min) before: {', '.join(f'{v:.2f}' for v in load_before)}; "
        f"after: {', '.join(f'{v:.2f}' for v in load_after)} (2 shared cores)",
        f"- the same plan again for the first 50 problems: {'yes' if deterministic else 'NO'}",
        "",
        "Latency = wall time of `SoarPlanner.plan` (validation, WMEs, init-soar, run, output read); CPU ms =",
        "this process's CPU time for the same call (wall well above CPU: another process had the core).",
        "",
        "| problems | n | median ms | p95 ms | max ms | median CPU ms | median decisions | max decisions |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
        line("all", rows)]
    for n in range(1, 5):
        sel = [r for r in rows if r[0].goal == "transport" and len(r[0].deliveries) + len(r[0].pickups) == n]
        if sel:
            lines.append(line(f"transport, {n} package{'s' * (n > 1)}", sel))
    for label, sel in (("transport, charge first", [r for r in rows if r[0].goal == "transport"
                                                      and r[1].steps and r[1].steps[0].action == "charge"]),
                       ("charge", [r for r in rows if r[0].goal == "charge"]),
                       ("explore", [r for r in rows if r[0].goal == "explore"])):
        if sel:
            lines.append(line(label, sel))

    gaps = []
    for p, plan, *_ in rows:
        if p.goal != "transport" or not plan.steps:
            continue
        charge = plan.steps[0].action == "charge"
        start = plan.steps[0].place.name if charge else "robot"
        legs = leg_lengths(p, validate(p))
        names = [start] + [s.place.name for s in plan.steps if s.action != "charge"]
        soar = sum(legs[(a, b)] for a, b in zip(names[:-1], names[1:]))
        best = optimal_travel(p, start)
        gaps.append((len(p.deliveries) + len(p.pickups), soar / best - 1.0 if best > 0 else 0.0))
    lines += ["", "Greedy order against the optimum over every feasible order (transport plans):", "",
              "| packages | plans | optimal | mean excess | worst excess |", "| --- | --- | --- | --- | --- |"]
    for n in range(1, 5):
        g = [e for k, e in gaps if k == n]
        if g:
            lines.append(f"| {n} | {len(g)} | {sum(e < 1e-9 for e in g)} | {100 * statistics.mean(g):.1f} % | "
                         f"{100 * max(g):.1f} % |")
    text = "\n".join(lines) + "\n"
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        f.write(text)
    print(text)


if __name__ == "__main__":
    main()
