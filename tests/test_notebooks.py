"""Every notebook under notebooks/ runs top to bottom without an error.

Notebooks run with nbclient in the Jupyter kernel "python3", with the working
directory notebooks/ (as Jupyter would).  That kernel spec ships with
ipykernel (share/jupyter/kernels/python3 under the environment's prefix) and
launches `python`, which jupyter_client replaces by the running interpreter,
so the kernel sees the same environment as pytest.  CI needs only the test
extras installed in that environment: `pip install -e ".[test]"`.
"""

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel  # noqa: E402

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
KERNEL = "python3"
TIMEOUT = 300  # s per cell
# What the port-listing cell (tagged "ports") of each notebook must mention.
PORT_LISTING = {"diagram_analysis.ipynb": ("troca_1.move_to_position", "troca_1.battery")}


def _notebooks():
    return sorted(NOTEBOOKS.glob("*.ipynb"))


def _text(cell) -> str:
    parts = []
    for output in cell.get("outputs", []):
        if output.output_type == "stream":
            parts.append(output.text)
        elif "data" in output:
            parts.append(str(output.data.get("text/plain", "")))
    return "".join(parts)


def _errors(nb) -> list[str]:
    found = []
    for index, cell in enumerate(nb.cells):
        for output in cell.get("outputs", []):
            if output.output_type == "error":
                found.append(f"cell {index}: {output.ename}: {output.evalue}")
    return found


def test_there_are_notebooks():
    assert _notebooks(), f"no notebooks under {NOTEBOOKS}"


def test_kernel_is_installed():
    try:
        spec = KernelSpecManager().get_kernel_spec(KERNEL)
    except NoSuchKernel:
        pytest.fail(f"Jupyter kernel {KERNEL!r} not found; install ipykernel into this environment "
                    "(pip install -e '.[test]'), which ships the kernel spec")
    assert spec.language == "python"


@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.name)
def test_notebook_runs(path):
    nb = nbformat.read(str(path), as_version=4)
    client = nbclient.NotebookClient(nb, timeout=TIMEOUT, kernel_name=KERNEL, allow_errors=True,
                                     resources={"metadata": {"path": str(NOTEBOOKS)}})
    client.execute()
    errors = _errors(nb)
    assert not errors, f"{path.name}: " + "; ".join(errors)
    expected = PORT_LISTING.get(path.name)
    if expected:
        cells = [c for c in nb.cells if "ports" in c.get("metadata", {}).get("tags", [])]
        assert len(cells) == 1, f"{path.name}: expected one cell tagged 'ports', found {len(cells)}"
        text = _text(cells[0])
        for name in expected:
            assert name in text, f"{path.name}: the port listing does not mention {name}"
