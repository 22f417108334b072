"""Where a rendered camera frame's time goes (issue 3, camera cost target <= 15 ms a frame).

One robot of scenarios/one_cell.yaml with the rendered cameras, placed at the
calibration tour's frames (benchmarks/camera_calibration.py).  For each frame
and camera it times, separately:

- render: ``RgbdSensor.color_image_output_port().Eval`` (RenderEngineVtk, colour only;
  no depth or label image is ever evaluated);
- image: ``ImageRgba8U.data`` (a numpy view, no copy);
- grey: ``camera.to_gray`` (one RGBA -> grey conversion);
- detect: ``ArucoDetector.detectMarkers`` with systems/camera.py's parameters;
- pose: ``decode_image``'s duplicate pick and solvePnP(IPPE_SQUARE) for every marker found.

Wall time and process CPU time (llvmpipe renders on worker threads, so CPU can
exceed wall) are reported, median and 90th percentile, and the whole
``ArucoDetector`` update (both cameras) as the simulator runs it.  It also
checks determinism: the same frame rendered and decoded twice gives
bit-identical images and detections.

    PYTHONPATH=. python benchmarks/camera_cost.py [--frames 300] [--compare COMMIT] [--no-write]
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import camera_calibration as cc  # noqa: E402
from troca_drake.scenario import load_scenario  # noqa: E402
from troca_drake.systems import camera  # noqa: E402


def old_camera_module(commit: str):
    """systems/camera.py as it was at ``commit`` (git show), loaded as a module for a side-by-side timing."""
    import importlib.util
    import subprocess
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:troca_drake/systems/camera.py"],
                         capture_output=True, text=True, check=True).stdout
    module = importlib.util.module_from_spec(importlib.util.spec_from_loader(f"camera_{commit}", loader=None))
    sys.modules[module.__name__] = module
    exec(compile(src, f"camera.py@{commit}", "exec"), module.__dict__)
    return module


def measure(n_frames: int, compare: str | None = None):
    scenario = load_scenario(str(ROOT / "scenarios" / "one_cell.yaml"))
    diagram, plant, scene_graph, handles, rendered, geometric, sizes = cc.build(scenario)
    context = diagram.CreateDefaultContext()
    plant_ctx = plant.GetMyMutableContextFromRoot(context)
    sg_ctx = scene_graph.GetMyContextFromRoot(context)
    aruco = rendered["tag_detections"].get_system()
    aruco_ctx = aruco.GetMyMutableContextFromRoot(context)
    sensors = [diagram.GetSubsystemByName(f"{handles.name}.{c}") for c in camera.CAMERAS]
    sensor_ctx = [s.GetMyContextFromRoot(context) for s in sensors]
    query = scene_graph.get_query_output_port().Eval(sg_ctx)
    frames = cc.tour_frames(0.25) + cc.target_frames(scenario, cc.static_tag_targets(camera.SceneTags(query, sizes), query),
                                                     np.arange(0.8, 4.81, 0.4))
    frames = frames[::max(1, len(frames) // n_frames)]
    detector = aruco._detector
    K = camera.intrinsic_matrix(camera.camera_info())
    parts = {k: [] for k in ("render", "image", "grey", "detect", "pose", "total")}
    old = old_camera_module(compare) if compare else None
    old_detector = old.make_aruco_detector(aruco._dictionary_name) if old else None
    decode_old, decode_new = [], []
    cpu = {k: [] for k in ("render", "total")}
    update = []
    for k, (x, y, yaw) in enumerate(frames):
        plant.SetPositions(plant_ctx, handles.base, [x, y, yaw])
        for c in range(2):
            context.SetTime(2 * k + c)   # a new time invalidates the cached image
            c0, t0 = time.process_time(), time.perf_counter()
            image = sensors[c].color_image_output_port().Eval(sensor_ctx[c])
            c1, t1 = time.process_time(), time.perf_counter()
            data = image.data
            t2 = time.perf_counter()
            grey = camera.to_gray(data)
            t3 = time.perf_counter()
            detector.detectMarkers(grey)
            t4 = time.perf_counter()
            camera.decode_image(grey, detector, K, sizes)   # detect again + pose; pose = this - detect
            t5 = time.perf_counter()
            c5 = time.process_time()
            if old is not None:   # the previous code's grey + detect + pose on the same image, interleaved
                u0 = time.perf_counter()
                old.decode_image(data, old_detector, K, sizes)
                u1 = time.perf_counter()
                camera.decode_image(data, detector, K, sizes)
                u2 = time.perf_counter()
                if k > 0:
                    decode_old.append(u1 - u0)
                    decode_new.append(u2 - u1)
            if k == 0:
                continue   # the first render warms VTK up
            parts["render"].append(t1 - t0)
            parts["image"].append(t2 - t1)
            parts["grey"].append(t3 - t2)
            parts["detect"].append(t4 - t3)
            parts["pose"].append(max(0.0, (t5 - t4) - (t4 - t3)))
            parts["total"].append((t1 - t0) + (t2 - t1) + (t3 - t2) + (t5 - t4))
            cpu["render"].append(c1 - c0)
            cpu["total"].append(c5 - c0 - (t4 - t3))
        context.SetTime(2 * k + 1.5)
        t0 = time.perf_counter()
        aruco.ExecuteForcedEvents(aruco_ctx)
        if k > 0:
            update.append(time.perf_counter() - t0)
    # Determinism: render and decode one frame twice.
    x, y, yaw = frames[len(frames) // 2]
    plant.SetPositions(plant_ctx, handles.base, [x, y, yaw])
    outs = []
    for t in (1e6, 1e6 + 1):
        context.SetTime(t)
        img = sensors[0].color_image_output_port().Eval(sensor_ctx[0]).data.copy()
        outs.append((img, camera.decode_image(img, detector, K, sizes)))
    identical = bool(np.array_equal(outs[0][0], outs[1][0]) and outs[0][1] == outs[1][1])
    return len(frames), parts, cpu, update, identical, (compare, decode_old, decode_new)


def render_floor(n_frames: int) -> list[float]:
    """Wall s per render of the same camera (systems/camera.py's sensor and RenderEngineVtk)
    looking at a scene of one box: the renderer's cost per frame that no scene can go below."""
    from pydrake.geometry import Box, GeometryInstance, \
        PerceptionProperties, Rgba, SceneGraph
    from pydrake.math import RigidTransform, RollPitchYaw
    from pydrake.systems.framework import DiagramBuilder
    builder = DiagramBuilder()
    scene_graph = builder.AddSystem(SceneGraph())
    camera.ensure_renderer(scene_graph)
    source = scene_graph.RegisterSource("floor")
    box = GeometryInstance(RigidTransform([2.0, 0.0, 0.0]), Box(0.5, 0.5, 0.5), "box")
    props = PerceptionProperties()
    props.AddProperty("phong", "diffuse", Rgba(0.5, 0.5, 0.5, 1.0))
    box.set_perception_properties(props)
    scene_graph.RegisterAnchoredGeometry(source, box)
    # Camera z (optical axis) along world x, at the box's height.
    sensor = builder.AddSystem(camera.make_sensor(scene_graph.world_frame_id(),
                                                  RigidTransform(RollPitchYaw(-np.pi / 2, 0, -np.pi / 2), [0, 0, 0])))
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    sensor_ctx = sensor.GetMyContextFromRoot(context)
    out = []
    for k in range(n_frames + 1):
        context.SetTime(k)
        t0 = time.perf_counter()
        sensor.color_image_output_port().Eval(sensor_ctx)
        if k > 0:     # the first render warms VTK up
            out.append(time.perf_counter() - t0)
    return out


def report(n, parts, cpu, update, identical, threads: str, comparison=None, floor=None) -> str:
    pct = lambda v, q: 1e3 * float(np.percentile(v, q))
    L = ["## Rendered cost per camera frame (benchmarks/camera_cost.py)\n"]
    L.append(f"- date: {dt.datetime.now(dt.timezone.utc).isoformat(timespec='seconds')}")
    L.append(f"- machine: {os.cpu_count()} cores shared with other jobs, {platform.platform()}; "
             f"LP_NUM_THREADS={threads}")
    L.append(f"- command: `PYTHONPATH=. python benchmarks/camera_cost.py --frames {n}"
             + (f" --compare {comparison[0]}" if comparison and comparison[0] else "") + "` "
             f"({n} calibration frames, 2 cameras each, 640x480)")
    L.append("")
    L.append("| part | wall median ms | wall p90 ms |")
    L.append("| --- | ---: | ---: |")
    for k, label in (("render", "render (VTK colour image)"), ("image", "image view (.data)"),
                     ("grey", "RGBA -> grey"), ("detect", "ArUco detectMarkers"),
                     ("pose", "duplicates + solvePnP"), ("total", "render + detect total")):
        L.append(f"| {label} | {pct(parts[k], 50):.2f} | {pct(parts[k], 90):.2f} |")
    L.append(f"| CPU time, render (all threads) | {pct(cpu['render'], 50):.2f} | {pct(cpu['render'], 90):.2f} |")
    L.append(f"| ArucoDetector update, both cameras (wall) | {pct(update, 50):.2f} | {pct(update, 90):.2f} |")
    if floor:
        L.append(f"| render floor: the same camera and renderer, a scene of one box ({len(floor)} frames) "
                 f"| {pct(floor, 50):.2f} | {pct(floor, 90):.2f} |")
    L.append("")
    if comparison and comparison[0]:
        commit, a, b = comparison
        L.append(f"| grey + detect + pose, code of {commit} (same images, interleaved) | {pct(a, 50):.2f} | {pct(a, 90):.2f} |")
        L.append(f"| grey + detect + pose, this code | {pct(b, 50):.2f} | {pct(b, 90):.2f} |")
        L.append("")
    L.append(f"- same frame rendered and decoded twice: {'bit-identical' if identical else 'DIFFERENT'}")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--compare", help="also time this commit's systems/camera.py decoding (e.g. 558e531)")
    args = parser.parse_args(argv)
    n, parts, cpu, update, identical, comparison = measure(args.frames, args.compare)
    floor = render_floor(min(args.frames, 200))
    text = report(n, parts, cpu, update, identical, os.environ.get("LP_NUM_THREADS", "unset (Mesa default)"),
                  comparison, floor)
    print(text)
    if not args.no_write:
        out = ROOT / "benchmarks" / "results" / "camera_calibration.md"
        head = out.read_text() if out.exists() else ""
        if "\n## Rendered cost" in head:
            head = head[:head.index("\n## Rendered cost")]
        out.write_text(head.rstrip("\n") + "\n\n" + text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
