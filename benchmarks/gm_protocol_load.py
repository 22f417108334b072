"""The General Manager's protocol under load: 10 robots and 1000 requests an hour.

    python benchmarks/gm_protocol_load.py [--hours 1] [--rate 1000] [--robots 10]

The GM's own step (`gm_step`, exactly what the GeneralManager system runs at
1 Hz) driven for a simulated hour by protocol-level stand-ins: four cell
operators' phones register new packages at free locations at a seeded Poisson
rate and acknowledge receipt when notified; ten robots ask for open requests,
claim, report picked ~10 s later and delivered ~15 s after that.  No physics:
this measures the registry's bookkeeping and its cost, and checks that no
request is lost (the GM's invariants after every step).
Writes benchmarks/results/gm_protocol_load.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_header import header  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PICK_S, CARRY_S = 10.0, 15.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "gm_protocol_load.md"))
    args = ap.parse_args(argv)

    from troca_drake import messages as M
    from troca_drake.noise import rng_for
    from troca_drake.scenario import load_scenario, locations
    from troca_drake.systems.general_manager import (GMConfig, check_invariants, gm_metrics, gm_step,
                                                     initial_state, operator_password, phone_of)

    robots_yaml = ", ".join(f"{{name: r{k + 1}, tag: {30 + k}, pose: [{9.0 + 4.5 * (k % 5)}, "
                            f"{10.0 if k < 5 else 14.5}, 0.0]}}" for k in range(args.robots))
    scenario = load_scenario(str(ROOT / "scenarios" / "paper_factory.yaml"),
                             overrides=[f"robots=[{robots_yaml}]", "demand.pattern=none"])
    robots = tuple(r.name for r in scenario.robots)
    operators = [op for op in scenario.operators if op.cell]
    phones = tuple(phone_of(op.user) for op in operators)
    config = GMConfig(robots=robots, peers=robots + tuple(phone_of(op.user) for op in scenario.operators))
    state = initial_state(scenario, config)
    locs = locations(scenario)
    cell_of = {loc.name: loc.owner for loc in locs}
    spots = [loc.name for loc in locs if loc.kind == "spot"]
    pickups = [loc.name for loc in locs]
    phone_of_cell = {op.cell: phone_of(op.user) for op in operators}

    rng = rng_for(scenario.seed, "gm_protocol_load")
    duration = 3600.0 * args.hours
    arrivals, t = [], 0.0
    while True:
        t += float(rng.exponential(3600.0 / args.rate))
        if t >= duration:
            break
        arrivals.append(t)
    choice = rng.random((len(arrivals), 2))

    ids: dict[str, int] = {}
    def msg(ctor, sender, *a, **kw):
        ids[sender] = ids.get(sender, 0) + 1
        return ctor(sender, "gm", ids[sender], now, *a, **kw)

    seq, now, next_arrival, next_tag = 0, 0.0, 0, 600
    busy: dict[str, tuple] = {}          # robot -> (request_id, tag, picked_at, delivered_at)
    waiting_claim: set[str] = set()
    pending: list = []                   # messages to feed at the next step
    offered = registered = refused = 0
    wall = 0.0
    steps = 0
    for _ in range(int(duration)):
        now += 1.0
        # Phones: bring in what has arrived, at a location the registry shows free.
        while next_arrival < len(arrivals) and arrivals[next_arrival] <= now:
            occupied = {p.location for p in state.packages.values()}
            free = [name for name in pickups if name not in occupied]
            if free:
                where = free[int(choice[next_arrival, 0] * len(free))]
                targets = [s for s in spots if s not in occupied and cell_of[s] != cell_of.get(where)]
                if targets:
                    to = targets[int(choice[next_arrival, 1] * len(targets))]
                    phone = phone_of_cell.get(cell_of[where], phones[0])
                    pending.append(msg(M.register_package, phone, next_tag, "load", where, to))
                    next_tag += 1
                    registered += 1
                else:
                    refused += 1
            else:
                refused += 1
            offered += 1
            next_arrival += 1
        # Robots: carry on with their requests, or ask for work.
        for r in robots:
            job = busy.get(r)
            if job and job[2] is not None and now >= job[2]:
                pending.append(msg(M.picked, r, job[0], tag=job[1]))
                busy[r] = (job[0], job[1], None, job[3])
            elif job and job[2] is None and now >= job[3]:
                pending.append(msg(M.delivered, r, job[0]))
                del busy[r]
            elif not job and r not in waiting_claim and now % 2 == 0:
                pending.append(msg(M.requests_query, r))
        entries = []
        for m in pending:
            seq += 1
            entries.append((seq, m))
        pending = []
        if now == 1.0:   # the operators log in first, then keep pinging
            for op in operators:
                seq += 1
                entries.append((seq, msg(M.login, phone_of(op.user), op.user, operator_password(scenario.seed, op.user))))
        elif now % 10 == 0:
            for op in operators:
                seq += 1
                entries.append((seq, msg(M.ping, phone_of(op.user))))
        t0 = time.perf_counter()
        state, sent = gm_step(config, state, tuple(entries), now)
        wall += time.perf_counter() - t0
        steps += 1
        problems = check_invariants(state)
        if problems:
            print("invariant broken at", now, problems[:3])
            return 1
        taken: set[int] = set()
        for m in sent:
            if m.kind == "requests" and m.recipient in robots and m.recipient not in busy:
                for record in m.get("requests"):
                    rid = record[0]
                    if rid not in taken:
                        taken.add(rid)
                        pending.append(msg(M.claim, m.recipient, rid))
                        waiting_claim.add(m.recipient)
                        break
            elif m.kind == "claim_granted":
                busy[m.recipient] = (m.get("request_id"), m.get("tag"), now + PICK_S, now + PICK_S + CARRY_S)
                waiting_claim.discard(m.recipient)
            elif m.kind == "claim_rejected":
                waiting_claim.discard(m.recipient)
            elif m.kind == "notification" and "arrived" in m.get("text"):
                pending.append(msg(M.acknowledge, m.recipient, m.get("tag")))
    metrics = gm_metrics(state)
    delivered, created = metrics["requests.delivered"], metrics["requests.created"]
    handled = state.counter("handled")
    lines = header("The GM's protocol under load", "gm_protocol_load.py", argv) + [
        f"- {args.robots} robots, {len(operators)} cell operators, {args.hours:g} simulated h at {args.rate:g} new packages/h offered",
        "",
        "| figure | value |",
        "| --- | ---: |",
        f"| arrivals offered / registered / no free location | {offered} / {registered} / {refused} |",
        f"| requests created | {created} |",
        f"| requests delivered / open / claimed / picked at the end | {delivered} / {metrics['requests.open']} / {metrics['requests.claimed']} / {metrics['requests.picked']} |",
        f"| requests per hour created | {created / args.hours:.0f} |",
        f"| messages handled / accepted / rejected | {handled} / {state.counter('accepted')} / {state.counter('rejected')} |",
        f"| GM invariant violations, checked after each of {steps} steps (lost requests) | 0 |",
        f"| attend time mean / max (s) | {metrics['requests.attend_time_s.mean'] or 0:.0f} / {metrics['requests.attend_time_s.max'] or 0:.0f} |",
        f"| GM wall time per step (mean) | {wall / steps * 1e3:.2f} ms |",
        f"| GM wall time per message handled | {wall / max(handled, 1) * 1e6:.0f} µs |",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
