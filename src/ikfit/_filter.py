"""Zero-lag low-pass filtering of marker trajectories: Winter's 2nd-order Butterworth, run forward
and backward (numpy only).

Coefficients (Winter, *Biomechanics and Motor Control of Human Movement*, 4th ed., sec. 3.4.4.3):
with ``C = (2**(1/n_passes) - 1)**(1/4)`` (0.802 for the two passes) and
``w = tan(pi fc / fs) / C``, ``K1 = sqrt(2) w``, ``K2 = w**2``, ``a0 = K2 / (1 + K1 + K2)``,
``a1 = 2 a0``, ``a2 = a0``, ``K3 = 2 a0 / K2``, ``b1 = -2 a0 + K3``, ``b2 = 1 - 2 a0 - K3``, and
``y[n] = a0 x[n] + a1 x[n-1] + a2 x[n-2] + b1 y[n-1] + b2 y[n-2]``. The correction ``C`` makes the
double pass (whose gain is the single pass's squared) -3 dB at ``fc`` itself; it is applied to the
pre-warped frequency, as Robertson & Dowling (2003) note it must be.

Edges: each run is extended by ``padlen`` samples of odd reflection (``2 x[0] - x[k]``), which
continues position and velocity through the edge, and each pass starts in the filter's steady
state for its first input (as if that value had been held forever). This is exactly what
``scipy.signal.filtfilt(b, a, x, padtype="odd", padlen=padlen)`` does.

Gaps: NaN samples stay NaN; every gap-free run of a marker is filtered on its own; runs shorter
than ``min_run`` samples (default three pad lengths) are returned unfiltered, since most of such
a run would be reflection.
"""

from __future__ import annotations

import math

import numpy as np

from ._errors import IkfitError
from ._markers import MarkerData

__all__ = [
    "butterworth_coefficients",
    "default_padlen",
    "filter_markers",
    "lowpass",
]

N_PASSES = 2


def butterworth_coefficients(cutoff_hz: float, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """``(b, a)`` of one pass, in scipy's convention (``a[0] = 1``, ``a[1:] = -(b1, b2)`` of
    Winter's recursion), corrected so that the forward-backward pair is -3 dB at ``cutoff_hz``."""
    if not (np.isfinite(rate) and rate > 0):
        raise IkfitError(f"filter: rate must be positive, got {rate}")
    if not (np.isfinite(cutoff_hz) and 0 < cutoff_hz):
        raise IkfitError(f"filter: cutoff must be positive, got {cutoff_hz} Hz")
    c = (2.0 ** (1.0 / N_PASSES) - 1.0) ** 0.25
    warped = math.tan(math.pi * cutoff_hz / rate)
    # The corrected cutoff must stay below Nyquist: tan(pi fc' / fs) = w, fc' < fs / 2.
    if not cutoff_hz < rate / 2 or not math.atan(warped / c) < math.pi / 2 * 0.999:
        raise IkfitError(
            f"filter: cutoff {cutoff_hz} Hz is too close to the Nyquist frequency {rate / 2} Hz"
        )
    w = warped / c
    k1, k2 = math.sqrt(2.0) * w, w * w
    a0 = k2 / (1.0 + k1 + k2)
    k3 = 2.0 * a0 / k2
    b1 = -2.0 * a0 + k3
    b2 = 1.0 - 2.0 * a0 - k3
    return np.array([a0, 2.0 * a0, a0]), np.array([1.0, -b1, -b2])


def default_padlen(cutoff_hz: float, rate: float) -> int:
    """One period of the cutoff in samples (the impulse response has died out by then), at least
    9 (scipy's ``3 * max(len(a), len(b))``)."""
    return max(9, int(math.ceil(rate / cutoff_hz)))


def _one_pass(x: np.ndarray, b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Winter's recursion along axis 0 of ``x`` (n, k), starting in the steady state of x[0]."""
    y = np.empty_like(x)
    x1 = x2 = x[0]
    y1 = y2 = x[0]  # DC gain is 1: a constant input gives the same constant output
    b0, b1, b2 = b
    _, a1, a2 = a
    for n in range(x.shape[0]):
        xn = x[n]
        yn = b0 * xn + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
        y[n] = yn
        x2, x1 = x1, xn
        y2, y1 = y1, yn
    return y


def _filtfilt(x: np.ndarray, b: np.ndarray, a: np.ndarray, padlen: int) -> np.ndarray:
    """Forward-backward pass over a gap-free block (n, k), odd-reflection padded."""
    if padlen:
        head = 2.0 * x[0] - x[padlen:0:-1]
        tail = 2.0 * x[-1] - x[-2 : -padlen - 2 : -1]
        ext = np.concatenate([head, x, tail])
    else:
        ext = x
    y = _one_pass(ext, b, a)
    y = _one_pass(y[::-1], b, a)[::-1]
    return y[padlen : padlen + x.shape[0]] if padlen else y


def _runs(valid: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of each run of True in a 1-D bool array."""
    v = np.concatenate([[False], valid, [False]]).astype(np.int8)
    d = np.diff(v)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def lowpass(
    positions: np.ndarray,
    rate: float,
    cutoff_hz: float = 6.0,
    *,
    padlen: int | None = None,
    min_run: int | None = None,
) -> np.ndarray:
    """Zero-lag low-pass of trajectories ``(frames, ...)`` along axis 0 (e.g. frames x markers x
    3); returns a new array of the same shape, NaN where the input is NaN.

    ``cutoff_hz`` is the -3 dB frequency of the whole (two-pass) filter; 6 Hz is the usual
    choice for walking marker data (Winter's residual analysis gives 4-7 Hz for the leg markers).
    ``padlen`` samples of odd reflection at each end of a run (default :func:`default_padlen`);
    runs with fewer than ``min_run`` samples (default ``3 * padlen``) are left as they are.
    A marker's columns are grouped by where they are valid, so x, y and z share their runs.
    """
    x = np.asarray(positions, dtype=float)
    if x.ndim < 1 or x.shape[0] == 0:
        return x.copy()
    b, a = butterworth_coefficients(cutoff_hz, rate)
    padlen = default_padlen(cutoff_hz, rate) if padlen is None else int(padlen)
    min_run = 3 * padlen if min_run is None else int(min_run)
    if padlen < 0:
        raise IkfitError(f"filter: padlen must be >= 0, got {padlen}")
    min_run = max(min_run, padlen + 1)  # odd reflection needs padlen + 1 samples
    flat = x.reshape(x.shape[0], -1)
    out = flat.copy()
    valid = np.isfinite(flat)
    # Columns with the same validity pattern (a marker's x, y, z) are filtered together.
    patterns: dict[bytes, list[int]] = {}
    for k in range(flat.shape[1]):
        patterns.setdefault(np.packbits(valid[:, k]).tobytes(), []).append(k)
    for cols in patterns.values():
        for start, stop in _runs(valid[:, cols[0]]):
            if stop - start >= min_run:
                out[start:stop, cols] = _filtfilt(flat[start:stop, cols], b, a, padlen)
    return out.reshape(x.shape)


def filter_markers(
    data: MarkerData, cutoff_hz: float = 6.0, *, padlen: int | None = None
) -> MarkerData:
    """:func:`lowpass` of a MarkerData's positions at its own rate."""
    return data.replace(positions=lowpass(data.positions, data.rate, cutoff_hz, padlen=padlen))
