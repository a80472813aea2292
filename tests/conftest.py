"""Shared test set-up: stage scripts' helpers (stages/layout.py) are importable."""

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "stages"))

# KISS-ICP reads kiss_icp_* variables over its config; tests must not inherit any.
for _name in [n for n in os.environ if n.lower().startswith("kiss_icp_")]:
    del os.environ[_name]
