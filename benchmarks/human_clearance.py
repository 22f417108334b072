"""Closest approaches of robots and people in a run, from its log.mcap.

    python benchmarks/human_clearance.py OUT_DIR [--below 1.0] [--top 10]

Reads the robots' /<robot>/pose and the people's /humans topics (5 Hz by
default) and prints, for every robot-person encounter closer than `--below`,
the closest moment: time, robot, person, the gap from the robot's outline to
the person's body edge (the same measure as `safety.min_human_distance_m`,
which is sampled at the metrics rate, so it can be a little smaller), and who
was moving.  Use it to see why a run's minimum human distance is what it is.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from troca_drake import robot_geometry as geo
from troca_drake.systems.humans import HUMAN_RADIUS


def yaw_of(q) -> float:
    return math.atan2(2 * (q["w"] * q["z"] + q["x"] * q["y"]), 1 - 2 * (q["y"] ** 2 + q["z"] ** 2))


def read(log: Path):
    robots: dict[str, dict[float, tuple]] = {}
    people: dict[float, list] = {}
    with open(log, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            topic = channel.topic
            if topic == "/humans":
                people[round(message.log_time * 1e-9, 3)] = json.loads(message.data)["people"]
            elif topic.endswith("/pose") and topic.count("/") == 2:
                body = json.loads(message.data)["pose"]
                p = body["position"]
                robots.setdefault(topic.split("/")[1], {})[round(message.log_time * 1e-9, 3)] = (
                    p["x"], p["y"], yaw_of(body["orientation"]))
    return robots, people


def encounters(robots, people, below: float):
    """The closest moment of each run of samples closer than `below`, per robot-person pair."""
    found = []
    times = sorted(people)
    for robot, poses in robots.items():
        closest: dict[str, tuple] = {}
        for t in times:
            if t not in poses:
                continue
            pose = poses[t]
            for person in people[t]:
                gap = float(geo.outline_distance(((person["x"], person["y"]),), pose)[0]) - HUMAN_RADIUS
                name = person["name"]
                if gap < below:
                    if name not in closest or gap < closest[name][1]:
                        closest[name] = (t, gap, pose, (person["x"], person["y"]))
                elif name in closest:
                    found.append((robot, name, *closest.pop(name)))
        found += [(robot, name, *c) for name, c in closest.items()]
    return sorted(found, key=lambda e: e[3])


def speed(series: dict, t: float, key) -> float:
    """Speed at t from the neighbouring samples of a time series of positions."""
    ts = sorted(series)
    i = ts.index(t)
    a, b = ts[max(0, i - 1)], ts[min(len(ts) - 1, i + 1)]
    if b == a:
        return 0.0
    pa, pb = key(series[a]), key(series[b])
    return math.hypot(pb[0] - pa[0], pb[1] - pa[1]) / (b - a)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir", type=Path)
    ap.add_argument("--below", type=float, default=1.0, help="report encounters closer than this (m)")
    ap.add_argument("--top", type=int, default=10)
    args = ap.parse_args(argv)
    robots, people = read(args.out_dir / "log.mcap")
    if not people:
        raise SystemExit(f"{args.out_dir / 'log.mcap'} has no /humans topic (a run without people?)")
    found = encounters(robots, people, args.below)
    print(f"{len(found)} encounters closer than {args.below} m "
          f"({len(people)} samples of {len(people[next(iter(people))])} people, {len(robots)} robots)")
    for robot, person, t, gap, pose, xy in found[:args.top]:
        v_robot = speed(robots[robot], t, lambda p: p[:2])
        k = [p["name"] for p in people[t]].index(person)
        v_person = speed(people, t, lambda ps, k=k: (ps[k]["x"], ps[k]["y"]))
        print(f"  t = {t:7.1f} s  {robot} / {person}: {gap:.2f} m  robot at ({pose[0]:.1f}, {pose[1]:.1f}) "
              f"{v_robot:.2f} m/s, person at ({xy[0]:.1f}, {xy[1]:.1f}) {v_person:.2f} m/s")
    if found:
        print(f"minimum {min(e[3] for e in found):.3f} m")


if __name__ == "__main__":
    main()
