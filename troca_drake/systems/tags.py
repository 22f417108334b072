"""AR tags: ArUco marker textures and the flat meshes that carry them.

Every important object in the factory has a unique numeric AR-tag id (paper
4.1.2: packages, spots, shelf slots, chargers and robots are recognised by the
ARUCO node).  This module draws the tags with ``cv2.aruco`` and writes each one
as a textured square OBJ that Drake's RenderEngineVtk renders, so a camera
image of the factory can be decoded by the real ArUco detector, and that
Meshcat shows in the replay.

A tag image is ``TAG_CELLS`` cells across: the ``MARKER_CELLS``-cell ArUco
marker (its black border plus the 4x4 data bits) inside a white quiet border of
``QUIET_CELLS`` cells on every side.  ``side_m`` in this module always means
the full square, white border included; ``tag_marker_side`` gives the black
marker's side, which is what ``solvePnP`` needs.
"""

from __future__ import annotations

import re
import os
from pathlib import Path

import cv2
import numpy as np

# The 4x4 ArUco dictionaries, smallest first: (name, cv2 constant, ids held).
_DICTIONARIES = (
    ("DICT_4X4_50", cv2.aruco.DICT_4X4_50, 50),
    ("DICT_4X4_100", cv2.aruco.DICT_4X4_100, 100),
    ("DICT_4X4_250", cv2.aruco.DICT_4X4_250, 250),
    ("DICT_4X4_1000", cv2.aruco.DICT_4X4_1000, 1000),
)
_BY_NAME = {name: (const, size) for name, const, size in _DICTIONARIES}

MARKER_BITS = 4                      # data bits along a side (4x4 dictionaries)
MARKER_CELLS = MARKER_BITS + 2       # plus the one-cell black border each side
QUIET_CELLS = 1                      # white quiet border each side, in cells
TAG_CELLS = MARKER_CELLS + 2 * QUIET_CELLS
DEFAULT_PIXELS = 200                 # tag texture side, px (25 px a cell)

CACHE_ENV = "TROCA_CACHE"            # environment variable overriding the cache


def dictionary_for(max_id: int) -> tuple[int, str]:
    """The smallest 4x4 ArUco dictionary holding ids 0..max_id.

    Returns ``(cv2 dictionary constant, name)``, e.g.
    ``(cv2.aruco.DICT_4X4_50, "DICT_4X4_50")``.
    """
    if max_id < 0:
        raise ValueError(f"AR-tag ids are non-negative; got max_id={max_id}")
    for name, const, size in _DICTIONARIES:
        if max_id < size:
            return const, name
    raise ValueError(
        f"AR-tag id {max_id} does not fit a 4x4 ArUco dictionary: "
        "the largest, DICT_4X4_1000, holds ids 0..999")


def aruco_dictionary(dictionary_name: str) -> cv2.aruco.Dictionary:
    """The cv2 ArUco dictionary object for a name given by ``dictionary_for``."""
    return cv2.aruco.getPredefinedDictionary(_constant(dictionary_name))


def _constant(dictionary_name: str) -> int:
    try:
        return _BY_NAME[dictionary_name][0]
    except KeyError:
        raise ValueError(
            f"unknown ArUco dictionary {dictionary_name!r}; expected one of "
            f"{sorted(_BY_NAME)}") from None


def _check_id(tag_id: int, dictionary_name: str) -> None:
    _constant(dictionary_name)  # a clear error for an unknown name
    size = _BY_NAME[dictionary_name][1]
    if not 0 <= tag_id < size:
        raise ValueError(
            f"AR-tag id {tag_id} is outside {dictionary_name} (ids 0..{size - 1})")


def tag_marker_side(side_m: float) -> float:
    """The side of the black ArUco marker inside a tag of full side ``side_m``, m."""
    return side_m * MARKER_CELLS / TAG_CELLS


def tag_image(tag_id: int, dictionary_name: str,
              pixels: int = DEFAULT_PIXELS) -> np.ndarray:
    """The tag as a ``pixels`` x ``pixels`` uint8 grey image, quiet border included.

    ``pixels`` must be a multiple of ``TAG_CELLS`` (8) so that every cell is a
    whole number of pixels and the image is crisp.
    """
    _check_id(tag_id, dictionary_name)
    if pixels <= 0 or pixels % TAG_CELLS:
        raise ValueError(
            f"tag pixels must be a positive multiple of {TAG_CELLS}; got {pixels}")
    cell = pixels // TAG_CELLS
    marker = cv2.aruco.generateImageMarker(
        aruco_dictionary(dictionary_name), tag_id, MARKER_CELLS * cell, borderBits=1)
    pad = QUIET_CELLS * cell
    return cv2.copyMakeBorder(marker, pad, pad, pad, pad,
                              cv2.BORDER_CONSTANT, value=255)


def tag_png(tag_id: int, dictionary_name: str, pixels: int = DEFAULT_PIXELS) -> bytes:
    """The tag image (see ``tag_image``) encoded as PNG bytes; deterministic."""
    ok, buf = cv2.imencode(".png", tag_image(tag_id, dictionary_name, pixels),
                           [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise RuntimeError(f"cv2 failed to encode AR tag {tag_id} as PNG")
    return buf.tobytes()


def default_cache_dir() -> str:
    """Where tag meshes are cached: ``$TROCA_CACHE`` or ``~/.cache/troca_drake/tags``."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return env
    return str(Path.home() / ".cache" / "troca_drake" / "tags")


def _obj_text(side_m: float) -> str:
    """A square of ``side_m`` in the x-y plane, centred, facing +z, textured.

    The texture's lower-left corner (OBJ v=0 is the image's bottom row) sits at
    (-s/2, -s/2), so seen from +z with +y up the tag reads as printed.
    """
    h = side_m / 2
    return "\n".join([
        "# AR tag: textured square facing +z (troca_drake.systems.tags)",
        "mtllib tag.mtl",
        f"v {-h:.9g} {-h:.9g} 0",
        f"v {h:.9g} {-h:.9g} 0",
        f"v {h:.9g} {h:.9g} 0",
        f"v {-h:.9g} {h:.9g} 0",
        "vt 0 0",
        "vt 1 0",
        "vt 1 1",
        "vt 0 1",
        "vn 0 0 1",
        "usemtl tag",
        "f 1/1/1 2/2/1 3/3/1",
        "f 1/1/1 3/3/1 4/4/1",
        "",
    ])


_MTL_TEXT = "\n".join([
    "# AR tag material (troca_drake.systems.tags)",
    "newmtl tag",
    "Ka 1 1 1",
    "Kd 1 1 1",
    "Ks 0 0 0",
    "Ns 1",
    "illum 1",
    "map_Kd tag.png",
    "",
])


def _write_if_changed(path: Path, content: bytes) -> None:
    """Write ``content`` to ``path`` unless it already holds exactly that.

    The write goes through a temporary file and an atomic rename, so parallel
    runs sharing a cache never see a half-written file.
    """
    if path.exists() and path.read_bytes() == content:
        return
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(content)
    os.replace(tmp, path)


def tag_mesh_filename(side_m: float) -> str:
    """The OBJ file name for a tag of full side ``side_m`` (one OBJ per size)."""
    return f"tag_{side_m * 1000:.3f}mm.obj"


def tag_mesh(tag_id: int, dictionary_name: str, side_m: float,
             cache_dir: str | os.PathLike | None = None,
             pixels: int = DEFAULT_PIXELS) -> str:
    """Write (once) the textured OBJ of a tag and return the OBJ's path.

    Files go to ``cache_dir/<dictionary_name>/<tag_id>/``: ``tag.png``,
    ``tag.mtl`` (``map_Kd tag.png``) and ``tag_<side>mm.obj``, a square of full
    side ``side_m`` (white border included) in the x-y plane, centred on the
    origin and facing +z.  Existing identical files are left untouched.  Give
    the Drake ``Mesh`` no material properties of its own: the MTL is the
    material.
    """
    if not side_m > 0:
        raise ValueError(f"tag side must be positive; got {side_m}")
    png = tag_png(tag_id, dictionary_name, pixels)
    folder = Path(cache_dir if cache_dir is not None else default_cache_dir())
    folder = folder / dictionary_name / str(tag_id)
    folder.mkdir(parents=True, exist_ok=True)
    _write_if_changed(folder / "tag.png", png)
    _write_if_changed(folder / "tag.mtl", _MTL_TEXT.encode())
    obj = folder / tag_mesh_filename(side_m)
    _write_if_changed(obj, _obj_text(side_m).encode())
    return str(obj)


# Every tag quad in the scene is named "<owner>/tag<ID>[/<side>]", so a sensor
# model can find each tag and its id from the SceneGraph inspector alone.
_TAG_NAME = re.compile(r"(?:^|/)tag(\d+)(?:/|$)")


def tag_geometry_name(owner: str, tag_id: int, side: str = "") -> str:
    """The geometry name of tag `tag_id` mounted on `owner` (one face `side`)."""
    return f"{owner}/tag{int(tag_id)}" + (f"/{side}" if side else "")


def tag_id_of_geometry(name: str) -> int | None:
    """The tag id in a geometry name made by tag_geometry_name (any scope prefix), else None."""
    match = _TAG_NAME.search(name)
    return int(match.group(1)) if match else None
