"""Where the repository's data lives (models, scenarios)."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
SCENARIOS = ROOT / "scenarios"
MIR100_URDF = MODELS / "mir100" / "mir100.urdf"
UR5_URDF = MODELS / "ur5" / "ur5.urdf"
