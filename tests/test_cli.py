"""The `troca` command line: run, diagram, and its errors (exit code 2, a clear message)."""

import json

import pytest

from troca_drake import cli


def test_run(one_cell_path, tmp_path, capsys):
    out = tmp_path / "run"
    code = cli.main(["run", str(one_cell_path), "--duration", "5", "--no-replay", "--quiet",
                     "--out", str(out), "--seed", "3"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "deliveries" in printed and f"to {out}/" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["sim_time_s"] == pytest.approx(5.0) and metrics["seed"] == 3
    for name in ("timing.json", "log.mcap", "diagram.dot"):
        assert (out / name).is_file()
    assert not (out / "replay.html").exists()


def test_run_with_set_override(one_cell_path, tmp_path, capsys):
    out = tmp_path / "low"
    code = cli.main(["run", str(one_cell_path), "--duration", "1", "--no-replay", "--quiet", "--out", str(out),
                     "--set", "robots.0.battery.initial=0.3"])
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["robots"]["troca_1"]["min_battery"] == pytest.approx(0.3, abs=0.001)


def test_diagram_depth_2(one_cell_path, tmp_path, capsys):
    out = tmp_path / "diagram"
    assert cli.main(["diagram", str(one_cell_path), "--depth", "2", "--out", str(out)]) == 0
    dot = (out / "diagram.dot").read_text()
    assert dot.startswith("digraph")
    for name in ("troca_1.base_driver", "package_custody", "fleet_metrics", "troca_1.scripted_controller"):
        assert name in dot
    assert "diagram.dot" in capsys.readouterr().out
    # Deeper drawings carry at least as much.
    assert cli.main(["diagram", str(one_cell_path), "--depth", "1", "--out", str(tmp_path / "d1")]) == 0
    assert len((tmp_path / "d1" / "diagram.dot").read_text()) <= len(dot)


def test_bad_set_key_is_exit_code_2_naming_the_key(one_cell_path, tmp_path, capsys):
    code = cli.main(["run", str(one_cell_path), "--duration", "1", "--no-replay", "--quiet",
                     "--out", str(tmp_path / "x"), "--set", "robots.0.batery.initial=0.5"])
    assert code == 2
    err = capsys.readouterr().err
    assert "batery" in err and "scenario error" in err
    assert not (tmp_path / "x").exists()           # nothing ran


def test_bad_set_syntax_is_exit_code_2(one_cell_path, tmp_path, capsys):
    code = cli.main(["run", str(one_cell_path), "--no-replay", "--quiet", "--out", str(tmp_path / "y"),
                     "--set", "duration"])
    assert code == 2 and "duration" in capsys.readouterr().err


def test_missing_scenario_file_is_exit_code_2(tmp_path, capsys):
    missing = tmp_path / "nope.yaml"
    assert cli.main(["run", str(missing), "--quiet", "--out", str(tmp_path / "z")]) == 2
    err = capsys.readouterr().err
    assert "nope.yaml" in err
    assert cli.main(["diagram", str(missing), "--out", str(tmp_path / "z")]) == 2


def test_troca_controller_runs_from_the_command_line(one_cell_path, tmp_path):
    code = cli.main(["run", str(one_cell_path), "--duration", "2", "--quiet", "--no-replay",
                     "--out", str(tmp_path / "b"), "--controller", "troca"])
    assert code == 0
    m = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert set(m["mind"]["troca_1"]["drives"]) >= {"Energy", "Transportation", "HumanCare"}


def test_usage_errors_exit_through_argparse(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main([])
    assert exit_info.value.code == 2
    with pytest.raises(SystemExit):
        cli.main(["run", "x.yaml", "--controller", "magic"])
