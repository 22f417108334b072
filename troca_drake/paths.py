"""Where the repository's data lives (models, scenarios).

troca-drake runs from its repository (`pip install -e .`, as the README says):
the model files and scenarios are read from the checkout, not from the
installed package.
"""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
SCENARIOS = ROOT / "scenarios"
MIR100_URDF = MODELS / "mir100" / "mir100.urdf"
UR5_URDF = MODELS / "ur5" / "ur5.urdf"


def scenario(name_or_path) -> Path:
    """A scenario file: the path as given when it exists, else scenarios/<name>.yaml."""
    path = Path(name_or_path)
    return path if path.exists() else SCENARIOS / f"{name_or_path}.yaml"


if not MIR100_URDF.exists():  # a non-editable install copies the package without models/
    raise ImportError(f"troca_drake cannot find its robot models at {MODELS}: install it from the "
                      "repository in editable mode (pip install -e .)")
