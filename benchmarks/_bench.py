"""What every benchmark script shares and that runs against any ikfit commit (no ikfit import):
where the real captures are, and the header each script prints."""

from __future__ import annotations

import os
import platform
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("IKFIT_SHARED_DATA", ROOT.parent / "shared" / "data"))


def start(command: str) -> None:
    """Stop unless the real captures are there; print the machine and the command run."""
    if not DATA.is_dir():
        sys.exit(f"real data not found at {DATA}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores; python "
          f"{platform.python_version()}; command: python benchmarks/{command}")  # fmt: skip
