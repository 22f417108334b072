"""Writes notebooks/diagram_analysis.ipynb (nbformat v4, no outputs).

    python notebooks/make_diagram_analysis.py

Edit the cells here and rerun, rather than editing the notebook by hand, so the
committed notebook stays output-free.  The cell tagged "ports" is the one
tests/test_notebooks.py checks.
"""

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent

CELLS = [
    ("md", """\
# The factory diagram: ports, systems and a short run

This notebook builds `scenarios/paper_factory.yaml` into one Drake `Diagram`
(`troca_drake.factory.build`), draws it, lists every robot's interface ports
and LeafSystems, and simulates 10 seconds.  Paths come from
`troca_drake.paths`, so it runs from any working directory."""),
    ("code", """\
import math
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from IPython.display import SVG, display
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, PortDataType

from troca_drake import factory, paths, simulation

scenario = simulation.load(paths.SCENARIOS / "paper_factory.yaml")
t0 = time.perf_counter()
fac = factory.build(scenario)
diagram = fac.diagram
print(f"{scenario.name}: {len(scenario.robots)} robots, {len(diagram.GetSystems())} systems, "
      f"built in {time.perf_counter() - t0:.2f} s")"""),
    ("md", """\
## The diagram

`simulation.write_diagram` writes `diagram.dot`, and `diagram.svg` where
Graphviz's `dot` is installed; without it we show the start of the DOT text."""),
    ("code", """\
tmp = Path(tempfile.mkdtemp(prefix="troca_diagram_"))
files = simulation.write_diagram(fac, tmp / "diagram.dot", max_depth=1)
svg = tmp / "diagram.svg"
if str(svg) in files and svg.exists():
    display(SVG(filename=str(svg)))
else:
    print("Graphviz `dot` not found; the first lines of the DOT text:")
    print("\\n".join((tmp / "diagram.dot").read_text().splitlines()[:25]))"""),
    ("md", """\
## Each robot's interface ports

The factory exports a robot's ports as `<robot>.<port>`.  A command input that
a controller drives is connected inside the diagram, not exported; it is
listed with the system that drives it."""),
    ("code", """\
def describe(port):
    if port.get_data_type() == PortDataType.kVectorValued:
        return f"vector[{port.size()}]"
    value = port.Allocate()
    try:
        held = type(value.get_value()).__name__
    except Exception:
        held = type(value).__name__
    return f"abstract (default {held})"

by_robot = defaultdict(list)
for i in range(diagram.num_input_ports()):
    port = diagram.get_input_port(i)
    robot, _, _ = port.get_name().partition(".")
    by_robot[robot].append(("input", port.get_name(), describe(port), "exported"))
for i in range(diagram.num_output_ports()):
    port = diagram.get_output_port(i)
    robot, _, _ = port.get_name().partition(".")
    by_robot[robot].append(("output", port.get_name(), describe(port), "exported"))
for name, hw in fac.robots.items():
    exported = {row[1] for row in by_robot[name]}
    for port_name, port in hw.inputs.items():
        full = f"{name}.{port_name}"
        if full not in exported:
            source = hw.command_sources.get(port_name)
            driver = source.get_system().get_name() if source is not None else "nothing"
            by_robot[name].append(("input", full, describe(port), f"driven by {driver}"))

for robot in sorted(by_robot):
    print(robot if robot in fac.robots else f"{robot} (fleet-wide)")
    for direction, name, kind, how in sorted(by_robot[robot]):
        print(f"  {direction:<6} {name:<28} {kind:<32} {how}")"""),
    ("md", "## LeafSystems per robot\n\nSystems named `<robot>.<role>` belong to that robot; the rest serve the fleet."),
    ("code", """\
def leaf_systems(system, prefix=""):
    for sub in system.GetSystems():
        if isinstance(sub, Diagram):
            yield from leaf_systems(sub, prefix + sub.get_name() + "/")
        else:
            yield prefix + sub.get_name(), type(sub).__name__

# The traces' log sinks have generated names: label them by what they log.
trace_of = {sink.get_name(): key for key, sink in fac.traces.items()}
systems = defaultdict(list)
for name, kind in leaf_systems(diagram):
    label = trace_of.get(name, name)
    if name in trace_of:
        kind = f"{kind} (trace {label})"
    owner = label.split(".", 1)[0] if label.split(".", 1)[0] in fac.robots else "(fleet)"
    systems[owner].append((name if name not in trace_of else f"[{label} log]", kind))
for owner in sorted(systems):
    print(f"{owner}: {len(systems[owner])} systems")
    for name, kind in sorted(systems[owner]):
        print(f"  {name:<36} {kind}")"""),
    ("md", "## Ten simulated seconds"),
    ("code", """\
simulator = Simulator(diagram)
context = simulator.get_mutable_context()
wall0 = time.perf_counter()
simulator.Initialize()
simulator.AdvanceTo(10.0)
wall = time.perf_counter() - wall0
print(f"simulated {context.get_time():.1f} s in {wall:.2f} s wall (real-time factor {context.get_time() / wall:.1f})")"""),
    ("code", """\
plant_context = fac.plant.GetMyContextFromRoot(context)
for name, hw in fac.robots.items():
    x, y, yaw = fac.plant.GetPositions(plant_context, hw.handles.base)
    battery = diagram.GetOutputPort(f"{name}.battery").Eval(context)[0]
    feedback = diagram.GetOutputPort(f"{name}.move_feedback").Eval(context)
    print(f"{name}: at ({x:6.2f}, {y:6.2f}) m, yaw {math.degrees(math.remainder(yaw, 2 * math.pi)):7.1f} deg, battery {100 * battery:5.1f} %, "
          f"last move #{feedback.request_id} {feedback.status}")"""),
]


def build_notebook():
    cells = []
    for kind, source in CELLS:
        cell = new_markdown_cell(source) if kind == "md" else new_code_cell(source)
        if kind == "code" and "by_robot = defaultdict" in source:
            cell.metadata["tags"] = ["ports"]
        cells.append(cell)
    nb = new_notebook(cells=cells)
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.metadata["language_info"] = {"name": "python"}
    return nb


if __name__ == "__main__":
    nb = build_notebook()
    nbformat.validate(nb)
    out = HERE / "diagram_analysis.ipynb"
    nbformat.write(nb, str(out))
    print(f"wrote {out}")
