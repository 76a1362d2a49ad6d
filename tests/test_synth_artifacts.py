"""Synthetic artefacts: sizes in mm as stated, reproducible by seed, shaped as documented."""

from __future__ import annotations

import numpy as np
import pytest

from ikfit._demo import demo_channels
from ikfit._errors import IkfitError
from ikfit._fit.analytic import PAPER_MARKERS
from ikfit._gaps_swaps import Swap, detect_swaps, gap_report
from ikfit._kinematics import MarkerModel, model_markers_batch
from ikfit._metrics import joint_rotations
from ikfit._presets import paper_skeleton
from ikfit._synth_artifacts import (
    drop_gaps,
    misplace_offsets,
    soft_tissue_artifact,
    swap_markers,
    white_noise,
)

MM_PER_IN = 25.4


@pytest.fixture(scope="module")
def walk():
    sk = paper_skeleton()
    q = demo_channels(sk)
    clean = model_markers_batch(MarkerModel.build(sk, list(PAPER_MARKERS)), q)
    return sk, q, clean


def test_soft_tissue_is_zero_at_rest_and_sized_as_stated(walk):
    sk, q, _ = walk
    rest = np.repeat(sk.zero_frame()[None], 3, 0)
    assert np.allclose(soft_tissue_artifact(sk, rest, PAPER_MARKERS, mm_per_unit=MM_PER_IN), 0)
    # Only the left knee flexes, 0..90 degrees: LKNE moves by A * 2 sin(theta / 2), others not.
    theta = np.linspace(0.0, 90.0, 31)
    bent = np.repeat(sk.zero_frame()[None], theta.size, 0)
    bent[:, sk.channel_index("Left Shin", "Xrotation")] = theta
    d = soft_tissue_artifact(sk, bent, PAPER_MARKERS, amplitude_mm=15.0, mm_per_unit=MM_PER_IN)
    length_mm = np.linalg.norm(d, axis=-1) * MM_PER_IN
    k = [m.name for m in PAPER_MARKERS].index("LKNE")
    assert np.allclose(length_mm[:, k], 15.0 * 2 * np.sin(np.radians(theta) / 2))
    assert np.isclose(length_mm[20, k], 15.0)  # 60 degrees: exactly the amplitude
    assert np.allclose(np.delete(length_mm, k, axis=1), 0.0)


def test_soft_tissue_rides_with_its_segment(walk):
    sk, q, _ = walk
    d = soft_tissue_artifact(sk, q, PAPER_MARKERS, mm_per_unit=MM_PER_IN, seed=3)
    turned = q.copy()
    turned[:, sk.channel_index("Hip", "Yrotation")] += 90.0  # the whole figure turns
    d2 = soft_tissue_artifact(sk, turned, PAPER_MARKERS, mm_per_unit=MM_PER_IN, seed=3)
    rot = joint_rotations(sk, q)
    rot2 = joint_rotations(sk, turned)
    for m, mk in enumerate(PAPER_MARKERS):
        j = sk.index(mk.joint)
        local = np.einsum("fji,fj->fi", rot[:, j], d[:, m])
        local2 = np.einsum("fji,fj->fi", rot2[:, j], d2[:, m])
        assert np.allclose(local, local2)  # same displacement in the segment's frame
    assert not np.allclose(d, d2)  # but not in the world
    # Reproducible by seed, different across seeds; the walk gives 0-25 mm.
    assert np.array_equal(d, soft_tissue_artifact(sk, q, PAPER_MARKERS, mm_per_unit=25.4, seed=3))
    assert not np.allclose(d, soft_tissue_artifact(sk, q, PAPER_MARKERS, mm_per_unit=25.4))
    mm = np.linalg.norm(d, axis=-1) * MM_PER_IN
    assert 5.0 < mm.max() < 40.0


def test_soft_tissue_amplitude_per_joint(walk):
    sk, q, _ = walk
    d = soft_tissue_artifact(
        sk, q, PAPER_MARKERS, amplitude_mm={"Left Shin": 20.0}, mm_per_unit=MM_PER_IN
    )
    names = [m.name for m in PAPER_MARKERS]
    moved = np.abs(d).max(axis=(0, 2)) > 0
    assert [n for n, f in zip(names, moved, strict=True) if f] == ["LKNE"]
    with pytest.raises(IkfitError, match="mm_per_unit"):
        soft_tissue_artifact(sk, q, PAPER_MARKERS, mm_per_unit=0.0)


def test_white_noise(walk):
    _, _, clean = walk
    p = clean.copy()
    p[10:20, 3] = np.nan
    noisy = white_noise(p, 1.5, mm_per_unit=MM_PER_IN, seed=1)
    diff_mm = (noisy - p) * MM_PER_IN
    assert np.isnan(noisy[10:20, 3]).all()
    assert abs(np.nanstd(diff_mm) - 1.5) < 0.05 and abs(np.nanmean(diff_mm)) < 0.05
    assert np.array_equal(noisy, white_noise(p, 1.5, mm_per_unit=MM_PER_IN, seed=1), equal_nan=True)


@pytest.mark.parametrize("fraction", [0.02, 0.1, 0.3])
def test_gaps_exact_count_and_run_lengths(walk, fraction):
    _, _, clean = walk
    out = drop_gaps(clean, fraction, run_frames=(5, 30), seed=4)
    missing = np.isnan(out).all(axis=2)
    assert np.isnan(out).any(axis=2).sum() == missing.sum()  # whole markers go missing
    assert missing.sum() == round(fraction * clean.shape[0] * clean.shape[1])
    rep = gap_report(out, [m.name for m in PAPER_MARKERS], 60.0)
    lengths = [g[1] for gs in rep.gaps for g in gs]
    assert min(lengths) >= 5 and max(lengths) <= 30
    assert np.array_equal(out[~missing], clean[~missing])
    assert np.array_equal(out, drop_gaps(clean, fraction, seed=4), equal_nan=True)
    assert np.isfinite(clean).all()


def test_gaps_that_cannot_fit_are_an_error():
    with pytest.raises(IkfitError, match="do not fit"):  # 5 + 1 + 5 frames > 10
        drop_gaps(np.zeros((10, 1, 3)), 0.99, run_frames=(5, 5))
    with pytest.raises(IkfitError, match="cannot make 9"):  # 9 is no sum of 5s
        drop_gaps(np.zeros((10, 1, 3)), 0.9, run_frames=(5, 5))


def test_a_synthetic_swap_is_what_detect_swaps_finds(walk):
    _, _, clean = walk
    names = [m.name for m in PAPER_MARKERS]
    p = swap_markers(clean, names.index("LKNE"), names.index("RKNE"), 100, 141)
    assert np.array_equal(p[100:141, names.index("LKNE")], clean[100:141, names.index("RKNE")])
    assert detect_swaps(names, p, 60.0, unit="in") == [Swap("LKNE", "RKNE", 100, 141)]


def test_misplaced_offsets_move_exactly_the_distance():
    moved = misplace_offsets(PAPER_MARKERS, 10.0, mm_per_unit=MM_PER_IN, seed=9)
    d = np.array(
        [np.subtract(b.offset, a.offset) for a, b in zip(PAPER_MARKERS, moved, strict=True)]
    )
    assert np.allclose(np.linalg.norm(d, axis=1) * MM_PER_IN, 10.0)
    assert np.linalg.matrix_rank(d) == 3  # random directions, not one shared shift
    assert [(m.name, m.joint, m.weight) for m in moved] == [
        (m.name, m.joint, m.weight) for m in PAPER_MARKERS
    ]
    assert moved == misplace_offsets(PAPER_MARKERS, 10.0, mm_per_unit=MM_PER_IN, seed=9)
    assert moved != misplace_offsets(PAPER_MARKERS, 10.0, mm_per_unit=MM_PER_IN, seed=8)
