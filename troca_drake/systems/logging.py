"""The run's ``log.mcap``: a LeafSystem that writes its inputs as Foxglove topics.

DESIGN.md "A run": ``log.mcap`` holds Foxglove-readable topics named like the
paper's ROS topics (``/troca_1/scan_front``, ``/troca_1/battery``, ``/tf``).
Every message is JSON (``json`` message encoding, ``jsonschema`` schemas), so
Foxglove shows the standard schemas (``foxglove.PoseInFrame``,
``foxglove.FrameTransforms``, ``foxglove.LaserScan``, ``foxglove.Log``, ...) in
its 3D panel and plots any numeric field of the custom ones.

The file is a function of the simulation only: timestamps are simulated time
(``round(t * 1e9)`` ns), the header's library string is fixed, and nothing
reads the wall clock, so the same run gives a byte-identical file.

.. pydrake_system::

    name: McapLogger
    input_ports:
    - <one port per topic, named after it: "/troca_1/pose" -> "troca_1.pose">
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from mcap.writer import CompressionType, Writer
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import InputPort

from troca_drake.interfaces import abstract_value
from troca_drake.leaf import LeafSystem

LIBRARY = "troca_drake"   # MCAP header library string: fixed, no version or date
PROFILE = ""              # MCAP profile: none (plain JSON channels)
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"


# --------------------------------------------------------------------------
# Topics
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class TopicSpec:
    """One MCAP channel: its topic, its JSON schema and how to make a message.

    ``to_message(value, time_s)`` turns the input port's value (a numpy vector
    for vector topics, the Python object for abstract ones) into a JSON-able
    dict.  Numpy arrays and scalars, tuples and dataclasses inside it are
    converted; non-finite floats become ``null``.

    ``plain`` promises that every dict key in the messages is a str: the
    JSON encoder then writes them as the conversion would, and the conversion
    pass is skipped unless a value needs it (see ``encode_message``).
    """

    topic: str
    schema_name: str
    schema: dict
    to_message: Callable[[Any, float], dict]
    plain: bool = False


def port_name_for(topic: str) -> str:
    """The input-port name for a topic: ``/troca_1/pose`` -> ``troca_1.pose``."""
    name = topic.strip("/").replace("/", ".")
    if not name:
        raise ValueError(f"topic {topic!r} has no name")
    return name


def time_ns(time_s: float) -> int:
    """Simulated time in integer nanoseconds, as MCAP's log and publish times."""
    return int(round(time_s * 1e9))


def time_message(time_s: float) -> dict:
    """A Foxglove ``time`` value: ``{"sec": int, "nsec": int}``."""
    sec, nsec = divmod(time_ns(time_s), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def pose7_of(value) -> tuple[float, ...]:
    """(x, y, z, qx, qy, qz, qw) from a Pose7, a planar [x, y, theta] or a RigidTransform."""
    if isinstance(value, RigidTransform):
        p = value.translation()
        q = value.rotation().ToQuaternion()
        return (p[0], p[1], p[2], q.x(), q.y(), q.z(), q.w())
    if isinstance(value, np.ndarray) and value.dtype.kind == "f":
        v = value.tolist()      # the same Python floats as float(e), in one call
    else:
        v = [float(e) for e in value]
    if len(v) == 3:
        x, y, theta = v
        return (x, y, 0.0, 0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2))
    if len(v) == 7:
        return tuple(v)
    raise ValueError(
        f"a pose is a Pose7, [x, y, theta] or RigidTransform; got {len(v)} numbers")


def pose_message(value) -> dict:
    """A Foxglove ``Pose`` (position and orientation) from any ``pose7_of`` input."""
    x, y, z, qx, qy, qz, qw = pose7_of(value)
    return {"position": {"x": x, "y": y, "z": z},
            "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}


# JSON schemas of the Foxglove message types used here, written from the field
# lists of https://docs.foxglove.dev/docs/visualization/message-schemas/.
def _number() -> dict:
    return {"type": "number"}


def _object(**properties) -> dict:
    return {"type": "object", "properties": properties}


TIME_SCHEMA = _object(sec={"type": "integer", "minimum": 0},
                      nsec={"type": "integer", "minimum": 0})
VECTOR3_SCHEMA = _object(x=_number(), y=_number(), z=_number())
QUATERNION_SCHEMA = _object(x=_number(), y=_number(), z=_number(), w=_number())
POSE_SCHEMA = _object(position=VECTOR3_SCHEMA, orientation=QUATERNION_SCHEMA)

POSE_IN_FRAME_SCHEMA = {
    "title": "foxglove.PoseInFrame",
    "description": "A timestamped pose for an object or reference frame in 3D space",
    **_object(timestamp=TIME_SCHEMA, frame_id={"type": "string"}, pose=POSE_SCHEMA),
}
POSES_IN_FRAME_SCHEMA = {
    "title": "foxglove.PosesInFrame",
    "description": "An array of timestamped poses for an object or reference frame in 3D space",
    **_object(timestamp=TIME_SCHEMA, frame_id={"type": "string"},
              poses={"type": "array", "items": POSE_SCHEMA}),
}
FRAME_TRANSFORM_SCHEMA = {
    "title": "foxglove.FrameTransform",
    "description": "A transform between two reference frames in 3D space",
    **_object(timestamp=TIME_SCHEMA, parent_frame_id={"type": "string"},
              child_frame_id={"type": "string"}, translation=VECTOR3_SCHEMA,
              rotation=QUATERNION_SCHEMA),
}
FRAME_TRANSFORMS_SCHEMA = {
    "title": "foxglove.FrameTransforms",
    "description": "An array of FrameTransform messages",
    **_object(transforms={"type": "array", "items": FRAME_TRANSFORM_SCHEMA}),
}
LASER_SCAN_SCHEMA = {
    "title": "foxglove.LaserScan",
    "description": "A single scan from a planar laser range-finder",
    **_object(timestamp=TIME_SCHEMA, frame_id={"type": "string"}, pose=POSE_SCHEMA,
              start_angle=_number(), end_angle=_number(),
              ranges={"type": "array", "items": _number()},
              intensities={"type": "array", "items": _number()}),
}
# foxglove.Log levels.
LOG_UNKNOWN, LOG_DEBUG, LOG_INFO, LOG_WARNING, LOG_ERROR, LOG_FATAL = range(6)
LOG_SCHEMA = {
    "title": "foxglove.Log",
    "description": "A log message",
    **_object(timestamp=TIME_SCHEMA,
              level={"type": "integer", "enum": list(range(6)),
                     "description": "0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL"},
              message={"type": "string"}, name={"type": "string"},
              file={"type": "string"}, line={"type": "integer", "minimum": 0}),
}


def pose_in_frame_topic(topic: str, frame_id: str = "map") -> TopicSpec:
    """``foxglove.PoseInFrame`` of a pose-like value (Pose7, [x, y, theta], RigidTransform)."""
    def to_message(value, t):
        return {"timestamp": time_message(t), "frame_id": frame_id,
                "pose": pose_message(value)}
    return TopicSpec(topic, "foxglove.PoseInFrame", POSE_IN_FRAME_SCHEMA, to_message, plain=True)


def poses_in_frame_topic(topic: str, frame_id: str = "map") -> TopicSpec:
    """``foxglove.PosesInFrame`` of a sequence of pose-like values (a path or route)."""
    def to_message(value, t):
        poses = [] if value is None else [pose_message(p) for p in value]
        return {"timestamp": time_message(t), "frame_id": frame_id, "poses": poses}
    return TopicSpec(topic, "foxglove.PosesInFrame", POSES_IN_FRAME_SCHEMA, to_message,
                     plain=True)


def frame_transforms_topic(topic: str = "/tf", static=()) -> TopicSpec:
    """``foxglove.FrameTransforms`` of a sequence of ``(parent, child, pose-like)``.

    ``static`` transforms (same form: fixed ones such as sensor mounts) follow
    the value's in every message; their poses are converted once.
    """
    fixed = [(parent, child, pose_message(pose)) for parent, child, pose in static]

    def to_message(value, t):
        stamp = time_message(t)
        transforms = []
        for parent, child, p in [(a, b, pose_message(pose)) for a, b, pose in value] + fixed:
            transforms.append({"timestamp": stamp, "parent_frame_id": parent,
                               "child_frame_id": child, "translation": p["position"],
                               "rotation": p["orientation"]})
        return {"transforms": transforms}
    return TopicSpec(topic, "foxglove.FrameTransforms", FRAME_TRANSFORMS_SCHEMA,
                     to_message, plain=True)


def laser_scan_topic(topic: str, frame_id: str, start_angle: float, end_angle: float,
                     pose=(0.0, 0.0, 0.0)) -> TopicSpec:
    """``foxglove.LaserScan`` of a vector of ranges (m) at equal angles (rad).

    ``pose`` is the scan origin in ``frame_id``; a range that is not finite
    (no return) is written as ``null``.
    """
    origin = pose_message(pose)

    def to_message(value, t):
        return {"timestamp": time_message(t), "frame_id": frame_id, "pose": origin,
                "start_angle": float(start_angle), "end_angle": float(end_angle),
                "ranges": _jsonable(np.asarray(value, dtype=float)), "intensities": []}
    return TopicSpec(topic, "foxglove.LaserScan", LASER_SCAN_SCHEMA, to_message, plain=True)


def log_topic(topic: str = "/rosout", name: str = "") -> TopicSpec:
    """``foxglove.Log`` of a string (INFO) or a ``(level, text)`` pair; None logs nothing useful."""
    def to_message(value, t):
        level, text = (LOG_INFO, value) if isinstance(value, str) else value
        return {"timestamp": time_message(t), "level": int(level),
                "message": str(text), "name": name, "file": "", "line": 0}
    return TopicSpec(topic, "foxglove.Log", LOG_SCHEMA, to_message, plain=True)


def as_record(value, time_s: float = 0.0) -> dict:
    """A plain dict of a value: a dataclass's fields, a dict itself, else ``{"value": ...}``.

    A dataclass record names its type in ``"type"``, so a port carrying
    ``PickCommand | PlaceCommand | None`` logs which one it holds.
    """
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {"type": type(value).__name__, **dataclasses.asdict(value)}
    if isinstance(value, dict):
        return value
    if value is None:
        return {"type": "None"}
    return {"value": value}


def infer_schema(example) -> dict:
    """A simple JSON schema of an example value (types only, nothing required)."""
    example = _jsonable(example)
    if isinstance(example, bool):
        return {"type": "boolean"}
    if isinstance(example, int):
        return {"type": "integer"}
    if isinstance(example, float):
        return {"type": "number"}
    if isinstance(example, str):
        return {"type": "string"}
    if isinstance(example, list):
        return {"type": "array", "items": infer_schema(example[0]) if example else {}}
    if isinstance(example, dict):
        return {"type": "object",
                "properties": {k: infer_schema(v) for k, v in example.items()}}
    return {}


def json_topic(topic: str, schema_name: str, example_message: dict,
               to_message: Callable[[Any, float], dict] | None = None,
               plain: bool = False) -> TopicSpec:
    """A custom JSON topic whose schema is inferred from ``example_message``.

    ``to_message`` defaults to ``as_record`` (a dataclass's fields).  For the
    battery vector, for instance:
    ``json_topic("/troca_1/battery", "troca.Battery", {"state_of_charge": 1.0},
    lambda v, t: {"state_of_charge": float(v[0])}, plain=True)``
    (``plain`` as in ``TopicSpec``).
    """
    schema = {"title": schema_name, **infer_schema(example_message)}
    return TopicSpec(topic, schema_name, schema, to_message or as_record, plain)


def _jsonable(x):
    """``x`` as plain JSON types; NaN and infinities become None (JSON has none)."""
    t = type(x)     # the exact plain types first: a scan's ranges are hundreds of floats
    if t is float:
        return x if math.isfinite(x) else None
    if t is int or t is str or x is None:
        return x
    if t is tuple or t is list:
        return [_jsonable(v) for v in x]
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        if x.dtype.kind == "f" and not np.isfinite(x).all():
            if x.ndim != 1:
                return [_jsonable(v) for v in x.tolist()]
            # A scan's no-return beams: null the few non-finite ones in place.
            out = x.tolist()
            for i in np.flatnonzero(~np.isfinite(x)).tolist():
                out[i] = None
            return out
        return x.tolist()
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return _jsonable(as_record(x))
    return x


# One encoder for every message: json.dumps with options builds a new one per call.
# No circular check: _jsonable's output is a fresh tree, and a circular plain message
# still fails (RecursionError, as _jsonable's own recursion would).
_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False, check_circular=False)


def encode_message(message: dict, plain: bool = False) -> bytes:
    """The JSON bytes of a message: compact, key order kept, deterministic.

    A ``plain`` message (str keys, see ``TopicSpec``) is first encoded as it
    is, which gives the bytes the conversion would: the C encoder writes
    tuples as lists and numpy float64 (a float subclass) by float's repr.  A
    value it refuses (a non-finite float, a numpy array or integer, a
    dataclass) sends the message through the conversion instead.
    """
    if plain:
        try:
            return _ENCODER.encode(message).encode()
        except (TypeError, ValueError):
            pass
    return _ENCODER.encode(_jsonable(message)).encode()


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b))
    try:
        return bool(a == b)
    except Exception:  # a value whose == is not a truth value
        return False


@dataclass
class _Channel:
    spec: TopicSpec
    port: InputPort
    only_on_change: bool
    every: int = 1                 # write every n-th publish (bulky topics such as scans)
    channel_id: int = -1
    sequence: int = 0
    last_value: Any = None
    written: bool = False


# --------------------------------------------------------------------------
# The logger
# --------------------------------------------------------------------------

class McapLogger(LeafSystem):
    """Writes one JSON message per topic every ``period_s`` to an MCAP file.

    Declare every topic (``add_vector_topic`` / ``add_abstract_topic``)
    before the diagram is built.  The file is opened at the first publish and
    finished by ``close()`` (or leaving a ``with`` block, or garbage
    collection).  ``ForcedPublish`` writes a sample at the current time too;
    a publish at a time not after the last one written is skipped, so the
    log's times only increase.
    """

    def __init__(self, path: str | os.PathLike, period_s: float,
                 compression: str = "zstd", chunk_size: int = 1 << 20):
        LeafSystem.__init__(self)
        if not period_s > 0:
            raise ValueError(f"logging period must be positive; got {period_s}")
        self._path = os.fspath(path)
        parent = os.path.dirname(os.path.abspath(self._path))
        if not os.path.isdir(parent):
            raise FileNotFoundError(f"log directory {parent} does not exist")
        try:
            self._compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                                 "none": CompressionType.NONE}[compression]
        except KeyError:
            raise ValueError(
                f"compression is 'zstd', 'lz4' or 'none'; got {compression!r}") from None
        self._chunk_size = chunk_size
        self._period_s = period_s
        self._channels: list[_Channel] = []
        self._stream = None
        self._writer: Writer | None = None
        self._closed = False
        self._last_time_ns: int | None = None
        self._publishes = -1
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._Publish)
        self.DeclareForcedPublishEvent(self._Publish)

    @property
    def path(self) -> str:
        return self._path

    def add_vector_topic(self, spec: TopicSpec, size: int,
                         only_on_change: bool = False) -> InputPort:
        """A vector input port of ``size`` logged on ``spec.topic``."""
        self._check_new_topic(spec)
        port = self.DeclareVectorInputPort(port_name_for(spec.topic), size)
        self._channels.append(_Channel(spec, port, only_on_change))
        return port

    def add_abstract_topic(self, spec: TopicSpec, model_value=None,
                           only_on_change: bool = False, every: int = 1) -> InputPort:
        """An abstract input port logged on ``spec.topic``.

        ``model_value`` is an ``AbstractValue`` or a plain Python model value.
        With ``only_on_change`` a message is written only when the value
        differs (``==``) from the last one written: commands and feedback.
        """
        self._check_new_topic(spec)
        if not isinstance(model_value, AbstractValue):
            model_value = abstract_value(model_value)
        port = self.DeclareAbstractInputPort(port_name_for(spec.topic), model_value)
        self._channels.append(_Channel(spec, port, only_on_change, max(1, int(every))))
        return port

    def _check_new_topic(self, spec: TopicSpec) -> None:
        if self._writer is not None or self._closed:
            raise RuntimeError(
                f"topic {spec.topic} added after the log {self._path} was started")
        if any(c.spec.topic == spec.topic for c in self._channels):
            raise ValueError(f"topic {spec.topic} is already logged")

    def _start(self) -> None:
        self._stream = open(self._path, "wb")
        self._writer = Writer(self._stream, chunk_size=self._chunk_size,
                              compression=self._compression)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        schema_ids: dict[tuple[str, bytes], int] = {}
        for channel in self._channels:
            data = json.dumps(channel.spec.schema, separators=(",", ":")).encode()
            key = (channel.spec.schema_name, data)
            if key not in schema_ids:
                schema_ids[key] = self._writer.register_schema(
                    name=channel.spec.schema_name, encoding=SCHEMA_ENCODING, data=data)
            channel.channel_id = self._writer.register_channel(
                topic=channel.spec.topic, message_encoding=MESSAGE_ENCODING,
                schema_id=schema_ids[key])

    def _Publish(self, context) -> None:
        if self._closed:
            return
        t = context.get_time()
        stamp = time_ns(t)
        if self._last_time_ns is not None and stamp <= self._last_time_ns:
            return
        if self._writer is None:
            self._start()
        self._last_time_ns = stamp
        self._publishes = getattr(self, "_publishes", -1) + 1
        for channel in self._channels:
            if self._publishes % channel.every:
                continue
            value = channel.port.Eval(context)
            if channel.only_on_change:
                if channel.written and _same(value, channel.last_value):
                    continue
                channel.last_value = copy.deepcopy(value)
                channel.written = True
            data = encode_message(channel.spec.to_message(value, t), channel.spec.plain)
            self._writer.add_message(channel_id=channel.channel_id, log_time=stamp,
                                     data=data, publish_time=stamp,
                                     sequence=channel.sequence)
            channel.sequence += 1

    def close(self) -> None:
        """Finish the MCAP file (summary and footer); later publishes are ignored."""
        if self._closed:
            return
        if self._writer is None:
            self._start()
        self._closed = True
        self._writer.finish()
        self._stream.close()

    def __enter__(self) -> "McapLogger":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            if not self._closed and self._writer is not None:
                self.close()
        except Exception:
            pass
