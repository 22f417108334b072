"""Calibrate the geometric ARUCO model against the rendered one (issue 3, camera).

One robot of scenarios/one_cell.yaml is placed, frame by frame, along a tour
past the cell's spot tables, the shelf and the charger (and turned on the
spot at each stop).  Both camera modes sit in the same diagram, on the same
scene: RgbdSensor + cv2.aruco (``rendered``) and the analytic model
(``geometric``).  At each frame both detectors run once (``ExecuteForcedEvents``)
and every (tag, camera, frame) that lies within the rendered detector's reach
-- in front, centre in the image, facing within 85 deg, marker at least N px
across head-on, N = 10 (the set of before the size limit) or the detector's
own size limit camera.MIN_MARKER_SIDE_PX -- is compared:

- detect/no-detect agreement between the modes (target >= 95 %), on both sets;
- detections, distances to first identification and detection range, with the
  detector as it is and as it was before the size limit (same images);
- position and rotation error of each mode against the ground truth (the tag
  geometry's pose in the camera frame, from SceneGraph), binned by distance.

The geometric model's parameters (systems/camera.py GeometricParams) were
set from these figures.  Output: a markdown table on stdout and
benchmarks/results/camera_calibration.md.

    python benchmarks/camera_calibration.py [--step 0.25] [--no-write]
"""

from __future__ import annotations

import argparse
import dataclasses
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
    ids, R, p, _, _ = scene_tags.poses(query)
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


# min_outline_px is not fitted: it is the rendered detector's own size limit (camera.MIN_MARKER_CONTOUR_PX).
FIT_FIELDS = ("min_width_px", "min_contrast", "max_incidence", "image_margin_px", "max_border_hidden",
              "min_quiet_shade", "max_range")
FIT_GRID = {
    "min_width_px": [4.0 + 0.5 * i for i in range(19)],
    "min_contrast": [0.0, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.1, 0.15, 0.2, 0.3],
    "max_incidence": [math.radians(a) for a in (60, 65, 70, 75, 80, 85, 89)],
    "image_margin_px": [0.0, 1.0, 2.0, 3.0, 4.0, 6.0],
    "max_border_hidden": [0.0, 0.125, 0.25, 0.375, 0.5, 0.625, 1.0],
    "min_quiet_shade": [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.7, np.inf],
    "max_range": [4.0, 4.5, 5.0, 5.5, 6.0, 7.0, 8.0, 99.0],
}


OBS_FIELDS = ("distance", "width_px", "side_px", "outline_px", "margin_px", "incidence", "light_cos", "see_through", "marker_hidden",
              "border_hidden", "border_shade")


def frontal_px(K, marker_side, distance):
    return K[0, 0] * marker_side / np.maximum(distance, 1e-9)


def run(step: float, limit: int | None = None):
    """Render and decide every frame in both modes; returns per-frame records and timings."""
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
    W, H = info.width(), info.height()
    mounts = camera.camera_mounts(plant, handles)
    query = scene_graph.get_query_output_port().Eval(sg_ctx)
    scene_tags = camera.SceneTags(query, sizes)
    frames = tour_frames(step) + target_frames(scenario, static_tag_targets(scene_tags, query),
                                               np.arange(0.8, 4.81, 0.4))
    n_tour = len(tour_frames(step))
    stride = max(1, len(frames) // limit) if limit else 1
    frames = frames[::stride]
    # The same images decoded by the detector as it was before the size limit (camera.make_aruco_detector legacy).
    sensors = [diagram.GetSubsystemByName(f"{handles.name}.{c}") for c in camera.CAMERAS]
    sensor_ctx = [sn.GetMyContextFromRoot(context) for sn in sensors]
    unlimited = camera.make_aruco_detector(aruco._dictionary_name, legacy=True)
    records = []        # per (frame, camera): observables, ids, rendered and geometric detections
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
        det_r = rendered["tag_detections"].Eval(aruco_ctx)
        det_g = geometric["tag_detections"].Eval(geo_ctx)
        ids, R_WT, p_WT, sides, occluders = scene_tags.poses(query)
        body = plant.get_body_poses_output_port().Eval(plant_ctx)[handles.base_body_index]
        for c, (mount, side_r, side_g) in enumerate(zip(mounts, (det_r.left, det_r.right), (det_g.left, det_g.right))):
            X_WC = body @ mount.X_BC
            obs = camera.tag_observables(X_WC.rotation().matrix(), X_WC.translation(), K, W, H,
                                         R_WT, p_WT, sides, occluders)
            image = sensors[c].color_image_output_port().Eval(sensor_ctx[c]).data   # cached: no new render
            before = camera.decode_image(image, unlimited, K, sizes)
            records.append(dict(frame=k, camera=c, obs=obs, ids=ids[obs.index], sides=sides[obs.index],
                                rendered={d.id: d for d in side_r}, geometric={d.id: d for d in side_g},
                                unlimited={d.id: d for d in before}, tour=k * stride < n_tour))
    return frames, records, t_render, t_geo, scene_tags, sizes, K


def case_table(records, K, sizes):
    """One row per (frame, camera, tag id) that is in the comparison set or detected by either mode.

    Geometry arrays (one entry per tag geometry in front of the camera) with
    ``case`` giving the row each belongs to, so that a parameter set can be
    evaluated vectorised: a row is predicted when any of its geometries is.
    """
    geo = {f: [] for f in ("case",) + OBS_FIELDS}
    rows = []
    for rec in records:
        obs = rec["obs"]
        W, H = 2 * K[0, 2] + 1, 2 * K[1, 2] + 1
        reach = ((obs.uv_centre[:, 0] >= 0) & (obs.uv_centre[:, 0] < W) & (obs.uv_centre[:, 1] >= 0)
                 & (obs.uv_centre[:, 1] < H) & (obs.incidence < CANDIDATE_MAX_INCIDENCE))
        frontal = frontal_px(K, rec["sides"], obs.distance)
        in_set = reach & (frontal >= CANDIDATE_MIN_PX)
        in_limit = reach & (frontal >= camera.MIN_MARKER_SIDE_PX)
        by_id: dict[int, list[int]] = {}
        for j, tag_id in enumerate(rec["ids"]):
            by_id.setdefault(int(tag_id), []).append(j)
        for tag_id in sorted(set(by_id) | set(rec["rendered"]) | set(rec["geometric"])):
            js = by_id.get(tag_id, [])
            inside = bool(any(in_set[j] for j in js))
            r, g = tag_id in rec["rendered"], tag_id in rec["geometric"]
            row = len(rows)
            # The geometry the truth is taken from: in the set if any, else the nearest.
            best = min(js, key=lambda j: (not in_set[j], obs.distance[j])) if js else None
            rows.append(dict(frame=rec["frame"], camera=rec["camera"], id=tag_id, side=sizes.get(tag_id, 0.0),
                             in_set=inside, in_limit=bool(any(in_limit[j] for j in js)), rendered=r, geometric=g,
                             unlimited=tag_id in rec.get("unlimited", {}), det_u=rec.get("unlimited", {}).get(tag_id),
                             tour=rec.get("tour", False), j=best, obs=obs,
                             det_r=rec["rendered"].get(tag_id), det_g=rec["geometric"].get(tag_id)))
            for j in js:
                geo["case"].append(row)
                for f in OBS_FIELDS:
                    geo[f].append(getattr(obs, f)[j])
    geo = {f: np.asarray(v) for f, v in geo.items()}
    return rows, geo


def predict_rows(geo, n_rows, params) -> np.ndarray:
    """The model's decision per row: camera.detected_by_model on every geometry, any per row."""
    ok = camera.detected_by_model(types.SimpleNamespace(**{f: geo[f] for f in OBS_FIELDS}), params, 0, 0)
    out = np.zeros(n_rows, dtype=bool)
    np.logical_or.at(out, geo["case"][ok], True)
    return out


def agreement(rows_mask, in_set, rendered, predicted) -> tuple[float, int]:
    counted = rows_mask & (in_set | rendered | predicted)
    n = int(counted.sum())
    return (float((rendered == predicted)[counted].sum()) / max(n, 1), n)


def fit(rows, geo, start: camera.GeometricParams, sweeps: int = 3):
    """Coordinate descent over FIT_GRID on even frames; returns (params, train, test agreement)."""
    in_set = np.array([r["in_set"] for r in rows])
    rendered = np.array([r["rendered"] for r in rows])
    train = np.array([r["frame"] % 2 == 0 for r in rows])
    params = start
    score = lambda p: agreement(train, in_set, rendered, predict_rows(geo, len(rows), p))[0]
    best = score(params)
    for _ in range(sweeps):
        changed = False
        for name in FIT_FIELDS:
            for value in FIT_GRID[name]:
                cand = dataclasses.replace(params, **{name: value})
                s_ = score(cand)
                if s_ > best + 1e-12:
                    best, params, changed = s_, cand, True
        if not changed:
            break
    pred = predict_rows(geo, len(rows), params)
    return params, agreement(train, in_set, rendered, pred), agreement(~train, in_set, rendered, pred)


def fit_noise(rows, K, flip_deg: float = 30.0):
    """The geometric noise model's (depth_px, lateral_px, rot_px) from the rendered detections' errors.

    Errors are expressed in the model's pixel units (systems/camera.py
    GeometricParams): depth along the line of sight over d / s_px, each lateral
    axis over d / f, rotation times s_px.  Robust estimates (median-based, so
    the IPPE flips do not dominate); rotations beyond ``flip_deg`` are IPPE's
    mirror solution and are counted apart.  Returns (depth_px, lateral_px,
    rot_px, flip fraction, n).
    """
    from troca_drake.systems import tags
    f = K[0, 0]
    depth, lateral, rot, flips, n = [], [], [], 0, 0
    for r in rows:
        if r["det_r"] is None or r["j"] is None or r["side"] <= 0:
            continue
        o, j = r["obs"], r["j"]
        p_true = o.p_CT[j]
        d = float(np.linalg.norm(p_true))
        los = p_true / d
        s_px = f * tags.tag_marker_side(r["side"]) / d
        e = np.array(r["det_r"].pose[:3]) - p_true
        depth.append(float(e @ los) * s_px / d)
        lateral.append(float(np.linalg.norm(e - (e @ los) * los)) * f / d)
        angle = camera.rotation_angle_between(camera.quaternion_from_rotation(o.R_CT[j]), r["det_r"].pose[3:])
        n += 1
        if angle > math.radians(flip_deg):
            flips += 1
            continue
        rot.append(angle * s_px)
    if n == 0:
        return float("nan"), float("nan"), float("nan"), float("nan"), 0
    depth = np.array(depth)
    depth_px = 1.4826 * float(np.median(np.abs(depth - np.median(depth))))
    lateral_px = float(np.median(lateral)) / 1.1774      # Rayleigh median, 2 axes
    rot_px = float(np.median(rot)) / 1.5382              # chi (3 dof) median, 3 axes
    return depth_px, lateral_px, rot_px, flips / n, n


def errors(det, row):
    """(position error m, rotation error rad) of a detection against its true geometry."""
    if det is None or row["j"] is None:
        return None
    obs, j = row["obs"], row["j"]
    p_true, R_true = obs.p_CT[j], obs.R_CT[j]
    q_true = camera.quaternion_from_rotation(R_true)
    return float(np.linalg.norm(p_true - np.array(det.pose[:3]))), camera.rotation_angle_between(q_true, det.pose[3:])


def percentile(values, q):
    return float(np.percentile(values, q)) if len(values) else float("nan")


def _category(row, params):
    """Why a (tag, camera, frame) is hard: the first model condition it is near or fails."""
    if row["j"] is None:
        return "no geometry in front"
    o, j = row["obs"], row["j"]
    if not row["in_set"]:
        return "outside comparison set"
    if o.marker_hidden[j]:
        return "marker occluded"
    if o.border_hidden[j] > params.max_border_hidden:
        return "quiet zone occluded"
    if o.light_cos[j] * o.see_through[j] < params.min_contrast:
        return "dim (headlight, see-through volume)" if o.see_through[j] < 1 else "unlit (headlight)"
    if o.margin_px[j] < params.image_margin_px:
        return "at/over image border"
    if o.incidence[j] > params.max_incidence:
        return "incidence"
    if o.distance[j] > params.max_range:
        return "range"
    if o.width_px[j] < params.min_width_px and o.outline_px[j] >= params.min_outline_px:
        return "narrow (oblique)"
    w = o.side_px[j]
    if w < 18:
        lo = int(w // 2 * 2)
        return f"side {lo}-{lo + 2} px"
    return "side >= 18 px"


NOTES = """## What the rendered detector responds to (found on this data, December 2026)

- Lighting: RenderEngineVtk's only light is a headlight along the optical axis, so a face's brightness is the
  cosine between its normal and the reversed axis, not the viewing angle; a tag near the image edge can face the
  camera and still render black (model: `light_cos`).
- See-through volumes: the work cells are 0.9-alpha prisms.  The old model took their proximity geometry as
  walls; the renderer draws them translucent and well-lit tags behind them still decode (model: `see_through`).
  Occluders are now the perception geometry, which is what the renderer draws.
- Oblique markers: the shortest projected edge overstates a marker seen at an angle (a thin parallelogram has
  long edges); the narrowest width (area / longest edge) predicts decoding better.
- Quiet zone: ArUco needs a light rim around the marker's black border, not the tag's own white: a lit face
  hiding the quiet zone does as well (package 201's, behind a shelf lip, decodes; model: `border_shade`,
  `min_quiet_shade`).  The lowest shelf-slot tags (ids 10-12, centred 4 cm above the floor, 10 cm tall) reach
  1 cm below the floor, which hides their lower border behind a face the headlight barely lights (grey 0.18);
  they rarely decode, and the few times they do the model does not follow.  This is a scene placement
  (systems/world.py), left as it is.
- Size: with OpenCV's defaults, below about 8 px of marker width almost nothing decoded, above about 12 px
  almost everything, and in between the decision flipped with millimetre moves of the robot.  The detector now
  rejects outlines under the size limit (camera.MIN_MARKER_SIDE_PX) before decoding; the flip is left to the
  limit's own band, about half a pixel of side wide (outline pixels come in fours), which the geometric model
  computes from the projected quad (`outline_px`) -- see the repeatability table above.
- Threshold constant: OpenCV's default (7 grey levels) is for camera noise; renders have none, and markers
  dimmed by the headlight or a work cell lost their blurred bits.  At 2 they decode consistently
  (camera.ADAPTIVE_THRESH_CONSTANT), with no wrong ids on this data.
- IPPE: about one rendered pose in ten (one in six before the size limit) is the planar pose's mirror solution
  (rotation error above 30 deg); the geometric model's Gaussian noise does not reproduce it.
"""


# Stability bands: the old one (marker width, where the unlimited detector is flaky) and the
# size limit's (mean side in pixel steps, camera.MIN_MARKER_SIDE_PX - 1.5 to + 2).
BANDS = {"width 7-13 px": ("width_px", 7.0, 13.0),
         f"side {camera.MIN_MARKER_SIDE_PX - 1.5:g}-{camera.MIN_MARKER_SIDE_PX + 2.0:g} px":
             ("side_px", camera.MIN_MARKER_SIDE_PX - 1.5, camera.MIN_MARKER_SIDE_PX + 2.0)}


def _rate(rows) -> float:
    """The share of rows on which the two modes' decisions agree."""
    return sum(r["rendered"] == r["geometric"] for r in rows) / max(len(rows), 1)


# The geometric model as fitted before the size limit (December 2026): markers from 10 px of
# narrowest width, no quiet-zone sample hidden whatever hides it.
OLD_PARAMS = camera.GeometricParams(max_range=7.0, min_width_px=10.0, max_incidence=math.radians(80.0),
                                    min_contrast=0.07, image_margin_px=2.0, max_border_hidden=0.0,
                                    min_quiet_shade=np.inf, min_outline_px=0.0)


def first_identification(rows, decided) -> list[float]:
    """Per tag, the true distance (m) at its first detection along the tour (frame order, either camera)."""
    first: dict[int, tuple] = {}
    for r, d in zip(rows, decided):
        if d and r["tour"] and r["j"] is not None:
            key = (r["frame"], r["camera"])
            if r["id"] not in first or key < first[r["id"]][0]:
                first[r["id"]] = (key, float(r["obs"].distance[r["j"]]))
    return [v for _, v in first.values()]


def size_limit_section(frames, rows, geo, step) -> list[str]:
    """Detections, identification distances, range and pose quality with and without the size limit."""
    n = len(rows)
    in_set = np.array([r["in_set"] for r in rows])
    unlimited = np.array([r["unlimited"] for r in rows])
    limited = np.array([r["rendered"] for r in rows])
    geo_old = predict_rows(geo, n, OLD_PARAMS)
    geo_new = np.array([r["geometric"] for r in rows])
    L = ["## The size limit: before and after\n",
         f"Before: the same rendered images decoded with OpenCV's default perimeter filter (minMarkerPerimeterRate "
         f"{cv2_default_perimeter_rate():g}: outlines of {int(cv2_default_perimeter_rate() * camera.IMAGE_WIDTH)} px, "
         "markers of about 6 px) and threshold constant (7), and the geometric model of before (OLD_PARAMS: narrowest width >= 10 px, no quiet "
         f"zone hidden; decisions without noise).  After: the size limit ({camera.MIN_MARKER_SIDE_PX} px) and the "
         "model in the run.  Distances are true ones (tag centre to camera); first identification is along the "
         f"tour ({len({r['frame'] for r in rows if r['tour']})} frames with a tag in front: the first part of the frame "
         "list, a drive through the cell), per tag, either camera.\n"]
    L.append("| | rendered before | rendered after | geometric before | geometric after |")
    L.append("| --- | ---: | ---: | ---: | ---: |")
    a_before = agreement(np.ones(n, bool), in_set, unlimited, geo_old)[0]
    a_after = agreement(np.ones(n, bool), in_set, limited, geo_new)[0]
    L.append(f"| agreement (old set), rendered vs geometric | {100 * a_before:.1f} % | {100 * a_after:.1f} % | | |")
    L.append(f"| detections (tag, camera, frame) | {unlimited.sum()} | {limited.sum()} | {geo_old.sum()} | {geo_new.sum()} |")
    ids = [first_identification(rows, d) for d in (unlimited, limited, geo_old, geo_new)]
    L.append("| tags identified on the tour | " + " | ".join(str(len(v)) for v in ids) + " |")
    L.append("| distance to identification, mean m | " + " | ".join(f"{np.mean(v):.2f}" if v else "-" for v in ids) + " |")
    L.append("| distance to identification, min / max m | "
             + " | ".join(f"{min(v):.2f} / {max(v):.2f}" if v else "-" for v in ids) + " |")
    for side in sorted({r["side"] for r in rows if r["side"] > 0}):
        cells = []
        for d in (unlimited, limited, geo_old, geo_new):
            dist = [float(r["obs"].distance[r["j"]]) for r, x in zip(rows, d) if x and r["side"] == side and r["j"] is not None]
            cells.append(f"{percentile(dist, 95):.2f} / {percentile(dist, 99):.2f}" if dist else "-")
        L.append(f"| detection distance p95 / p99 m, {side:.2f} m tags | " + " | ".join(cells) + " |")
    for label, key in (("before", "det_u"), ("after", "det_r")):
        es = [e for e in (errors(r[key], r) for r in rows) if e is not None]
        far = [e for e, r in zip(es, [r for r in rows if errors(r[key], r) is not None]) if r["obs"].distance[r["j"]] >= 2.0]
        flips = sum(e[1] > math.radians(30.0) for e in es)
        wrong = sum(r[key] is not None and (r["j"] is None or errors(r[key], r)[0] > 0.5) for r in rows)
        L.append(f"\n- rendered poses {label}: {len(es)}, {100.0 * flips / max(len(es), 1):.1f} % IPPE mirror solutions "
                 f"(rotation error > 30 deg); beyond 2 m ({len(far)}): rotation error p90 "
                 f"{math.degrees(percentile([e[1] for e in far], 90)):.1f} deg, position error p90 "
                 f"{percentile([e[0] for e in far], 90):.3f} m; wrong ids (no such tag in front, or 0.5 m off): {wrong}")
    L.append("")
    return L


def cv2_default_perimeter_rate() -> float:
    import cv2
    return float(cv2.aruco.DetectorParameters().minMarkerPerimeterRate)


def band_stability(frames, rows, band_name: str, n_cases: int = 150, seed: int = 0):
    """How repeatable the rendered decision is in a size band (lit, unoccluded, inside the image).

    Each sampled case is rendered again with the robot moved 3 mm along x and
    y (both ways) and turned +-0.1 deg, and decoded by the detector now and as
    it was before (``legacy``).  Returns (band size, sampled, {detector: (cases whose decision
    never changed, the agreement of the best possible deterministic predictor
    with the 7 renders)}).
    """
    field_, lo, hi = BANDS[band_name]
    band = [r for r in rows if r["in_set"] and r["j"] is not None and lo <= getattr(r["obs"], field_)[r["j"]] < hi
            and not r["obs"].marker_hidden[r["j"]] and r["obs"].border_hidden[r["j"]] == 0
            and r["obs"].light_cos[r["j"]] * r["obs"].see_through[r["j"]] >= 0.1 and r["obs"].margin_px[r["j"]] >= 3]
    if not band:
        return 0, 0, {}
    rng = np.random.default_rng(seed)
    pick = [band[i] for i in sorted(rng.choice(len(band), size=min(n_cases, len(band)), replace=False))]
    scenario = load_scenario(str(ROOT / "scenarios" / "one_cell.yaml"))
    diagram, plant, scene_graph, handles, rendered, _, sizes = build(scenario)
    context = diagram.CreateDefaultContext()
    plant_ctx = plant.GetMyMutableContextFromRoot(context)
    aruco = rendered["tag_detections"].get_system()
    detectors = {"now": aruco._detector,
                 "before": camera.make_aruco_detector(aruco._dictionary_name, legacy=True)}
    sensors = [diagram.GetSubsystemByName(f"{handles.name}.{c}") for c in camera.CAMERAS]
    sensor_ctx = [s.GetMyContextFromRoot(context) for s in sensors]
    K = camera.intrinsic_matrix(camera.camera_info())
    moves = [(0, 0, 0), (0.003, 0, 0), (-0.003, 0, 0), (0, 0.003, 0), (0, -0.003, 0),
             (0, 0, math.radians(0.1)), (0, 0, -math.radians(0.1))]
    seen = {name: [] for name in detectors}
    t = 0.0
    for r in pick:
        x, y, yaw = frames[r["frame"]]
        case = {name: [] for name in detectors}
        for dx, dy, dyaw in moves:
            t += 1.0
            context.SetTime(t)
            plant.SetPositions(plant_ctx, handles.base, [x + dx, y + dy, yaw + dyaw])
            image = sensors[r["camera"]].color_image_output_port().Eval(sensor_ctx[r["camera"]]).data
            for name, det in detectors.items():
                case[name].append(r["id"] in {d.id for d in camera.decode_image(image, det, K, sizes)})
        for name in detectors:
            seen[name].append(case[name])
    out = {}
    for name, cases in seen.items():
        rates = np.array([np.mean(c) for c in cases])
        out[name] = (sum(len(set(c)) == 1 for c in cases), float(np.mean(np.maximum(rates, 1 - rates))))
    return len(band), len(pick), out


def report(step, frames, rows, geo, t_render, t_geo, scene_tags, fitted, stability=None, noise=None) -> str:
    params = camera.GeometricParams()
    S = [r for r in rows if r["in_set"] or r["rendered"] or r["geometric"]]
    n = len(S)
    agree = sum(r["rendered"] == r["geometric"] for r in S)
    both = sum(r["rendered"] and r["geometric"] for r in S)
    only_r = sum(r["rendered"] and not r["geometric"] for r in S)
    only_g = sum(r["geometric"] and not r["rendered"] for r in S)
    L = []
    L.append("# Camera calibration: geometric vs rendered ARUCO\n")
    L.append(f"- date: {dt.datetime.now(dt.timezone.utc).isoformat(timespec='seconds')}")
    L.append(f"- machine: {os.cpu_count()} cores (shared with other jobs), {platform.processor() or platform.machine()}, "
             f"{platform.platform()}")
    from importlib.metadata import version
    L.append(f"- python {platform.python_version()}, drake {version('drake')}, opencv {version('opencv-python-headless')}")
    L.append(f"- command: `PYTHONPATH=. python benchmarks/camera_calibration.py --step {step}`")
    L.append(f"- scene: scenarios/one_cell.yaml plus 8 calibration boards, robot troca_1 placed at {len(frames)} frames: "
             "a tour past the spots, the shelf and the charger, then passes that put each location and charger tag "
             f"in the left or right camera at 0.8-4.8 m and -35/0/+35 deg off its normal; {scene_tags.num_tags} tag quads")
    L.append(f"- camera: {camera.IMAGE_WIDTH}x{camera.IMAGE_HEIGHT}, horizontal fov {math.degrees(camera.HFOV):.0f} deg, "
             f"corner offset {camera.CORNER_OFFSET_PX} px, ArUco {camera.PERSPECTIVE_PX_PER_CELL} px/cell, "
             f"ignored margin {camera.PERSPECTIVE_IGNORED_MARGIN}, size limit {camera.MIN_MARKER_SIDE_PX} px of marker "
             f"side (minMarkerPerimeterRate {camera.min_perimeter_rate():.5f}: outlines of at least "
             f"{camera.MIN_MARKER_CONTOUR_PX} px)")
    L.append(f"- geometric model in the run (systems/camera.py defaults): {_fmt_params(params)}")
    L.append("")
    L.append("## Detect / no-detect agreement per (tag, camera, frame)\n")
    L.append("Comparison set: the tag's centre in the image, in front, facing within "
             f"{math.degrees(CANDIDATE_MAX_INCIDENCE):.0f} deg and its marker at least N px across head-on "
             f"(f * marker side / distance), plus any detection by either mode outside it; N = {CANDIDATE_MIN_PX:.0f} "
             f"(the set used before the size limit) or N = {camera.MIN_MARKER_SIDE_PX} (the rendered detector's own size "
             "limit).  Even frames trained the fit, odd frames are held out; the decisions are those of both detectors "
             "in the run.\n")
    L.append("| comparison set | cases | both detect | rendered only | geometric only | neither | agreement | "
             "even frames | odd frames (held out) |")
    L.append("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for label, key in ((f"head-on >= {CANDIDATE_MIN_PX:.0f} px (old)", "in_set"),
                       (f"head-on >= {camera.MIN_MARKER_SIDE_PX} px (size limit)", "in_limit")):
        T = [r for r in rows if r[key] or r["rendered"] or r["geometric"]]
        b_ = sum(r["rendered"] and r["geometric"] for r in T)
        r_ = sum(r["rendered"] and not r["geometric"] for r in T)
        g_ = sum(r["geometric"] and not r["rendered"] for r in T)
        part = lambda odd: _rate([r for r in T if r["frame"] % 2 == odd])
        L.append(f"| {label} | {len(T)} | {b_} | {r_} | {g_} | {len(T) - b_ - r_ - g_} | {100.0 * _rate(T):.1f} % | "
                 f"{100.0 * part(0):.1f} % | {100.0 * part(1):.1f} % |")
    L.append("")
    L.append("The rest of this file uses the old set.\n")
    L.append("By tag size (full side, m):\n")
    L.append("| tag side | cases | agreement | rendered detects | geometric detects |")
    L.append("| ---: | ---: | ---: | ---: | ---: |")
    for side in sorted({r["side"] for r in S}):
        sub = [r for r in S if r["side"] == side]
        L.append(f"| {side:.2f} | {len(sub)} | {100.0 * sum(r['rendered'] == r['geometric'] for r in sub) / len(sub):.1f} % | "
                 f"{sum(r['rendered'] for r in sub)} | {sum(r['geometric'] for r in sub)} |")
    L.append("")
    for label, field_, lo, hi in (("marker widths (narrowest projected width)", "width_px", 6, 14),
                                  ("mean sides (the size limit's measure)", "side_px", camera.MIN_MARKER_SIDE_PX - 2,
                                   camera.MIN_MARKER_SIDE_PX + 2)):
        inside = [r for r in S if r["j"] is not None and lo <= getattr(r["obs"], field_)[r["j"]] < hi]
        ids_in = {id(r) for r in inside}
        out = [r for r in S if id(r) not in ids_in]
        L.append(f"- {lo:g}-{hi:g} px band of {label}: inside {len(inside)} cases, agreement "
                 f"{100.0 * _rate(inside):.1f} %; outside ('no geometry' included) {len(out)} cases, {100.0 * _rate(out):.1f} %.")
    L.append("")
    if stability:
        L.append("How repeatable the rendered detector is (`band_stability`): sampled lit, unoccluded, in-image cases "
                 "of a band were rendered again with the robot moved 3 mm (x, y, both ways) or turned 0.1 deg, each "
                 "render decoded by the detector now and as it was before the size limit; 'steady' counts cases whose decision never changed, "
                 "'ceiling' is the best agreement any deterministic predictor could reach with those 7 renders.\n")
        L.append("| band | cases in band | sampled | detector | steady | ceiling |")
        L.append("| --- | ---: | ---: | --- | ---: | ---: |")
        for band_name, (nb, ns, per) in stability.items():
            for det_name, (steady, ceiling) in per.items():
                L.append(f"| {band_name} | {nb} | {ns} | {det_name} | {steady} ({100.0 * steady / max(ns, 1):.0f} %) | "
                         f"{100.0 * ceiling:.1f} % |")
        L.append("")
    L.extend(size_limit_section(frames, rows, geo, step))
    L.append("## Fit of the geometric thresholds\n")
    L.append("Coordinate descent over a grid (benchmarks/camera_calibration.py FIT_GRID), maximising agreement on the "
             "even frames; the odd frames are held out.\n")
    fp, (tr, ntr), (te, nte) = fitted
    L.append(f"- fitted: {_fmt_params(fp)}")
    L.append(f"- agreement with the fitted thresholds (old set): train {100 * tr:.1f} % of {ntr}, held-out {100 * te:.1f} % of {nte}")
    pred = predict_rows(geo, len(rows), fp)
    lim = np.array([r["in_limit"] for r in rows])
    rend = np.array([r["rendered"] for r in rows])
    odd = np.array([r["frame"] % 2 == 1 for r in rows])
    (tr2, ntr2), (te2, nte2) = agreement(~odd, lim, rend, pred), agreement(odd, lim, rend, pred)
    L.append(f"- the same on the size-limit set: train {100 * tr2:.1f} % of {ntr2}, held-out {100 * te2:.1f} % of {nte2}")
    L.append(f"- min_outline_px is not fitted: it is the detector's size limit ({camera.MIN_MARKER_CONTOUR_PX} px of "
             f"outline, {camera.MIN_MARKER_SIDE_PX} px of side); the model's outline is 4 (side_px + "
             f"{camera.OUTLINE_GROWTH_PX:g} - 1).  Agreement (all frames; old set / size-limit set) with the limit moved "
             "by a fraction of a pixel of side (4 outline px per px): " + ", ".join(
                 f"{v:+g} px " + " / ".join(
                     f"{100 * agreement(np.ones(len(rows), bool), np.array([r[k] for r in rows]), rend, predict_rows(geo, len(rows), dataclasses.replace(fp, min_outline_px=fp.min_outline_px + 4 * v)))[0]:.1f} %"
                     for k in ("in_set", "in_limit"))
                 for v in (-0.5, -0.25, 0.0, 0.25, 0.5)))
    if noise is not None:
        dpx, lpx, rpx, flip, nn = noise
        L.append(f"- pose noise fitted to the {nn} rendered detections (robust, see fit_noise): depth_px={dpx:.2f}, "
                 f"lateral_px={lpx:.2f}, rot_px={rpx:.2f}; {100 * flip:.1f} % of rendered poses are IPPE's mirror "
                 "solution (rotation error > 30 deg), which the geometric model does not reproduce; "
                 f"defaults in the run: {params.depth_px:g}, {params.lateral_px:g}, {params.rot_px:g}")
    same = all(abs(getattr(fp, f) - getattr(params, f)) < 1e-9 for f in FIT_FIELDS)
    L.append(f"- the defaults in the run {'are' if same else 'are NOT'} the fitted values")
    L.append("")
    L.append("## Where the modes disagree\n")
    L.append("Each case is put in the first category it falls in (model condition failed, else the marker's "
             "mean projected side in pixel steps, the size limit's measure).\n")
    L.append("| category | cases | agreement | rendered only | geometric only |")
    L.append("| --- | ---: | ---: | ---: | ---: |")
    cats = {}
    for r in S:
        cats.setdefault(_category(r, params), []).append(r)
    for cat, sub in sorted(cats.items(), key=lambda kv: -sum(r["rendered"] != r["geometric"] for r in kv[1])):
        L.append(f"| {cat} | {len(sub)} | {100.0 * sum(r['rendered'] == r['geometric'] for r in sub) / len(sub):.1f} % | "
                 f"{sum(r['rendered'] and not r['geometric'] for r in sub)} | "
                 f"{sum(r['geometric'] and not r['rendered'] for r in sub)} |")
    L.append("")
    for title, key, bins in (("incidence (deg)", lambda r: math.degrees(r["obs"].incidence[r["j"]]), (0, 20, 40, 60, 80, 90)),
                             ("distance (m)", lambda r: r["obs"].distance[r["j"]], (0, 1, 2, 3, 4, 5, 7))):
        L.append(f"By {title}:\n")
        L.append("| bin | cases | agreement | rendered detects | geometric detects |")
        L.append("| --- | ---: | ---: | ---: | ---: |")
        for lo, hi in zip(bins, bins[1:]):
            sub = [r for r in S if r["j"] is not None and lo <= key(r) < hi]
            if sub:
                L.append(f"| {lo}-{hi} | {len(sub)} | {100.0 * sum(r['rendered'] == r['geometric'] for r in sub) / len(sub):.1f} % | "
                         f"{sum(r['rendered'] for r in sub)} | {sum(r['geometric'] for r in sub)} |")
        L.append("")
    L.append(NOTES)
    L.append("## Pose error against ground truth, by distance\n")
    L.append("Position error |p - p_true| (m) and rotation error (deg), median / 90th percentile, over each mode's "
             "detections; agreement within the bin.\n")
    L.append("| distance m | cases | agreement | rendered n | rendered pos med / p90 | rendered rot med / p90 | "
             "geometric n | geometric pos med / p90 | geometric rot med / p90 |")
    L.append("| --- | ---: | ---: | ---: | --- | --- | ---: | --- | --- |")
    for lo, hi in BINS:
        sub = [r for r in S if r["j"] is not None and lo <= r["obs"].distance[r["j"]] < hi]
        if not sub:
            continue
        er = [e for e in (errors(r["det_r"], r) for r in sub) if e is not None]
        eg = [e for e in (errors(r["det_g"], r) for r in sub) if e is not None]
        fmt = lambda es, j, scale: (f"{scale * percentile([e[j] for e in es], 50):.3f} / "
                                    f"{scale * percentile([e[j] for e in es], 90):.3f}") if es else "-"
        L.append(f"| {lo:.0f}-{hi:.0f} | {len(sub)} | {100.0 * sum(r['rendered'] == r['geometric'] for r in sub) / len(sub):.1f} % | "
                 f"{len(er)} | {fmt(er, 0, 1)} | {fmt(er, 1, 180 / math.pi)} | "
                 f"{len(eg)} | {fmt(eg, 0, 1)} | {fmt(eg, 1, 180 / math.pi)} |")
    L.append("")
    L.append("## Cost per frame (both cameras of one robot, inside this benchmark)\n")
    L.append("See benchmarks/results/camera_calibration.md 'Rendered cost' (benchmarks/camera_cost.py) for the per-camera breakdown.\n")
    L.append("| mode | median ms | p90 ms |")
    L.append("| --- | ---: | ---: |")
    L.append(f"| rendered: render 2 x {camera.IMAGE_WIDTH}x{camera.IMAGE_HEIGHT} + detect + solvePnP | "
             f"{1e3 * percentile(t_render, 50):.1f} | {1e3 * percentile(t_render, 90):.1f} |")
    L.append(f"| geometric (whole update, 1 robot) | {1e3 * percentile(t_geo, 50):.2f} | {1e3 * percentile(t_geo, 90):.2f} |")
    L.append("")
    dis = [r for r in S if r["rendered"] != r["geometric"]]
    if dis:
        L.append("## Disagreements (first 30)\n")
        L.append("| frame | camera | tag | side m | distance m | width px | incidence deg | contrast | margin px | "
                 "border hidden | category | rendered | geometric |")
        L.append("| ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- | --- |")
        for r in dis[:30]:
            o, j = r["obs"], r["j"]
            vals = ("nan",) * 6 if j is None else (f"{o.distance[j]:.2f}", f"{o.width_px[j]:.1f}",
                                                   f"{math.degrees(o.incidence[j]):.0f}", f"{o.light_cos[j] * o.see_through[j]:.2f}",
                                                   f"{o.margin_px[j]:.0f}", f"{o.border_hidden[j]:.2f}")
            L.append(f"| {r['frame']} | {camera.CAMERAS[r['camera']]} | {r['id']} | {r['side']:.2f} | " + " | ".join(vals)
                     + f" | {_category(r, params)} | {'yes' if r['rendered'] else 'no'} | {'yes' if r['geometric'] else 'no'} |")
        if len(dis) > 30:
            L.append(f"\n({len(dis) - 30} more)")
    return "\n".join(L) + "\n"


def _fmt_params(p) -> str:
    return (f"min_outline_px={p.min_outline_px:g}, min_width_px={p.min_width_px:g}, min_contrast={p.min_contrast:g}, "
            f"max_incidence={math.degrees(p.max_incidence):.0f} deg, image_margin_px={p.image_margin_px:g}, "
            f"max_border_hidden={p.max_border_hidden:g}, min_quiet_shade={p.min_quiet_shade:g}, "
            f"max_range={p.max_range:g} m, noise depth_px={p.depth_px:g}, "
            f"lateral_px={p.lateral_px:g}, rot_px={p.rot_px:g}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--step", type=float, default=0.25, help="metres between frames along the tour")
    parser.add_argument("--no-write", action="store_true", help="print only")
    parser.add_argument("--limit", type=int, help="about this many frames, evenly spaced (a quick check)")
    parser.add_argument("--no-stability", action="store_true", help="skip the band re-render check")
    parser.add_argument("--dump", help="pickle the per-frame records here (for analysis)")
    args = parser.parse_args(argv)
    frames, records, t_render, t_geo, scene_tags, sizes, K = run(args.step, args.limit)
    if args.dump:
        import pickle
        with open(args.dump, "wb") as f:
            pickle.dump(dict(frames=frames, records=records, t_render=t_render, t_geo=t_geo, sizes=sizes, K=K), f)
    rows, geo = case_table(records, K, sizes)
    fitted = fit(rows, geo, camera.GeometricParams())
    stability = None if args.no_stability else {b: band_stability(frames, rows, b) for b in BANDS}
    text = report(args.step, frames, rows, geo, t_render, t_geo, scene_tags, fitted, stability, fit_noise(rows, K))
    print(text)
    if not args.no_write:
        out = ROOT / "benchmarks" / "results" / "camera_calibration.md"
        out.parent.mkdir(parents=True, exist_ok=True)
        cost = ""
        if out.exists() and "\n## Rendered cost" in out.read_text():
            cost = out.read_text()[out.read_text().index("\n## Rendered cost"):]
        out.write_text(text + cost)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
