"""Where the tests find the repository's files."""
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]      # the repository
SCENES = ROOT / "scenes"
SUPPORT = ROOT / "tests" / "support"
