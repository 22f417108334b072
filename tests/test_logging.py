"""The MCAP logger: channels, schemas, counts, contents, timestamps, determinism."""

import json
import math
from dataclasses import dataclass

import numpy as np
import pytest
from mcap.reader import make_reader
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from troca_drake.interfaces import ActionFeedback, RUNNING, SUCCEEDED, abstract_value
from troca_drake.systems import logging as mcap_logging
from troca_drake.systems.logging import (
    McapLogger,
    frame_transforms_topic,
    json_topic,
    laser_scan_topic,
    log_topic,
    pose_in_frame_topic,
)


@dataclass(frozen=True)
class Reading:
    step: int
    label: str


class TinySource(LeafSystem):
    """Outputs a pose [t, 2t, t/10], a Reading that changes every 0.25 s,
    ActionFeedback that goes running -> succeeded at 0.5 s, and a laser scan."""

    def __init__(self):
        LeafSystem.__init__(self)
        self.DeclareVectorOutputPort("pose", 3, self._pose)
        self.DeclareAbstractOutputPort(
            "reading", lambda: abstract_value(Reading(0, "")), self._reading)
        self.DeclareAbstractOutputPort(
            "feedback", lambda: abstract_value(ActionFeedback()), self._feedback)
        self.DeclareVectorOutputPort("scan", 4, self._scan)
        self.DeclareAbstractOutputPort(
            "tf", lambda: abstract_value(()), self._tf)
        self.DeclareAbstractOutputPort(
            "log", lambda: abstract_value(""), self._log)

    def _pose(self, context, out):
        t = context.get_time()
        out.SetFromVector([t, 2 * t, t / 10])

    def _reading(self, context, out):
        step = int(math.floor(context.get_time() / 0.25 + 1e-9))
        out.set_value(Reading(step, f"step {step}"))

    def _feedback(self, context, out):
        status = RUNNING if context.get_time() < 0.5 - 1e-9 else SUCCEEDED
        out.set_value(ActionFeedback("move", 1, status, "", 0.0))

    def _scan(self, context, out):
        out.SetFromVector([1.0, 2.0, np.inf, context.get_time()])

    def _tf(self, context, out):
        t = context.get_time()
        out.set_value((("map", "troca_1/base_link", (t, 0.0, 0.0)),))

    def _log(self, context, out):
        out.set_value("hello" if context.get_time() < 0.5 else (3, "careful"))


def run_logged(path, duration=1.0, period=0.1):
    builder = DiagramBuilder()
    source = builder.AddSystem(TinySource())
    battery = builder.AddSystem(ConstantVectorSource([0.8]))
    logger = builder.AddNamedSystem("logger", McapLogger(str(path), period))
    connect = builder.Connect
    connect(source.GetOutputPort("pose"),
            logger.add_vector_topic(pose_in_frame_topic("/troca_1/pose"), 3))
    connect(battery.get_output_port(), logger.add_vector_topic(
        json_topic("/troca_1/battery", "troca.Battery", {"state_of_charge": 1.0},
                   lambda v, t: {"state_of_charge": v[0]}), 1))
    connect(source.GetOutputPort("reading"), logger.add_abstract_topic(
        json_topic("/troca_1/reading", "troca.Reading", {"type": "", "step": 0, "label": ""}),
        Reading(0, ""), only_on_change=True))
    connect(source.GetOutputPort("feedback"), logger.add_abstract_topic(
        json_topic("/troca_1/move_feedback", "troca.ActionFeedback",
                   mcap_logging.as_record(ActionFeedback())),
        ActionFeedback(), only_on_change=True))
    connect(source.GetOutputPort("scan"), logger.add_vector_topic(
        laser_scan_topic("/troca_1/scan_front", "troca_1/laser_front", -1.0, 1.0), 4))
    connect(source.GetOutputPort("tf"),
            logger.add_abstract_topic(frame_transforms_topic("/tf"), ()))
    connect(source.GetOutputPort("log"),
            logger.add_abstract_topic(log_topic("/rosout", "test"), ""))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(duration)
    # A forced publish at the final time is skipped: already written.
    diagram.ForcedPublish(simulator.get_context())
    logger.close()
    return logger


def read_back(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        header = reader.get_header()
        messages = [(channel.topic, schema.name, message.log_time, message.publish_time,
                     message.sequence, json.loads(message.data))
                    for schema, channel, message in reader.iter_messages(log_time_order=False)]
    return header, summary, messages


def test_port_names_follow_topics():
    logger = McapLogger("unused.mcap", 0.1)
    port = logger.add_vector_topic(pose_in_frame_topic("/troca_1/pose"), 3)
    assert port.get_name() == "troca_1.pose"
    with pytest.raises(ValueError, match="already logged"):
        logger.add_vector_topic(pose_in_frame_topic("/troca_1/pose"), 3)


def test_log_contents(tmp_path):
    path = tmp_path / "log.mcap"
    run_logged(path)
    header, summary, messages = read_back(path)
    assert header.library == "troca_drake" and header.profile == ""

    channels = {c.topic: c for c in summary.channels.values()}
    assert sorted(channels) == ["/rosout", "/tf", "/troca_1/battery", "/troca_1/move_feedback",
                                "/troca_1/pose", "/troca_1/reading", "/troca_1/scan_front"]
    assert all(c.message_encoding == "json" for c in channels.values())
    schemas = {s.id: s for s in summary.schemas.values()}
    assert all(s.encoding == "jsonschema" for s in schemas.values())
    schema_of = {t: schemas[c.schema_id].name for t, c in channels.items()}
    assert schema_of["/troca_1/pose"] == "foxglove.PoseInFrame"
    assert schema_of["/tf"] == "foxglove.FrameTransforms"
    assert schema_of["/troca_1/scan_front"] == "foxglove.LaserScan"
    assert schema_of["/rosout"] == "foxglove.Log"
    battery_schema = json.loads(schemas[channels["/troca_1/battery"].schema_id].data)
    assert battery_schema["properties"] == {"state_of_charge": {"type": "number"}}

    by_topic = {}
    for topic, _, log_time, publish_time, sequence, body in messages:
        by_topic.setdefault(topic, []).append((log_time, publish_time, sequence, body))
    # Periodic at 0.0, 0.1, ..., 1.0: eleven samples on the always-written topics.
    counts = {t: len(v) for t, v in by_topic.items()}
    assert counts == {"/troca_1/pose": 11, "/troca_1/battery": 11, "/troca_1/scan_front": 11,
                      "/tf": 11, "/rosout": 11,
                      "/troca_1/reading": 5,        # steps 0..4 at 0, .3, .5, .8, 1.0
                      "/troca_1/move_feedback": 2}  # running, then succeeded
    assert dict(summary.statistics.channel_message_counts) == {
        channels[t].id: n for t, n in counts.items()}

    poses = by_topic["/troca_1/pose"]
    assert [p[0] for p in poses] == [i * 100_000_000 for i in range(11)]
    assert all(log == pub for log, pub, _, _ in poses)
    assert [p[2] for p in poses] == list(range(11))
    last = poses[-1][3]
    assert last["timestamp"] == {"sec": 1, "nsec": 0}
    assert last["frame_id"] == "map"
    assert last["pose"]["position"] == pytest.approx({"x": 1.0, "y": 2.0, "z": 0.0})
    q = last["pose"]["orientation"]
    assert q["z"] == pytest.approx(math.sin(0.05)) and q["w"] == pytest.approx(math.cos(0.05))
    assert poses[3][3]["timestamp"] == {"sec": 0, "nsec": 300_000_000}

    assert [b["state_of_charge"] for *_, b in by_topic["/troca_1/battery"]] == [0.8] * 11
    readings = by_topic["/troca_1/reading"]
    assert [b["step"] for *_, b in readings] == [0, 1, 2, 3, 4]
    assert [r[0] for r in readings] == [0, 300_000_000, 500_000_000, 800_000_000,
                                        1_000_000_000]
    assert [r[2] for r in readings] == [0, 1, 2, 3, 4]
    assert readings[1][3] == {"type": "Reading", "step": 1, "label": "step 1"}
    feedback = by_topic["/troca_1/move_feedback"]
    assert [b["status"] for *_, b in feedback] == [RUNNING, SUCCEEDED]
    assert feedback[1][0] == 500_000_000

    scan = by_topic["/troca_1/scan_front"][2][3]
    assert scan["ranges"] == [1.0, 2.0, None, pytest.approx(0.2)]
    assert scan["start_angle"] == -1.0 and scan["frame_id"] == "troca_1/laser_front"
    tf = by_topic["/tf"][5][3]["transforms"][0]
    assert tf["parent_frame_id"] == "map" and tf["child_frame_id"] == "troca_1/base_link"
    assert tf["translation"]["x"] == pytest.approx(0.5)
    logs = by_topic["/rosout"]
    assert logs[0][3]["level"] == mcap_logging.LOG_INFO and logs[0][3]["message"] == "hello"
    assert logs[-1][3]["level"] == mcap_logging.LOG_WARNING


def test_two_runs_are_byte_identical(tmp_path):
    run_logged(tmp_path / "a.mcap", duration=0.5)
    run_logged(tmp_path / "b.mcap", duration=0.5)
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


def test_close_without_publishing_gives_a_valid_empty_log(tmp_path):
    path = tmp_path / "empty.mcap"
    with McapLogger(str(path), 0.1) as logger:
        logger.add_vector_topic(pose_in_frame_topic("/troca_1/pose"), 3)
    header, summary, messages = read_back(path)
    assert messages == [] and [c.topic for c in summary.channels.values()] == ["/troca_1/pose"]
    with pytest.raises(RuntimeError, match="after the log"):
        logger.add_vector_topic(pose_in_frame_topic("/troca_2/pose"), 3)


def test_infer_schema_and_json_encoding():
    schema = mcap_logging.infer_schema(
        {"a": 1, "b": 0.5, "c": "x", "d": [1.0], "e": True, "f": (1, 2), "g": {"h": None}})
    assert schema["properties"]["a"] == {"type": "integer"}
    assert schema["properties"]["b"] == {"type": "number"}
    assert schema["properties"]["d"] == {"type": "array", "items": {"type": "number"}}
    assert schema["properties"]["e"] == {"type": "boolean"}
    assert schema["properties"]["f"]["items"] == {"type": "integer"}
    assert mcap_logging.encode_message(
        {"x": np.float64(np.nan), "v": np.array([1, 2]), "r": Reading(2, "b")}) == \
        b'{"x":null,"v":[1,2],"r":{"type":"Reading","step":2,"label":"b"}}'
    assert mcap_logging.time_message(1.25) == {"sec": 1, "nsec": 250_000_000}
    assert mcap_logging.pose7_of((1.0, 2.0, 0.0)) == (1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0)


def test_plain_encoding_gives_the_converted_bytes():
    # A plain message is encoded as it is, falling back to the conversion for values
    # the encoder refuses: either way the bytes are those of the full conversion.
    messages = [
        {"a": 1, "b": (0.1, np.float64(2.5), None, True), "c": {"d": "e", "f": []}},
        {"x": np.float64(np.nan), "v": np.array([1, 2]), "r": Reading(2, "b")},
        {"x": math.inf, "n": np.int64(3), "ok": np.bool_(True)},
        {"ranges": np.array([1.5, np.inf, 0.25, np.nan]), "grid": np.array([[1.0, np.inf]])},
    ]
    for message in messages:
        assert mcap_logging.encode_message(message, plain=True) == mcap_logging.encode_message(message)
    assert mcap_logging.encode_message(messages[3]) == \
        b'{"ranges":[1.5,null,0.25,null],"grid":[[1.0,null]]}'
    assert mcap_logging.pose7_of(np.array([1.0, 2.0, 0.0])) == (1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    assert mcap_logging.pose7_of(np.array([1, 2, 0])) == (1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0)


def test_static_transforms_follow_the_moving_ones():
    mount = ("troca_1/base_link", "troca_1/laser_front", (0.4, 0.2, 0.3, 0.0, 0.0, 0.38, 0.92))
    moving = ("map", "troca_1/base_link", np.array([1.0, 2.0, 0.5]))
    static = frame_transforms_topic("/tf", static=[mount]).to_message([moving], 1.5)
    assert static == frame_transforms_topic("/tf").to_message([moving, mount], 1.5)
    assert [tr["child_frame_id"] for tr in static["transforms"]] == ["troca_1/base_link", "troca_1/laser_front"]
