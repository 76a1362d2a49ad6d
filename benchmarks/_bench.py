"""What every benchmark script shares and that runs against any ikfit commit (ikfit imported only
where a function needs it): where the real captures are, the header each script prints, and the
shared CMU walk in centimetres."""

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


def cmu_walk(frames: int | None = None):
    """The shared CMU walk (``cmu_131_01.bvh``, 994 frames at 120 Hz) in real centimetres: CMU's
    length unit is ~5.64 cm, so the skeleton's offsets and the root's positions are scaled by it.
    Returns (skeleton, motion (frames, channels), frame time); ``frames``: only the first ones."""
    import ikfit

    bvh = ikfit.read_bvh(DATA / "bvh" / "cmu_131_01.bvh", unit="cm")
    sk = bvh.skeleton.with_offsets(bvh.skeleton.offsets * 5.64)
    q = bvh.motion[:frames].copy()
    pos = [k for k, (_, c) in enumerate(sk.channel_labels()) if c.endswith("position")]
    q[:, pos] *= 5.64
    return sk, q, bvh.frame_time
