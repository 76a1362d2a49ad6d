"""The end-of-run summary a user reads (``format_summary``)."""

from __future__ import annotations

import numpy as np

from .inputs import few
from .runner import RunResult


def format_summary(r: RunResult) -> str:
    """The end-of-run summary a user reads: frames, rate, method, RMS/max, worst markers..."""
    f = r.fit
    first = r.capture.first_frame  # frames are said by the file's numbers: fit frame 0 is this
    lines = [
        f"input      {r.input if r.input else r.capture.source}"
        f"  ({r.capture.meta.get('format', 'data')}, {r.capture.n_markers} markers, {r.capture.unit}, "
        f"{r.prepared.up.upper()} up)",
        *([f"preset     chosen automatically: {r.chosen.describe()}"] if r.chosen else []),
        *_up_lines(r),
        f"config     {r.config.name or r.config.path}  ({len(r.prepared.model.names)} markers used, "
        f"skeleton {len(r.skeleton.joint_names)} joints, {r.skeleton.unit})",
        *([f"subject    {r.calibration}"] if r.calibration else []),
        f"frames     {f.n_frames} at {r.rate:g} Hz ({f.n_frames / r.rate:.2f} s), "
        f"{first}-{first + f.n_frames - 1} as the file numbers them, here and in the checks",
        f"method     {f.method}",
        f"marker RMS {f.rms_mm():.2f} mm   max {f.max_mm():.2f} mm",
        "worst      " + ", ".join(f"{n} {v:.2f} mm" for n, v in f.worst_markers(3)),
    ]
    sparse = ~f.fitted
    bad = np.flatnonzero(~f.converged & ~sparse)
    lines.append(
        f"not converged  {bad.size} of {f.n_frames - int(sparse.sum())} fitted frames"
        + (f" (first: {few((first + bad).tolist(), 8)})" if bad.size else "")
        + (
            f"; {len(f.retried)} retried from a fresh start"
            if f.retried is not None and len(f.retried)
            else ""
        )  # fmt: skip
    )
    if sparse.any():
        lines.append(f"held       {int(sparse.sum())} frames with fewer than 3 markers (first: "
                     f"{few((first + np.flatnonzero(sparse)).tolist(), 4)}): not fitted, the pose "
                     "interpolated")  # fmt: skip
    p = r.prepared
    if p.jumps is not None:
        swaps = ", ".join(f"{s.a}/{s.b} frames {first + s.start}-{first + s.stop - 1}"
                          for s in p.swaps)  # fmt: skip
        lines.append(f"left out  {int(p.jumps.sum())} jump samples"
                     + (f", swaps: {swaps}" if p.swaps else ", no label swaps"))
    if p.lowpass_hz:
        lines.append(f"low-pass   {p.lowpass_hz:g} Hz (zero-lag Butterworth)")
    lines.extend(quality_lines(r))
    hits = f.limit_hits()
    if hits:
        n = int(f.at_limit.any(axis=1).sum())
        shown = ", ".join(f"{j} {c} ({len(fr)})" for j, c, fr in hits[:4])
        lines.append(f"at a limit {n} frames: {shown}" + (", ..." if len(hits) > 4 else ""))
    else:
        lines.append("at a limit 0 frames")
    if r.prepared.missing:
        lines.append(f"missing    {', '.join(r.prepared.missing)} (left out of the fit)")
    if r.output is not None:
        lines.append(f"wrote      {r.output}")
    lines.extend(f"check      {c}" for c in r.checks)
    lines.append("verdict    " + ("IMPLAUSIBLE: " + "; ".join(r.problems) if not r.ok else
                                  f"ok, {len(r.checks)} check{'s' * (len(r.checks) > 1)} above"
                                  if r.checks else "ok"))  # fmt: skip
    # "compiling": what making the run's programs ready took (tracing, lowering, XLA's compile
    # or a cache load: JAX's own spans; a calibration's programs included, and the fit's scan is
    # often made by calibration already), not running them; the fit's own "compile" likewise;
    # frames/s after the first chunk only where later chunks ran
    steady = "" if f.steady_fps is None else f"; {f.steady_fps:,.0f} frames/s after compilation"
    lines.append(
        f"wall time  {r.seconds:.2f} s, compiling {r.compile_seconds:.2f} s (fit "
        f"{f.seconds:.2f} s, of which compile {f.compile_seconds:.2f} s{steady})"
    )
    return "\n".join(lines)


def _up_lines(r: RunResult) -> list[str]:
    """A line when the markers overruled the format's up-axis convention (a TRC is Y up by
    convention, but a lab's Z-up export says so only through its markers)."""
    guess, convention = r.prepared.up_guess, r.capture.meta.get("up_convention")
    if guess is None or convention is None or guess.axis == convention:
        return []
    fmt = str(r.capture.meta.get("format", "the file")).upper()
    return [f"up axis    {guess.axis.upper()}, from the markers ({guess.detail}), not "
            f"{convention.upper()} as {fmt}'s convention has it; --up or [input] up to say "
            "otherwise"]  # fmt: skip


def quality_lines(r: RunResult) -> list[str]:
    """The summary's lines for the two problems (measured once, in ``run``)."""
    out = [] if r.legs is None else ["legs       " + r.legs.describe(r.capture.first_frame)]
    return out + ["rotations  " + r.rotations.describe()]
