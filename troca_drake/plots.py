"""The run's PNG plots: the factory map with trajectories, and time series.

DESIGN.md "A run" asks for plots of drives, battery, requests and the SLAM
trajectory against ground truth.  Every function writes one PNG with the Agg
backend at a fixed dpi, matplotlib's default style (whatever the user's
matplotlibrc says) and no ``Software`` text chunk, so the same inputs give
byte-identical files.

The floor follows the scenario's convention: the origin is the floor's lower-
left corner, the floor covers ``[0, size_x] x [0, size_y]`` and the walls stand
outside it.
"""

from __future__ import annotations

import functools
import os
from typing import Mapping, Sequence

import matplotlib
import matplotlib.style
import numpy as np
# Figures are drawn on their own Agg canvas, never through pyplot, so this
# module neither needs a display nor changes the caller's backend.
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon, Rectangle
from matplotlib.ticker import MaxNLocator

DPI = 100
MAP_WIDTH_IN = 10.0          # map figure width, inches; height follows the floor
SERIES_SIZE_IN = (9.0, 4.5)  # time-series figure size, inches
WALL_THICKNESS = 0.2         # m, drawn outside the floor
PNG_METADATA = {"Software": None}  # no matplotlib version in the file

FLOOR_COLOUR = "#f4f4f0"
WALL_COLOUR = "#444444"
NO_GO_COLOUR = "#e07b7b"
POINT_COLOUR = "#1f5fa8"
# Line style per trajectory source in a comparison; others cycle through STYLE_CYCLE.
SOURCE_STYLES = {"truth": "-", "ground_truth": "-", "odometry": "--",
                 "slam": ":", "estimate": ":"}
STYLE_CYCLE = ("-.", (0, (5, 1, 1, 1)), (0, (1, 3)))

NoGo = Sequence[tuple[str, np.ndarray]]


def _default_style(plot):
    """Run a plotting function under matplotlib's default style, whatever the rc says."""
    @functools.wraps(plot)
    def wrapper(*args, **kwargs):
        with matplotlib.style.context("default"):
            return plot(*args, **kwargs)
    return wrapper


def _colours(n: int) -> list:
    """n distinct colours: tab10 up to 10, tab20 up to 20, then cycling tab20."""
    cmap = matplotlib.colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


def _new_figure(size_in) -> Figure:
    fig = Figure(figsize=size_in, dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | os.PathLike) -> str:
    path = os.fspath(path)
    fig.savefig(path, format="png", dpi=DPI, metadata=PNG_METADATA)
    return path


def plot_floor(ax, floor_size: Sequence[float], no_go: NoGo = (),
               points: Mapping[str, Sequence[float]] | None = None,
               wall_thickness: float = WALL_THICKNESS) -> None:
    """Draw the floor, its walls, the labelled no-go regions and labelled points.

    ``no_go`` is a list of ``(name, polygon)`` with polygons as N x 2 arrays
    of floor coordinates (m); ``points`` maps names (chargers, spots) to (x, y).
    """
    sx, sy = float(floor_size[0]), float(floor_size[1])
    w = wall_thickness
    ax.add_patch(Rectangle((0, 0), sx, sy, facecolor=FLOOR_COLOUR, edgecolor="none",
                           zorder=0))
    for corner, width, height in (((-w, -w), sx + 2 * w, w), ((-w, sy), sx + 2 * w, w),
                                  ((-w, 0), w, sy), ((sx, 0), w, sy)):
        ax.add_patch(Rectangle(corner, width, height, facecolor=WALL_COLOUR,
                               edgecolor="none", zorder=1))
    for name, polygon in no_go:
        polygon = np.asarray(polygon, dtype=float).reshape(-1, 2)
        ax.add_patch(Polygon(polygon, closed=True, facecolor=NO_GO_COLOUR, alpha=0.45,
                             edgecolor=NO_GO_COLOUR, hatch="//", linewidth=1.0, zorder=2))
        cx, cy = polygon.mean(axis=0)
        ax.text(cx, cy, name, ha="center", va="center", fontsize=8, zorder=6,
                color="#7a1f1f")
    for name, (x, y) in (points or {}).items():
        ax.plot([x], [y], marker="^", color=POINT_COLOUR, markersize=6, zorder=5,
                linestyle="none")
        ax.annotate(name, (x, y), xytext=(4, 4), textcoords="offset points",
                    fontsize=7, color=POINT_COLOUR, zorder=6)
    margin = w + 0.5
    ax.set_xlim(-margin, sx + margin)
    ax.set_ylim(-margin, sy + margin)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def _map_figure(floor_size) -> tuple[Figure, object]:
    sx, sy = float(floor_size[0]), float(floor_size[1])
    height = max(3.0, MAP_WIDTH_IN * sy / sx * 0.8 + 1.2)
    fig = _new_figure((MAP_WIDTH_IN, height))
    return fig, fig.add_subplot(1, 1, 1)


def _legend(ax, handles, labels) -> None:
    if not handles:
        return
    ncol = 1 if len(handles) <= 12 else 2 if len(handles) <= 30 else 3
    ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0),
              fontsize=8, ncol=ncol, frameon=False)


@_default_style
def plot_trajectories(path: str | os.PathLike, floor_size: Sequence[float], no_go: NoGo,
                      trajectories: Mapping[str, np.ndarray],
                      markers: Mapping[str, Sequence[float]] | None = None,
                      title: str = "") -> str:
    """The factory map with each robot's path (N x 2, m); a dot marks each start.

    Returns the PNG's path.
    """
    fig, ax = _map_figure(floor_size)
    plot_floor(ax, floor_size, no_go, markers)
    names = list(trajectories)
    handles = []
    for name, colour in zip(names, _colours(len(names))):
        xy = np.asarray(trajectories[name], dtype=float).reshape(-1, 2)
        (line,) = ax.plot(xy[:, 0], xy[:, 1], color=colour, linewidth=1.4, zorder=4)
        if len(xy):
            ax.plot(xy[:1, 0], xy[:1, 1], marker="o", color=colour, markersize=5,
                    zorder=4, linestyle="none")
        handles.append(line)
    _legend(ax, handles, names)
    ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


@_default_style
def plot_trajectory_comparison(path: str | os.PathLike, floor_size: Sequence[float],
                               no_go: NoGo,
                               trajectories: Mapping[str, Mapping[str, np.ndarray]],
                               markers: Mapping[str, Sequence[float]] | None = None,
                               title: str = "") -> str:
    """Each robot's path from several sources, e.g. truth vs odometry vs SLAM.

    ``trajectories`` maps robot -> source -> N x 2 array.  Colour says the
    robot, line style the source (truth solid, odometry dashed, slam
    dotted).  Returns the PNG's path.
    """
    fig, ax = _map_figure(floor_size)
    plot_floor(ax, floor_size, no_go, markers)
    robots = list(trajectories)
    sources: list[str] = []
    for robot in robots:
        for source in trajectories[robot]:
            if source not in sources:
                sources.append(source)
    extra = iter(STYLE_CYCLE * (1 + len(sources)))
    styles = {s: SOURCE_STYLES.get(s) or next(extra) for s in sources}
    colours = dict(zip(robots, _colours(len(robots))))
    for robot in robots:
        for source, xy in trajectories[robot].items():
            xy = np.asarray(xy, dtype=float).reshape(-1, 2)
            truth = styles[source] == "-"
            ax.plot(xy[:, 0], xy[:, 1], color=colours[robot], linestyle=styles[source],
                    linewidth=1.8 if truth else 1.2, alpha=0.6 if truth else 1.0,
                    zorder=4)
    handles = [Line2D([], [], color="#333333", linestyle=styles[s]) for s in sources]
    handles += [Line2D([], [], color=colours[r], linewidth=4) for r in robots]
    _legend(ax, handles, sources + robots)
    ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


@_default_style
def _series_plot(path, t, series, ylabel, title, ylim, xlabel, drawstyle) -> str:
    fig = _new_figure(SERIES_SIZE_IN)
    ax = fig.add_subplot(1, 1, 1)
    labels = list(series)
    for label, colour in zip(labels, _colours(len(labels))):
        value = series[label]
        if isinstance(value, tuple) and len(value) == 2:
            ts, ys = value  # a series with its own times
        else:
            ts, ys = t, value
        ts = np.asarray(ts, dtype=float)
        ys = np.asarray(ys, dtype=float)
        if ts.shape != ys.shape:
            raise ValueError(f"series {label!r}: {ys.shape[0] if ys.ndim else 0} values "
                             f"for {ts.shape[0] if ts.ndim else 0} times")
        ax.plot(ts, ys, color=colour, label=label, drawstyle=drawstyle, linewidth=1.4)
    if ylim is not None:
        ax.set_ylim(*ylim)
    if drawstyle == "steps-post":  # counts: whole-number ticks
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    if labels:
        _legend(ax, *ax.get_legend_handles_labels())
    fig.tight_layout()
    return _save(fig, path)


def plot_time_series(path: str | os.PathLike, t, series: Mapping[str, object],
                     ylabel: str, title: str = "", ylim=None,
                     xlabel: str = "time (s)") -> str:
    """Lines of ``series[label]`` against ``t`` (e.g. battery per robot).

    A value may also be a ``(times, values)`` pair with its own times.
    Returns the PNG's path.
    """
    return _series_plot(path, t, series, ylabel, title, ylim, xlabel, "default")


def plot_step_series(path: str | os.PathLike, t, series: Mapping[str, object],
                     ylabel: str, title: str = "", ylim=None,
                     xlabel: str = "time (s)") -> str:
    """Like ``plot_time_series`` but as steps held until the next sample: counts
    such as requests open or delivered.  Returns the PNG's path."""
    return _series_plot(path, t, series, ylabel, title, ylim, xlabel, "steps-post")


@_default_style
def plot_occupancy(path: str | os.PathLike, floor_size: Sequence[float], probability: np.ndarray,
                   origin_xy: Sequence[float], resolution: float,
                   trajectory: np.ndarray | None = None,
                   landmarks: Mapping[str, Sequence[float]] | None = None, title: str = "") -> str:
    """A SLAM occupancy map (probability per cell, rows = y) with the path and landmarks."""
    fig, ax = _map_figure(floor_size)
    rows, cols = probability.shape
    x0, y0 = float(origin_xy[0]), float(origin_xy[1])
    extent = (x0, x0 + cols * resolution, y0, y0 + rows * resolution)
    # Unknown cells (p = 0.5) show mid grey, free white, occupied black.
    ax.imshow(1.0 - probability, origin="lower", extent=extent, cmap="gray", vmin=0.0, vmax=1.0,
              interpolation="nearest", zorder=1)
    handles, labels = [], []
    if trajectory is not None and len(trajectory):
        line, = ax.plot(trajectory[:, 0], trajectory[:, 1], color="#1f77b4", linewidth=1.0, zorder=3)
        handles.append(line)
        labels.append("SLAM path")
    if landmarks:
        xs = [p[0] for p in landmarks.values()]
        ys = [p[1] for p in landmarks.values()]
        dots = ax.scatter(xs, ys, marker="s", s=14, color="#d62728", zorder=4)
        handles.append(dots)
        labels.append("AR-tag landmarks")
        for name, (x, y) in landmarks.items():
            ax.annotate(name, (x, y), xytext=(3, 3), textcoords="offset points", fontsize=6,
                        color="#d62728", zorder=5)
    sx, sy = float(floor_size[0]), float(floor_size[1])
    ax.set_xlim(-0.5, sx + 0.5)
    ax.set_ylim(-0.5, sy + 0.5)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    _legend(ax, handles, labels)
    return _save(fig, path)
