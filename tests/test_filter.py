"""Winter's zero-lag Butterworth against scipy, its gain, and its handling of gaps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ikfit._demo import demo_markers
from ikfit._errors import IkfitError
from ikfit._filter import butterworth_coefficients, default_padlen, filter_markers, lowpass

signal = pytest.importorskip("scipy.signal")


def _scipy_equivalent(cutoff, rate):
    """scipy's design for the same filter: the double-pass correction moved into Wn."""
    c = (2**0.5 - 1) ** 0.25
    wn = rate / math.pi * math.atan(math.tan(math.pi * cutoff / rate) / c)
    return signal.butter(2, wn, fs=rate)


@settings(max_examples=25, deadline=None)
@given(
    rate=st.sampled_from([50.0, 60.0, 100.0, 120.0, 200.0, 1000.0]),
    cutoff=st.floats(2.0, 20.0),
    seed=st.integers(0, 2**16),
)
def test_coefficients_and_output_match_scipy_filtfilt(rate, cutoff, seed):
    b, a = butterworth_coefficients(cutoff, rate)
    bs, as_ = _scipy_equivalent(cutoff, rate)
    assert np.allclose(b, bs, rtol=1e-10, atol=0) and np.allclose(a, as_, rtol=1e-10, atol=1e-14)
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.normal(size=(2000, 2, 3)), axis=0) + 100.0  # random walks, mm-like
    pad = default_padlen(cutoff, rate)
    mine = lowpass(x, rate, cutoff)
    ref = signal.filtfilt(bs, as_, x, axis=0, padtype="odd", padlen=pad)
    assert np.max(np.abs(mine - ref)) <= 1e-6 * np.max(np.abs(ref))
    ref9 = signal.filtfilt(bs, as_, x, axis=0, padtype="odd", padlen=9)
    assert np.max(np.abs(lowpass(x, rate, cutoff, padlen=9) - ref9)) <= 1e-6 * np.max(np.abs(ref9))


def _double_pass_gain(f, fc, rate):
    b, a = butterworth_coefficients(fc, rate)
    z = np.exp(-1j * 2 * np.pi * f / rate)
    return abs(np.polyval(b[::-1], z) / np.polyval(a[::-1], z)) ** 2


def test_gain_is_minus_3_db_at_the_cutoff_and_phase_is_zero():
    rate, fc = 60.0, 6.0
    assert math.isclose(_double_pass_gain(fc, fc, rate), 1 / math.sqrt(2), rel_tol=1e-12)
    assert math.isclose(_double_pass_gain(0.0, fc, rate), 1.0, rel_tol=1e-12)
    assert _double_pass_gain(20.0, fc, rate) < 0.01
    t = np.arange(6000) / rate
    for f in (0.5, 3.0, fc, 12.0, 20.0):
        y = lowpass(np.sin(2 * np.pi * f * t), rate, fc)
        mid = slice(1000, -1000)
        # Zero lag: away from the ends the output is the input times the real gain |H|^2,
        # in phase at every frequency.
        expect = _double_pass_gain(f, fc, rate) * np.sin(2 * np.pi * f * t[mid])
        assert np.max(np.abs(y[mid] - expect)) < 1e-9


def test_constants_pass_unchanged_edges_included():
    x = np.full((50, 4), 123.4)
    assert np.allclose(lowpass(x, 100.0, 6.0), 123.4, rtol=0, atol=1e-9)


def test_gaps_stay_nan_and_each_run_is_filtered_alone():
    data, _ = demo_markers()
    p = data.positions.copy()
    p[100:120, 3] = np.nan  # a 20-frame gap in RTHI
    p[0:5, 4] = np.nan  # RKNE missing at the start...
    p[40:50, 4] = np.nan  # ...and a short 5..40 run (35 samples, kept: >= 30)
    p[200:292, 5] = np.nan  # LANK: an 8-sample run 292..300 at the end, left unfiltered
    p[260:262, 6] = np.nan  # RANK: a run 262..300 (38 samples)
    p[250:260, 7] = np.nan
    p[270:300, 7] = np.nan  # LTOE: a 10-sample run 260..270, too short: left unfiltered
    out = lowpass(p, data.rate)
    assert np.array_equal(np.isnan(out), np.isnan(p))
    # A run filtered on its own equals the whole-array result on that run.
    for m, (s, e) in ((3, (0, 100)), (3, (120, 300)), (4, (5, 40)), (6, (262, 300))):
        alone = lowpass(p[s:e, m], data.rate)
        assert np.allclose(out[s:e, m], alone, rtol=0, atol=1e-12)
        assert not np.allclose(out[s:e, m], p[s:e, m])  # and it was filtered
    assert np.array_equal(out[260:270, 7], p[260:270, 7])  # too short: untouched
    assert np.array_equal(out[292:, 5], p[292:, 5])
    assert default_padlen(6.0, 60.0) == 10  # so min_run defaults to 30 samples


def test_white_noise_is_reduced_as_the_frequency_response_says():
    rate, fc, sigma = 60.0, 6.0, 2.0
    noise = np.random.default_rng(5).normal(scale=sigma, size=(20000, 3))
    out = lowpass(noise, rate, fc)
    # Output power of white noise through the double pass: sigma^2 x mean of |H|^4 over the band.
    f = np.linspace(0.0, rate / 2, 200001)
    expect = sigma * math.sqrt(np.mean(_double_pass_gain(f, fc, rate) ** 2))
    assert abs(np.std(out[100:-100]) - expect) < 0.02 * expect
    assert expect < 0.5 * sigma


def test_filter_markers_keeps_slow_motion_and_metadata():
    clean, _ = demo_markers(noise_mm=0.0)
    out = filter_markers(clean)
    assert out.rate == clean.rate and out.names == clean.names and out.unit == clean.unit
    # Lab x and y of the shoulders, hips and knees: slow, smooth gait motion is kept to 0.2 mm.
    # (The demo's vertical has kinks where the supporting foot changes: a 6 Hz filter rounds
    # those off by several mm, as it would a real heel strike.)
    d = out.positions[:, :6, :2] - clean.positions[:, :6, :2]
    assert np.sqrt(np.mean(d**2)) < 0.2


def test_bad_settings_are_errors():
    with pytest.raises(IkfitError, match="Nyquist"):
        lowpass(np.zeros((100, 3)), 10.0, 6.0)
    with pytest.raises(IkfitError, match="positive"):
        lowpass(np.zeros((100, 3)), 60.0, 0.0)
    with pytest.raises(IkfitError, match="positive"):
        lowpass(np.zeros((100, 3)), -1.0, 6.0)
