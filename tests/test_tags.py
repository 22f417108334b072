"""AR tags: the texture decodes, the mesh renders in Drake and decodes again."""

import math
import os

import cv2
import numpy as np
import pytest
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    GeometryInstance,
    IllustrationProperties,
    MakeRenderEngineVtk,
    Mesh,
    PerceptionProperties,
    RenderCameraCore,
    RenderEngineVtkParams,
    SceneGraph,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.sensors import CameraInfo

from troca_drake.systems import tags


def _detect(gray, dictionary_name):
    detector = cv2.aruco.ArucoDetector(tags.aruco_dictionary(dictionary_name))
    corners, ids, _ = detector.detectMarkers(gray)
    return corners, ([] if ids is None else ids.ravel().tolist())


def test_dictionary_for_picks_smallest_dictionary():
    assert tags.dictionary_for(0) == (cv2.aruco.DICT_4X4_50, "DICT_4X4_50")
    assert tags.dictionary_for(49)[1] == "DICT_4X4_50"
    assert tags.dictionary_for(50)[1] == "DICT_4X4_100"
    assert tags.dictionary_for(249) == (cv2.aruco.DICT_4X4_250, "DICT_4X4_250")
    assert tags.dictionary_for(999)[1] == "DICT_4X4_1000"
    with pytest.raises(ValueError, match="DICT_4X4_1000"):
        tags.dictionary_for(1000)


def test_bad_ids_and_names_are_refused():
    with pytest.raises(ValueError, match="outside DICT_4X4_50"):
        tags.tag_png(50, "DICT_4X4_50")
    with pytest.raises(ValueError, match="unknown ArUco dictionary"):
        tags.tag_png(1, "DICT_5X5_50")
    with pytest.raises(ValueError, match="multiple of 8"):
        tags.tag_png(1, "DICT_4X4_50", pixels=201)


@pytest.mark.parametrize("tag_id,name", [(0, "DICT_4X4_50"), (7, "DICT_4X4_50"),
                                         (231, "DICT_4X4_250"), (999, "DICT_4X4_1000")])
def test_png_decodes_to_its_id(tag_id, name):
    png = tags.tag_png(tag_id, name)
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert png == tags.tag_png(tag_id, name)  # deterministic
    gray = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert gray.shape == (200, 200)
    # The quiet border: one cell (25 px) of white all round.
    cell = 200 // tags.TAG_CELLS
    ring = np.ones_like(gray, bool)
    ring[cell:-cell, cell:-cell] = False
    assert (gray[ring] == 255).all()
    _, ids = _detect(gray, name)
    assert ids == [tag_id]


def test_marker_side_excludes_the_quiet_border():
    assert tags.tag_marker_side(0.2) == pytest.approx(0.15)


def test_default_cache_dir_follows_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("TROCA_CACHE", str(tmp_path))
    assert tags.default_cache_dir() == str(tmp_path)
    monkeypatch.delenv("TROCA_CACHE")
    assert tags.default_cache_dir().endswith(os.path.join(".cache", "troca_drake", "tags"))


def test_mesh_files_written_once(tmp_path):
    obj = tags.tag_mesh(7, "DICT_4X4_50", 0.2, tmp_path)
    folder = tmp_path / "DICT_4X4_50" / "7"
    assert obj == str(folder / tags.tag_mesh_filename(0.2))
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        ["tag.png", "tag.mtl", tags.tag_mesh_filename(0.2)])
    assert "map_Kd tag.png" in (folder / "tag.mtl").read_text()
    text = open(obj).read()
    assert "mtllib tag.mtl" in text and "vn 0 0 1" in text and text.count("\nvt ") == 4
    stamps = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    assert tags.tag_mesh(7, "DICT_4X4_50", 0.2, tmp_path) == obj
    assert {p.name: p.stat().st_mtime_ns for p in folder.iterdir()} == stamps
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    # A second size gets its own OBJ beside the shared texture.
    other = tags.tag_mesh(7, "DICT_4X4_50", 0.1, tmp_path)
    assert other != obj and "v 0.05 0.05 0" in open(other).read()


def test_mesh_renders_in_drake_and_decodes(tmp_path):
    side = 0.2
    obj = tags.tag_mesh(7, "DICT_4X4_50", side, tmp_path)
    scene_graph = SceneGraph()
    scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    source = scene_graph.RegisterSource("tags")
    instance = GeometryInstance(RigidTransform(), Mesh(obj), "tag_7")
    instance.set_illustration_properties(IllustrationProperties())
    instance.set_perception_properties(PerceptionProperties())
    scene_graph.RegisterAnchoredGeometry(source, instance)
    context = scene_graph.CreateDefaultContext()
    query = scene_graph.get_query_output_port().Eval(context)

    info = CameraInfo(640, 480, math.pi / 4)
    camera = ColorRenderCamera(
        RenderCameraCore("vtk", info, ClippingRange(0.1, 10.0), RigidTransform()),
        False)
    # Camera 1.5 m above the tag looking down (-z); image up is world +y.
    X_WC = RigidTransform(RollPitchYaw(math.pi, 0, 0), [0.0, 0.0, 1.5])
    image = query.RenderColorImage(camera, scene_graph.world_frame_id(), X_WC)
    rgb = np.array(image.data, copy=False)[:, :, :3]
    corners, ids = _detect(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), "DICT_4X4_50")
    assert ids == [7]

    # Upright and not mirrored: ArUco's first corner is the marker's top-left,
    # and the marker spans the expected number of pixels at 1.5 m.
    c = corners[0].reshape(4, 2)
    assert c[0, 0] < c[1, 0] and c[0, 1] < c[3, 1]
    focal = info.focal_x()
    expected_px = tags.tag_marker_side(side) * focal / 1.5
    assert np.linalg.norm(c[1] - c[0]) == pytest.approx(expected_px, rel=0.05)
    centre = c.mean(axis=0)
    assert np.allclose(centre, [info.center_x(), info.center_y()], atol=2.0)
