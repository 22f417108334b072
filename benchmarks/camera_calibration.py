"""Calibrate the geometric ARUCO model against the rendered one (issue 3, camera).

One robot of scenarios/one_cell.yaml is placed, frame by frame, along a tour
past the cell's spot tables, the shelf and the charger (and turned on the
spot at each stop).  Both camera modes sit in the same diagram, on the same
scene: RgbdSensor + cv2.aruco (``rendered``) and the analytic model
(``geometric``).  At each frame both detectors run once (``ExecuteForcedEvents``)
and every (tag, camera, frame) that lies within the rendered detector's reach
-- in front, centre in the image, facing within 85 deg, marker at least 10 px
across -- is compared:

- detect/no-detect agreement between the modes (target >= 95 %);
- position and rotation error of each mode against the ground truth (the tag
  geometry's pose in the camera frame, from SceneGraph), binned by distance.

The geometric model's parameters (systems/camera.py GeometricParams) were
set from these figures.  Output: a markdown table on stdout and
benchmarks/results/camera_calibration.md.

    python benchmarks/camera_calibration.py [--step 0.25] [--no-write]
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import os
import platform
import sys
import time
import types
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pydrake.systems.framework import DiagramBuilder  # noqa: E402

from troca_drake import factory  # noqa: E402
from troca_drake.scenario import load_scenario  # noqa: E402
from troca_drake.systems import camera  # noqa: E402
from troca_drake.systems.robot import add_robot, add_robot_tags, set_arm_default  # noqa: E402
from troca_drake.systems.ur5_kinematics import Q_HOME  # noqa: E402
from troca_drake.systems.world import add_world  # noqa: E402

BINS = ((0.0, 1.0), (1.0, 2.0), (2.0, 3.0), (3.0, 4.0), (4.0, 6.0))
# The comparison set: tags a rendered camera could possibly decode.
CANDIDATE_MIN_PX = 10.0
CANDIDATE_MAX_INCIDENCE = math.radians(85.0)

# Stops (x, y, yaw_deg) of the tour through one_cell; frames are interpolated
# between them and the robot turns on the spot at each stop.
TOUR = [
    (6.0, 5.0, 180.0), (3.0, 4.6, -150.0), (2.0, 3.6, -90.0), (2.6, 4.2, -120.0),
    (5.0, 2.0, 180.0), (4.6, 1.5, 180.0), (5.6, 2.8, 150.0),
    (7.0, 6.5, 90.0), (6.5, 8.6, 90.0), (8.0, 8.9, 90.0), (9.5, 8.6, 90.0), (8.0, 7.5, 80.0),
    (9.5, 5.5, 0.0), (10.2, 5.0, 0.0), (9.0, 4.0, 30.0), (7.0, 5.0, 0.0),
]


def tour_frames(step: float, turn_deg: float = 15.0) -> list[tuple[float, float, float]]:
    """Base poses (x, y, yaw rad) every `step` metres along TOUR, with a yaw sweep at each stop."""
    frames = []
    for (x0, y0, a0), (x1, y1, a1) in zip(TOUR, TOUR[1:]):
        for k in range(-2, 3):   # look around at the stop
            frames.append((x0, y0, math.radians(a0 + k * turn_deg)))
        n = max(1, int(math.hypot(x1 - x0, y1 - y0) / step))
        da = (a1 - a0 + 180.0) % 360.0 - 180.0
        for i in range(1, n):
            s = i / n
            frames.append((x0 + s * (x1 - x0), y0 + s * (y1 - y0), math.radians(a0 + s * da)))
    return frames


def _inside(poly, x, y) -> bool:
    """Point-in-polygon (even-odd rule)."""
    inside = False
    pts = np.asarray(poly, dtype=float)
    for (x0, y0), (x1, y1) in zip(pts, np.roll(pts, -1, axis=0)):
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


def target_frames(scenario, targets, distances, spread_deg=(-35.0, 0.0, 35.0), aim_deg=(-12.0, 0.0, 12.0)):
    """Base poses that put each target tag in the left or the right camera.

    ``targets`` are (x, y, out_yaw) of tags facing horizontally along out_yaw.
    For every target, camera distance d and bearing a off the tag's normal, the
    robot stands so that the camera sits there, aimed at the tag give or take
    ``aim_deg`` (cycled), with the left and then the right camera.  Poses whose
    base leaves the floor or enters a no-go region are skipped.
    """
    from troca_drake import robot_geometry as geo
    from troca_drake.scenario import no_go_regions
    regions = [poly for _, poly in no_go_regions(scenario)]
    sx, sy = scenario.floor.size
    frames, k = [], 0
    for tx, ty, out in targets:
        for d in distances:
            for a in spread_deg:
                bearing = out + math.radians(a)
                cx, cy = tx + d * math.cos(bearing), ty + d * math.sin(bearing)
                for cam_x, cam_y, _, cam_yaw in (geo.CAMERA_LEFT, geo.CAMERA_RIGHT):
                    look = math.atan2(ty - cy, tx - cx) + math.radians(aim_deg[k % len(aim_deg)])
                    k += 1
                    yaw = look - cam_yaw
                    c, s = math.cos(yaw), math.sin(yaw)
                    bx, by = cx - (c * cam_x - s * cam_y), cy - (s * cam_x + c * cam_y)
                    if not (0.5 < bx < sx - 0.5 and 0.5 < by < sy - 0.5):
                        continue
                    if any(_inside(poly, bx, by) for poly in regions):
                        continue
                    frames.append((bx, by, yaw))
    return frames


def static_tag_targets(scene_tags, query):
    """(x, y, out_yaw) of every anchored tag that faces roughly horizontally."""
    ids, R, p, _, _, _ = scene_tags.poses(query)
    out = []
    for i in range(len(ids)):
        n = R[i][:, 2]
        if abs(n[2]) < 0.3:
            out.append((float(p[i][0]), float(p[i][1]), math.atan2(n[1], n[0])))
    return out


# Calibration boards in one_cell's open floor: (id, full side m, x, y, facing yaw deg, centre height m).
# They give the calibration the tag sizes the scene lacks in view (spot and slot tags are 0.10 m,
# packages 0.12 m, robots 0.22 m), at the heights those tags sit at.
BOARDS = ((100, 0.10, 6.0, 2.6, -90.0, 0.42), (101, 0.12, 6.6, 2.6, -90.0, 0.56),
          (102, 0.16, 7.2, 2.6, -90.0, 0.32), (103, 0.22, 7.8, 2.6, -90.0, 0.20),
          (104, 0.10, 4.8, 7.0, 180.0, 0.63), (105, 0.12, 4.8, 6.4, 180.0, 0.42),
          (106, 0.16, 4.8, 5.8, 180.0, 0.90), (107, 0.22, 4.8, 5.2, 180.0, 0.20))
BOARD_DEPTH = 0.05


def add_boards(plant, dictionary: str, cache_dir: str) -> dict[int, float]:
    """Register the calibration boards (a grey post with a tag on its face); returns their sizes."""
    from pydrake.geometry import Box, GeometryInstance, IllustrationProperties, Mesh, PerceptionProperties
    from pydrake.math import RigidTransform, RotationMatrix
    from pydrake.multibody.plant import CoulombFriction
    from troca_drake.systems import tags
    from troca_drake.systems.world import facing_tag_pose
    sizes = {}
    for tag_id, side, x, y, yaw_deg, z in BOARDS:
        yaw = math.radians(yaw_deg)
        c, s = math.cos(yaw), math.sin(yaw)
        h = z + side / 2 + 0.05
        X_post = RigidTransform(RotationMatrix.MakeZRotation(yaw), [x - c * BOARD_DEPTH / 2, y - s * BOARD_DEPTH / 2, h / 2])
        size = (BOARD_DEPTH, side + 0.1, h)
        name = f"board_{tag_id}"
        plant.RegisterVisualGeometry(plant.world_body(), X_post, Box(*size), name, np.array([0.5, 0.5, 0.55, 1.0]))
        plant.RegisterCollisionGeometry(plant.world_body(), X_post, Box(*size), name, CoulombFriction(0.5, 0.5))
        instance = GeometryInstance(facing_tag_pose(x + c * 0.002, y + s * 0.002, z, yaw),
                                    Mesh(tags.tag_mesh(tag_id, dictionary, side, cache_dir)),
                                    tags.tag_geometry_name(name, tag_id))
        instance.set_illustration_properties(IllustrationProperties())
        instance.set_perception_properties(PerceptionProperties())
        plant.RegisterVisualGeometry(plant.world_body(), instance)
        sizes[tag_id] = side
    return sizes


def build(scenario):
    """one_cell's plant, world, robot and packages with both camera modes on the robot."""
    builder = DiagramBuilder()
    plant, scene_graph = factory.add_plant(builder, scenario)
    world = add_world(plant, scenario)
    cfg = scenario.robots[0]
    handles = add_robot(plant, cfg.name, (cfg.pose[0], cfg.pose[1], math.radians(cfg.pose[2])))
    add_robot_tags(plant, handles, cfg.tag, world.tag_dictionary, world.cache_dir)
    sizes = dict(camera.tag_sizes(scenario))
    sizes.update(add_boards(plant, world.tag_dictionary, world.cache_dir))
    plant.Finalize()
    set_arm_default(plant, handles, Q_HOME)
    factory.add_packages(builder, scene_graph, plant, scenario, world, [handles])
    robots = {cfg.name: types.SimpleNamespace(handles=handles)}
    rendered = camera.add_cameras(builder, plant, scene_graph, robots, scenario, world.tag_dictionary,
                                  mode="rendered", sizes=sizes)[cfg.name]
    geometric = camera.add_cameras(builder, plant, scene_graph, robots, scenario, world.tag_dictionary,
                                   mode="geometric", sizes=sizes)[cfg.name]
    diagram = builder.Build()
    return diagram, plant, scene_graph, handles, rendered, geometric, sizes


def truth_in_view(scene_tags, query, X_WC, K, width, height):
    """Every tag geometry in the comparison set: (id, distance, p_CT, R_CT)."""
    ids, R_WT, p_WT, sides, _, _ = scene_tags.poses(query)
    R_CW = X_WC.rotation().matrix().T
    p_WC = X_WC.translation()
    out = []
    for i in range(len(ids)):
        p = R_CW @ (p_WT[i] - p_WC)
        d = float(np.linalg.norm(p))
        if p[2] <= camera.CLIP_NEAR:
            continue
        u = K[0, 0] * p[0] / p[2] + K[0, 2]
        v = K[1, 1] * p[1] / p[2] + K[1, 2]
        if not (0 <= u < width and 0 <= v < height):
            continue
        facing = float(R_WT[i][:, 2] @ (p_WC - p_WT[i])) / d
        if facing < math.cos(CANDIDATE_MAX_INCIDENCE):
            continue
        if K[0, 0] * sides[i] / d < CANDIDATE_MIN_PX:
            continue
        out.append((int(ids[i]), d, p, R_CW @ R_WT[i], _edge_px(K, p, R_CW @ R_WT[i], sides[i]),
                    math.degrees(math.acos(min(1.0, facing)))))
    return out


def _edge_px(K, p_CT, R_CT, side):
    """The shortest projected edge (px) of a marker of `side` at (R_CT, p_CT)."""
    local = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]]) * side / 2
    c = p_CT + local @ R_CT.T
    uv = np.stack([K[0, 0] * c[:, 0] / c[:, 2], K[1, 1] * c[:, 1] / c[:, 2]], axis=1)
    return float(np.linalg.norm(uv - np.roll(uv, -1, axis=0), axis=1).min())


def errors(det, truths):
    """(position error m, rotation error rad) of a detection against the nearest true geometry."""
    p = np.array(det.pose[:3])
    best = min((t for t in truths if t[0] == det.id), key=lambda t: np.linalg.norm(t[2] - p), default=None)
    if best is None:
        return None
    q_true = camera.quaternion_from_rotation(best[3])
    return float(np.linalg.norm(best[2] - p)), camera.rotation_angle_between(q_true, det.pose[3:]), best[1]


def run(step: float, dump: str | None = None):
    scenario = load_scenario(str(ROOT / "scenarios" / "one_cell.yaml"))
    diagram, plant, scene_graph, handles, rendered, geometric, sizes = build(scenario)
    context = diagram.CreateDefaultContext()
    plant_ctx = plant.GetMyMutableContextFromRoot(context)
    sg_ctx = scene_graph.GetMyContextFromRoot(context)
    aruco = rendered["tag_detections"].get_system()
    geo_sys = geometric["tag_detections"].get_system()
    aruco_ctx = aruco.GetMyMutableContextFromRoot(context)
    geo_ctx = geo_sys.GetMyMutableContextFromRoot(context)
    info = camera.camera_info()
    K = camera.intrinsic_matrix(info)
    mounts = camera.camera_mounts(plant, handles)
    query = scene_graph.get_query_output_port().Eval(sg_ctx)
    scene_tags = camera.SceneTags(query, sizes)
    frames = tour_frames(step) + target_frames(scenario, static_tag_targets(scene_tags, query),
                                               np.arange(0.8, 4.81, 0.4))
    rows = []           # (frame, camera, id, distance, rendered?, geometric?, err_r, err_g)
    t_render, t_geo = [], []
    for k, (x, y, yaw) in enumerate(frames):
        context.SetTime(k / scenario.sensing.camera_rate_hz)
        plant.SetPositions(plant_ctx, handles.base, [x, y, yaw])
        query = scene_graph.get_query_output_port().Eval(sg_ctx)
        t0 = time.perf_counter()
        aruco.ExecuteForcedEvents(aruco_ctx)
        t1 = time.perf_counter()
        geo_sys.ExecuteForcedEvents(geo_ctx)
        t2 = time.perf_counter()
        if k > 0:   # the first render warms VTK up
            t_render.append(t1 - t0)
        t_geo.append(t2 - t1)
        if dump:
            import cv2
            for cam_name in camera.CAMERAS:
                sensor = diagram.GetSubsystemByName(f"{handles.name}.{cam_name}")
                image = sensor.color_image_output_port().Eval(sensor.GetMyContextFromRoot(context))
                cv2.imwrite(f"{dump}/{k:04d}_{cam_name}.png", cv2.cvtColor(image.data[:, :, :3], cv2.COLOR_RGB2BGR))
        det_r = rendered["tag_detections"].Eval(aruco_ctx)
        det_g = geometric["tag_detections"].Eval(geo_ctx)
        body = plant.get_body_poses_output_port().Eval(plant_ctx)[handles.base_body_index]
        for c, (mount, side_r, side_g) in enumerate(zip(mounts, (det_r.left, det_r.right),
                                                        (det_g.left, det_g.right))):
            X_WC = body @ mount.X_BC
            truths = truth_in_view(scene_tags, query, X_WC, K, info.width(), info.height())
            by_r = {d.id: d for d in side_r}
            by_g = {d.id: d for d in side_g}
            for tag_id in sorted({t[0] for t in truths}):
                near = min((t for t in truths if t[0] == tag_id), key=lambda t: t[1])
                dist = near[1]
                er = errors(by_r[tag_id], truths) if tag_id in by_r else None
                eg = errors(by_g[tag_id], truths) if tag_id in by_g else None
                rows.append((k, c, tag_id, dist, tag_id in by_r, tag_id in by_g, er, eg, sizes[tag_id],
                             near[4], near[5]))
            # Detections outside the comparison set count as disagreements too.
            for tag_id in (set(by_r) | set(by_g)) - {t[0] for t in truths}:
                rows.append((k, c, tag_id, float("nan"), tag_id in by_r, tag_id in by_g, None, None,
                             sizes.get(tag_id, 0.0), float("nan"), float("nan")))
    if dump:
        import pickle
        with open(f"{dump}/rows.pkl", "wb") as f:
            pickle.dump(rows, f)
    return frames, rows, t_render, t_geo, scene_tags


def percentile(values, q):
    return float(np.percentile(values, q)) if len(values) else float("nan")


def report(step: float, frames, rows, t_render, t_geo, scene_tags) -> str:
    n = len(rows)
    agree = sum(r[4] == r[5] for r in rows)
    both = sum(r[4] and r[5] for r in rows)
    only_r = sum(r[4] and not r[5] for r in rows)
    only_g = sum(r[5] and not r[4] for r in rows)
    lines = []
    lines.append("# Camera calibration: geometric vs rendered ARUCO\n")
    lines.append(f"- date: {dt.datetime.now(dt.timezone.utc).isoformat(timespec='seconds')}")
    lines.append(f"- machine: {os.cpu_count()} cores, {platform.processor() or platform.machine()}, "
                 f"{platform.platform()}")
    from importlib.metadata import version
    lines.append(f"- python {platform.python_version()}, drake {version('drake')}, opencv {version('opencv-python-headless')}")
    lines.append(f"- command: `python benchmarks/camera_calibration.py --step {step}`")
    lines.append(f"- scene: scenarios/one_cell.yaml, robot troca_1 placed at {len(frames)} frames: a tour past "
                 "the spots, the shelf and the charger, then passes that put each location and charger tag "
                 f"in the left or right camera at 0.8-4.8 m and -35/0/+35 deg off its normal; "
                 f"{scene_tags.num_tags} tag quads")
    lines.append(f"- camera: {camera.IMAGE_WIDTH}x{camera.IMAGE_HEIGHT}, horizontal fov "
                 f"{math.degrees(camera.HFOV):.0f} deg, corner offset {camera.CORNER_OFFSET_PX} px, "
                 f"geometric {camera.GeometricParams()}")
    lines.append("")
    lines.append("## Detect / no-detect agreement per (tag, camera, frame)\n")
    lines.append("Comparison set: the tag's centre in the image, in front, facing within "
                 f"{math.degrees(CANDIDATE_MAX_INCIDENCE):.0f} deg and its marker at least "
                 f"{CANDIDATE_MIN_PX:.0f} px across, plus any detection outside it.\n")
    lines.append("| cases | both detect | rendered only | geometric only | neither | agreement |")
    lines.append("| ---: | ---: | ---: | ---: | ---: | ---: |")
    lines.append(f"| {n} | {both} | {only_r} | {only_g} | {n - both - only_r - only_g} | "
                 f"{100.0 * agree / max(n, 1):.1f} % |")
    lines.append("")
    lines.append("By tag size (full side, m):\n")
    lines.append("| tag side | cases | agreement | rendered detects | geometric detects |")
    lines.append("| ---: | ---: | ---: | ---: | ---: |")
    for side in sorted({r[8] for r in rows}):
        sub = [r for r in rows if r[8] == side]
        lines.append(f"| {side:.2f} | {len(sub)} | {100.0 * sum(r[4] == r[5] for r in sub) / len(sub):.1f} % | "
                     f"{sum(r[4] for r in sub)} | {sum(r[5] for r in sub)} |")
    lines.append("")
    lines.append("## Pose error against ground truth, by distance\n")
    lines.append("Position error |p - p_true| (m) and rotation error (deg), median / 90th percentile; "
                 "agreement within the bin.\n")
    lines.append("| distance m | cases | agreement | rendered n | rendered pos med / p90 | rendered rot med / p90 | "
                 "geometric n | geometric pos med / p90 | geometric rot med / p90 |")
    lines.append("| --- | ---: | ---: | ---: | --- | --- | ---: | --- | --- |")
    for lo, hi in BINS:
        sub = [r for r in rows if lo <= r[3] < hi]
        if not sub:
            continue
        er = [r[6] for r in sub if r[6] is not None]
        eg = [r[7] for r in sub if r[7] is not None]
        fmt = lambda es, j, scale: (f"{scale * percentile([e[j] for e in es], 50):.3f} / "
                                    f"{scale * percentile([e[j] for e in es], 90):.3f}") if es else "-"
        lines.append(f"| {lo:.0f}-{hi:.0f} | {len(sub)} | {100.0 * sum(r[4] == r[5] for r in sub) / len(sub):.1f} % | "
                     f"{len(er)} | {fmt(er, 0, 1)} | {fmt(er, 1, 180 / math.pi)} | "
                     f"{len(eg)} | {fmt(eg, 0, 1)} | {fmt(eg, 1, 180 / math.pi)} |")
    lines.append("")
    lines.append("## Cost per frame (both cameras of one robot)\n")
    lines.append("| mode | median ms | p90 ms |")
    lines.append("| --- | ---: | ---: |")
    lines.append(f"| rendered: render 2 x {camera.IMAGE_WIDTH}x{camera.IMAGE_HEIGHT} + detect + solvePnP | "
                 f"{1e3 * percentile(t_render, 50):.1f} | {1e3 * percentile(t_render, 90):.1f} |")
    lines.append(f"| geometric (whole update, 1 robot) | {1e3 * percentile(t_geo, 50):.2f} | "
                 f"{1e3 * percentile(t_geo, 90):.2f} |")
    lines.append("")
    disagreements = [r for r in rows if r[4] != r[5]]
    if disagreements:
        lines.append("## Disagreements\n")
        lines.append("| frame | camera | tag | side m | distance m | min edge px | incidence deg | rendered | geometric |")
        lines.append("| ---: | --- | ---: | ---: | ---: | ---: | ---: | --- | --- |")
        for r in disagreements[:40]:
            lines.append(f"| {r[0]} | {camera.CAMERAS[r[1]]} | {r[2]} | {r[8]:.2f} | {r[3]:.2f} | {r[9]:.1f} | "
                         f"{r[10]:.0f} | {'yes' if r[4] else 'no'} | {'yes' if r[5] else 'no'} |")
        if len(disagreements) > 40:
            lines.append(f"\n({len(disagreements) - 40} more)")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--step", type=float, default=0.25, help="metres between frames along the tour")
    parser.add_argument("--no-write", action="store_true", help="print only")
    parser.add_argument("--dump", help="write every camera image into this folder (debugging)")
    args = parser.parse_args(argv)
    text = report(args.step, *run(args.step, args.dump))
    print(text)
    if not args.no_write:
        out = ROOT / "benchmarks" / "results" / "camera_calibration.md"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
