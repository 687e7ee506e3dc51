"""Makes ``examples/`` and ``benchmarks/`` importable, as when the scripts are run from the repository root."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
for folder in ("examples", "benchmarks"):
    if str(ROOT / folder) not in sys.path:
        sys.path.insert(0, str(ROOT / folder))
