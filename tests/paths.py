"""Where the tests find the shipped CommonRoad (NGSIM) files and the synthetic messy files, inside the repo."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMMONROAD_DIR = ROOT / "assets" / "data" / "commonroad"
TEST_DATA = ROOT / "tests" / "data"
