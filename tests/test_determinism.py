"""Determinism (same scenario + seed -> byte-identical metrics and log) and one full
scripted run of one_cell with every output it writes."""

import json
from pathlib import Path

import pytest

from troca_drake import simulation
from troca_drake.scenario import load_scenario


def _run(path, out, *overrides):
    scenario = load_scenario(str(path), overrides=["duration=20", *overrides])
    return simulation.run(scenario, out_dir=out, replay=False, progress=False)


@pytest.fixture(scope="module")
def twin_runs(one_cell_path, tmp_path_factory):
    a = _run(one_cell_path, tmp_path_factory.mktemp("det_a"))
    b = _run(one_cell_path, tmp_path_factory.mktemp("det_b"))
    return a, b


def test_same_seed_gives_byte_identical_metrics_and_log(twin_runs):
    a, b = twin_runs
    assert (a.out_dir / "metrics.json").read_bytes() == (b.out_dir / "metrics.json").read_bytes()
    log_a, log_b = (a.out_dir / "log.mcap").read_bytes(), (b.out_dir / "log.mcap").read_bytes()
    assert len(log_a) > 1000 and log_a == log_b
    assert a.metrics == b.metrics
    # Something happened in those 20 s: the robot drove.
    assert a.metric("robots.troca_1.distance_m") > 1.0


def _messages_before(log: Path, t: float) -> list:
    from mcap.reader import make_reader
    with open(log, "rb") as f:
        return [(ch.topic, m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages(log_time_order=True)
                if m.log_time < t * 1e9]


def test_a_shorter_run_is_the_start_of_a_longer_one(twin_runs, one_cell_path, tmp_path):
    """The duration only says when to stop: nothing seeded is spread over it (an operator's
    break once was), so the first 12 s of a 20 s run are a 12 s run."""
    a, _ = twin_runs
    short = _run(one_cell_path, tmp_path, "duration=12")
    early = _messages_before(short.out_dir / "log.mcap", 11.9)
    assert len(early) > 300
    assert early == _messages_before(a.out_dir / "log.mcap", 11.9)


def test_the_paper_factory_is_a_prefix_too(tmp_path):
    """The same on the paper factory: three TROCA minds, walking people, the operators' phones
    logging in and the GM granting claims.  (Its first arrivals and perturbations come later
    than 12 s; `phones.absence_schedule` and the other schedules have unit tests of their own.)"""
    from troca_drake.gm_store import read_table
    path = Path(__file__).resolve().parents[1] / "scenarios" / "paper_factory.yaml"
    runs = [_run(path, tmp_path / "12", "duration=12"), _run(path, tmp_path / "20")]
    logs = [_messages_before(r.out_dir / "log.mcap", 11.9) for r in runs]
    assert len(logs[0]) > 500 and logs[0] == logs[1]
    journals = [[row for row in read_table(r.out_dir, "journal") if row["time"] < 11.9] for r in runs]
    assert journals[0] == journals[1]
    kinds = {row["kind"] for row in journals[0]}
    assert {"login", "claimed"} <= kinds, kinds


def test_a_different_seed_still_runs(twin_runs, one_cell_path, tmp_path):
    a, _ = twin_runs
    c = _run(one_cell_path, tmp_path, "seed=7")
    assert c.metrics["seed"] == 7 and c.metrics["sim_time_s"] == pytest.approx(20.0)
    assert c.metrics["packages"]["unaccounted"] == 0
    # The seed drives odometry noise, so the logs differ (the true motion may not).
    assert (c.out_dir / "log.mcap").read_bytes() != (a.out_dir / "log.mcap").read_bytes()


def test_run_without_output_dir_writes_nothing(one_cell_path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scenario = load_scenario(str(one_cell_path), overrides=["duration=2"])
    result = simulation.run(scenario, progress=False)
    assert result.out_dir is None and result.files == []
    assert list(tmp_path.iterdir()) == []
    assert result.metrics["sim_time_s"] == pytest.approx(2.0)


# ---------------------------------------------------------------- the full scripted run (60 s)


def test_full_run_delivers_safely(scripted_run):
    m = scripted_run.metrics
    assert m["sim_time_s"] == pytest.approx(60.0)
    assert m["deliveries"] >= 1
    assert m["packages"]["unaccounted"] == 0
    assert m["packages"]["total"] == 2
    assert m["packages"]["picks"] >= 1 and m["packages"]["places"] >= 1
    assert m["safety"]["collisions"] == 0 and m["safety"]["collision_events"] == []
    r = m["robots"]["troca_1"]
    assert r["commands_failed"] == 0 and r["commands_succeeded"] >= 6
    assert r["distance_m"] > 5.0
    assert 0.0 < r["min_battery"] < 0.8
    assert r["final_battery"] < 0.8 and r["energy_wh"] > 0


def test_min_battery_is_the_lowest_charge_reached(scripted_run):
    from mcap.reader import make_reader
    with open(Path(scripted_run.out_dir) / "log.mcap", "rb") as f:
        logged = [json.loads(m.data)["percentage"] / 100.0
                  for _, _, m in make_reader(f).iter_messages(topics=["/troca_1/battery"])]
    r = scripted_run.metrics["robots"]["troca_1"]
    lowest = min(logged + [r["final_battery"]])
    assert r["min_battery"] <= lowest + 1e-6     # metrics.json rounds to 6 significant digits


def test_full_run_writes_its_files(scripted_run):
    out = Path(scripted_run.out_dir)
    for name in ("metrics.json", "timing.json", "log.mcap", "diagram.dot"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
        assert str(out / name) in scripted_run.files
    assert json.loads((out / "metrics.json").read_text()) == scripted_run.metrics
    timing = json.loads((out / "timing.json").read_text())
    assert {"build_s", "simulate_s", "real_time_factor"} <= set(timing)
    # At least one step per plant step, and the codelets' updates among them.
    sim = timing["simulator"]
    assert sim["steps"] >= scripted_run.scenario.duration / scripted_run.scenario.time_step
    assert 0 < sim["unrestricted_updates"] <= sim["steps"]
    pngs = sorted(out.glob("*.png"))
    assert len(pngs) >= 2
    for png in pngs:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "digraph" in (out / "diagram.dot").read_text()
    assert not (out / "replay.html").exists()      # replay off


def test_full_run_log_is_readable_mcap(scripted_run):
    from mcap.reader import make_reader
    with open(Path(scripted_run.out_dir) / "log.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        assert {"/troca_1/pose", "/tf", "/troca_1/odometry", "/troca_1/battery",
                "/troca_1/feedback/move", "/packages/custody", "/troca_1/scan_front", "/troca_1/scan_back",
                "/troca_1/aruco"} <= topics
        # The ARUCO node's detections carry the paper's JSON string.
        import json
        aruco = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/troca_1/aruco"])]
        assert any(a["left"] or a["right"] for a in aruco)
        assert all(len(json.loads(a["json"])) == 2 for a in aruco)
        counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        # Poses at the log rate (5 Hz) for 60 s.
        assert counts["/troca_1/pose"] >= 250 and counts["/tf"] >= 250
        times = [message.log_time for _, _, message in reader.iter_messages(topics=["/troca_1/pose"])]
        assert times == sorted(times) and times[-1] - times[0] >= 59e9


def test_summary_table(scripted_run):
    table = simulation.summary_table(scripted_run)
    assert "deliveries" in table and "one_cell" in table and "troca_1" in table
    row = [line for line in table.splitlines() if line.startswith("deliveries")][0]
    assert row.split()[-1] == str(scripted_run.metrics["deliveries"])
