"""PNG plots: valid files, readable sizes, byte-identical on a repeat call."""

import struct

import matplotlib.pyplot as plt
import numpy as np
import pytest

from troca_drake import plots

FLOOR = (40.0, 25.0)
NO_GO = [("cell A", np.array([[5.0, 5.0], [11.0, 5.0], [11.0, 10.0], [5.0, 10.0]])),
         ("warehouse", np.array([[28.0, 15.0], [38.0, 15.0], [38.0, 24.0], [28.0, 24.0]]))]
MARKERS = {"charger_1": (2.0, 22.0), "spot_A1": (8.0, 11.0)}


def _paths():
    s = np.linspace(0, 1, 50)[:, None]
    return {"troca_1": np.hstack([2 + 30 * s, 3 + 15 * s ** 2]),
            "troca_2": np.hstack([35 - 20 * s, 12 + 0 * s])}


def _png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert data[12:16] == b"IHDR"
    assert b"Software" not in data and b"tIME" not in data
    return struct.unpack(">II", data[16:24])


def _same_twice(tmp_path, name, plot, *args, **kwargs):
    a, b = tmp_path / f"{name}_a.png", tmp_path / f"{name}_b.png"
    assert plot(a, *args, **kwargs) == str(a)
    plot(b, *args, **kwargs)
    assert a.read_bytes() == b.read_bytes()
    return _png_size(a)


def test_trajectories_png(tmp_path):
    width, height = _same_twice(tmp_path, "traj", plots.plot_trajectories, FLOOR, NO_GO,
                                _paths(), MARKERS, title="Robot paths")
    assert width == 1000 and 300 < height < width  # the floor is wider than deep


def test_trajectory_comparison_png(tmp_path):
    truth = _paths()
    drift = np.linspace(0, 1.5, 50)[:, None] * np.array([[0.3, 1.0]])
    comparison = {r: {"truth": xy, "odometry": xy + drift, "slam": xy + 0.1 * drift}
                  for r, xy in truth.items()}
    width, height = _same_twice(tmp_path, "cmp", plots.plot_trajectory_comparison, FLOOR,
                                NO_GO, comparison, title="SLAM vs odometry vs truth")
    assert width == 1000 and height > 300


def test_time_series_png(tmp_path):
    t = np.linspace(0, 600, 121)
    series = {"troca_1": 1 - t / 1200, "troca_2": 0.9 - t / 2000,
              "troca_3": (np.array([0.0, 300.0, 600.0]), np.array([0.5, 0.4, 0.95]))}
    size = _same_twice(tmp_path, "battery", plots.plot_time_series, t, series,
                       "state of charge", "Battery", ylim=(0, 1))
    assert size == (900, 450)
    with pytest.raises(ValueError, match="troca_1"):
        plots.plot_time_series(tmp_path / "bad.png", t, {"troca_1": t[:-1]}, "y")


def test_step_series_png(tmp_path):
    t = np.array([0.0, 10.0, 25.0, 40.0, 60.0])
    size = _same_twice(tmp_path, "requests", plots.plot_step_series, t,
                       {"open": np.array([0, 2, 3, 1, 0]),
                        "delivered": np.array([0, 0, 1, 3, 4])},
                       "requests", "Requests")
    assert size == (900, 450)


def test_plot_floor_on_given_axes_keeps_aspect_equal():
    fig, ax = plt.subplots()
    plots.plot_floor(ax, FLOOR, NO_GO, MARKERS)
    assert ax.get_aspect() == 1.0
    x0, x1 = ax.get_xlim()
    assert x0 < 0 < FLOOR[0] < x1
    texts = {t.get_text() for t in ax.texts}
    assert {"cell A", "warehouse", "charger_1", "spot_A1"} <= texts
    plt.close(fig)
