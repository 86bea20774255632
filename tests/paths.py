"""Where the tests find the shared CommonRoad data: $TRAJPRED_COMMONROAD_DIR, ../shared next to the repo, or /work/shared."""

import os
from pathlib import Path

_CANDIDATES = [
    os.environ.get("TRAJPRED_COMMONROAD_DIR", ""),
    str(Path(__file__).resolve().parents[2] / "shared" / "data" / "commonroad"),
    "/work/shared/data/commonroad",
]
COMMONROAD_DIR = next((Path(c) for c in _CANDIDATES if c and Path(c).is_dir()), Path(_CANDIDATES[1]))
