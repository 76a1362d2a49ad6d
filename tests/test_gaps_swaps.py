"""Jumps, swapped labels and gaps in marker trajectories."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ikfit._demo import demo_markers
from ikfit._errors import IkfitError
from ikfit._gaps_swaps import (
    Swap,
    apply_swaps,
    candidate_pairs,
    detect_jumps,
    detect_swaps,
    gap_report,
    mask_flagged,
    rigid_partners,
)


@pytest.fixture(scope="module")
def demo():
    return demo_markers()[0]


def _read(path):
    from ikfit.io._detect import read_markers

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return read_markers(path)


REAL = [
    "c3d/motion-analysis_helen-hayes_walk1.c3d",
    "c3d/vicon-nexus_pycgm2-cgm24_walking01.c3d",
    "c3d/vicon370_gait-raw.c3d",
    "opensim-gait2354/subject01_walk1.trc",
    "opensim-gait2354/subject01_static.trc",
]


# -- jumps --------------------------------------------------------------------------------------


def test_clean_demo_has_no_jumps(demo):
    assert not detect_jumps(demo.positions, demo.rate).any()


@pytest.mark.parametrize("marker", ["LKNE", "RANK", "LTOE", "RSHO"])
@pytest.mark.parametrize("frame", [2, 57, 150, 297])
def test_a_40_mm_jump_in_one_frame_is_flagged_exactly_there(demo, marker, frame):
    p = demo.positions.copy()
    m = demo.names.index(marker)
    direction = np.random.default_rng(frame).normal(size=3)
    p[frame, m] += 40.0 * direction / np.linalg.norm(direction)
    flags = detect_jumps(p, demo.rate)
    assert np.argwhere(flags).tolist() == [[frame, m]]


@pytest.mark.parametrize("length", [1, 2, 3])
def test_short_bursts_are_flagged_whole(demo, length):
    p = demo.positions.copy()
    m = demo.names.index("RKNE")
    p[120 : 120 + length, m] += np.array([0.0, 30.0, 30.0])
    flags = detect_jumps(p, demo.rate)
    assert np.argwhere(flags).tolist() == [[f, m] for f in range(120, 120 + length)]


def test_jumps_beside_gaps_and_units(demo):
    p = demo.positions.copy()
    p[100:110, 2] = np.nan  # a gap: no flags in it, and none at its edges
    p[200, 2] += 40.0
    flags = detect_jumps(p, demo.rate)
    assert np.argwhere(flags).tolist() == [[200, 2]]
    # The same data in metres: the gate is physical, the answer the same.
    assert np.array_equal(detect_jumps(p / 1000.0, demo.rate, unit="m"), flags)
    # A 20 mm jump at 60 frames/s (72 m/s^2) is under the 100 m/s^2 gate; a lower gate sees it.
    q = demo.positions.copy()
    q[150, 0] += np.array([20.0, 0.0, 0.0])
    assert not detect_jumps(q, demo.rate).any()
    assert np.argwhere(detect_jumps(q, demo.rate, accel_gate=50.0)).tolist() == [[150, 0]]


def test_noise_raises_the_gate(demo):
    # 1 mm noise at 600 frames/s: second differences of ~ sqrt(6) * 1 mm * 600^2 = 880 m/s^2.
    rng = np.random.default_rng(0)
    t = np.arange(3000) / 600.0
    p = np.stack([np.stack([np.sin(t), np.cos(t), t], -1) * 100.0] * 2, axis=1)
    p = p + rng.normal(scale=1.0, size=p.shape)
    assert detect_jumps(p, 600.0).sum() == 0
    assert detect_jumps(p, 600.0, mad_k=0.0).sum() > 100  # the fixed gate alone flags noise
    p[1500, 1] += 40.0
    assert np.argwhere(detect_jumps(p, 600.0)).tolist() == [[1500, 1]]


def test_a_fast_motion_is_not_a_jump_and_a_jump_in_it_is(demo):
    """The demo walk played twice as fast (every second frame at 60 frames/s; the feet's
    accelerations reach 279 m/s^2). Judged on their own tracks alone, 43 of its samples read as
    jumps; judged against their partners too (the toe against the ankle, the knee against the
    thigh), none do. A 40 mm jump of its fastest marker, a toe, is found exactly there: on its
    own track the toe's motion had raised the noise gate to ~390 m/s^2 and hid it (the pair's
    noise sets that gate now)."""
    p = demo.positions[::2].copy()
    accel = np.linalg.norm(np.diff(p, 2, axis=0), axis=-1) * 1e-3 * demo.rate**2
    assert accel.max() > 2.5 * 100.0
    assert not detect_jumps(p, demo.rate).any()
    m = demo.names.index("RTOE")
    p[70, m] += 40.0 * np.array([0.6, 0.0, 0.8])
    assert np.argwhere(detect_jumps(p, demo.rate)).tolist() == [[70, m]]


def test_rigid_partners_are_markers_on_the_same_body():
    """Three markers on a body turning at 12 rad/s and swinging (accelerations to ~270 m/s^2) and
    a fourth moving on its own: each body marker's partner is another body marker, and the
    fourth's is one of them (the least accelerating offset); nothing of the body is a jump, a 30
    mm jump of one of its markers is."""
    t = np.arange(400) / 120.0
    angle = 12.0 * t
    rot = np.stack([np.stack([np.cos(angle), -np.sin(angle), 0 * t], -1),
                    np.stack([np.sin(angle), np.cos(angle), 0 * t], -1),
                    np.stack([0 * t, 0 * t, 1 + 0 * t], -1)], axis=1)  # fmt: skip
    body = np.array([[60.0, 0.0, 0.0], [0.0, 80.0, 10.0], [-50.0, -30.0, 40.0]])
    centre = np.stack([300.0 * np.sin(30.0 * t), 0 * t, 1000.0 + 0 * t], -1)
    p = np.einsum("fij,mj->fmi", rot, body) + centre[:, None]
    other = np.stack([500.0 + 0 * t, 200.0 * np.cos(3.0 * t), 900.0 + 100.0 * np.sin(5.0 * t)], -1)
    p = np.concatenate([p, other[:, None]], axis=1)
    p = p + np.random.default_rng(0).normal(scale=0.5, size=p.shape)
    partners = rigid_partners(p)
    assert all(partners[m] in (0, 1, 2) and partners[m] != m for m in range(3))
    assert partners[3] in (0, 1, 2)
    assert np.linalg.norm(np.diff(p[:, :3], 2, axis=0), axis=-1).max() * 1e-3 * 120.0**2 > 250.0
    assert not detect_jumps(p, 120.0).any()
    p[200, 1] += np.array([0.0, 0.0, 30.0])
    assert np.argwhere(detect_jumps(p, 120.0)).tolist() == [[200, 1]]


def test_real_captures(data_dir):
    """Clean captures give nothing, except two tracking glitches in the Vicon Nexus walk that
    can be seen by eye: LTOE frame 57 (forward velocity -23, +0.3, -17 mm/frame) and RTOE frames
    218-219 (a sideways kink of 9 mm and back).

    A regression pin: the three samples are the gate's own output at d13bd57, confirmed by eye,
    not derived. No simpler measure separates them from the toes' fast swing (a sample's
    distance from a local quadratic through its neighbours ranks LTOE frame 277, a clean toe-off,
    between them)."""
    for rel in REAL:
        d = _read(data_dir / rel)
        got = [(int(f), d.names[m]) for f, m in np.argwhere(detect_jumps(d.positions, d.rate))]
        if "vicon-nexus" in rel:
            assert got == [(57, "LTOE"), (218, "RTOE"), (219, "RTOE")]
        else:
            assert got == [], rel


def test_mask_flagged(demo):
    flags = np.zeros(demo.positions.shape[:2], dtype=bool)
    flags[[3, 5], [1, 2]] = True
    out = mask_flagged(demo.positions, flags)
    assert np.isnan(out[3, 1]).all() and np.isnan(out[5, 2]).all()
    assert np.isfinite(out).all(axis=2).sum() == flags.size - 2
    assert np.isfinite(demo.positions).all()  # the input is not changed
    with pytest.raises(IkfitError, match="flags"):
        mask_flagged(demo.positions, flags[:-1])


# -- swaps --------------------------------------------------------------------------------------


def test_candidate_pairs_by_name_and_neighbour(demo):
    names = ["LKNE", "RKNE", "L.Knee", "R.Knee", "Left Toe", "Right Toe", "SACR", "LASI"]
    assert candidate_pairs(names) == [(0, 1), (2, 3), (4, 5)]
    pairs = candidate_pairs(demo.names, demo.positions)
    by_name = {(demo.names[a], demo.names[b]) for a, b in pairs}
    assert {("LSHO", "RSHO"), ("LTHI", "RTHI"), ("LKNE", "RKNE"), ("LTOE", "RTOE")} <= by_name
    assert ("RANK", "RTOE") in by_name  # nearest neighbours on the same foot


def test_clean_demo_has_no_swaps(demo):
    assert detect_swaps(demo.names, demo.positions, demo.rate) == []


@pytest.mark.parametrize("noise_mm", [0.5, 2.0])
def test_swapped_knees_are_found_exactly(noise_mm):
    d = demo_markers(noise_mm=noise_mm)[0]
    k, j = d.names.index("LKNE"), d.names.index("RKNE")
    p = d.positions.copy()
    p[100:141, [k, j]] = p[100:141, [j, k]]  # frames 100-140 inclusive
    swaps = detect_swaps(d.names, p, d.rate)
    assert swaps == [Swap("LKNE", "RKNE", 100, 141)]
    assert list(swaps[0].frames) == list(range(100, 141))
    assert np.array_equal(apply_swaps(p, d.names, swaps), d.positions)


def test_a_swap_to_the_end_and_two_swaps(demo):
    p = demo.positions.copy()
    n = demo.names
    a, b = n.index("LANK"), n.index("RANK")
    p[250:, [a, b]] = p[250:, [b, a]]
    c, e = n.index("LSHO"), n.index("RSHO")
    p[30:60, [c, e]] = p[30:60, [e, c]]
    got = detect_swaps(n, p, demo.rate)
    assert got == [Swap("LSHO", "RSHO", 30, 60), Swap("LANK", "RANK", 250, 300)]
    only = detect_swaps(n, p, demo.rate, pairs=[("RANK", "LANK")])
    assert only == [Swap("LANK", "RANK", 250, 300)]
    with pytest.raises(IkfitError, match="unknown marker"):
        detect_swaps(n, p, demo.rate, pairs=[("LANK", "LHEE")])


@pytest.mark.parametrize("window", [1, 2, 5, 64])
def test_swaps_do_not_depend_on_the_window_judged_at_once(window, monkeypatch):
    """Planted swaps of every left/right pair, back to back, overlapping, one from frame 2 and one
    to the end, with noise and gaps: found exactly, whatever the window (1 is a frame at a time:
    the loop it stands for)."""
    import ikfit._gaps_swaps as gs

    d = demo_markers(noise_mm=1.0)[0]
    n, p = d.names, d.positions.copy()
    planted = [("LSHO", "RSHO", 2, 30), ("LSHO", "RSHO", 30, 33), ("LKNE", "RKNE", 20, 90),
               ("LANK", "RANK", 61, 62), ("LANK", "RANK", 63, 64), ("LTOE", "RTOE", 240, 300)]  # fmt: skip
    for a, b, start, stop in planted:
        i, j = n.index(a), n.index(b)
        p[start:stop, [i, j]] = p[start:stop, [j, i]]
    p[150:160, n.index("LKNE")] = np.nan
    monkeypatch.setattr(gs, "SWAP_WINDOW", window)
    got = detect_swaps(n, p, d.rate)
    monkeypatch.setattr(gs, "SWAP_WINDOW", 256)
    assert got == detect_swaps(n, p, d.rate)
    # the swap back to back with another, and the one-frame ones, read as where labels trade
    assert Swap("LKNE", "RKNE", 20, 90) in got and Swap("LTOE", "RTOE", 240, 300) in got
    undone = apply_swaps(p, n, got)
    seen = np.isfinite(undone)
    np.testing.assert_allclose(undone[seen], d.positions[seen])


def test_a_swap_of_markers_far_apart_is_found(demo, data_dir):
    """A labelling error between the knee and the ankle (400 mm apart, on two segments: neither
    twins by name nor nearest neighbours) is found from the frame where they trade places, on
    the demo and on the pyCGM2 walk; the run then leaves both out there and reads "ok". Before,
    it was not found: the fit discounted the two markers and the run read "implausible" (50 of
    493 frames over 60 mm RMS)."""
    n = demo.names
    k, a = n.index("LKNE"), n.index("LANK")
    assert (k, a) not in candidate_pairs(n, demo.positions)
    p = demo.positions.copy()
    p[100:141, [k, a]] = p[100:141, [a, k]]
    assert detect_swaps(n, p, demo.rate) == [Swap("LKNE", "LANK", 100, 141)]
    d = _read(data_dir / "c3d/vicon-nexus_pycgm2-cgm24_walking01.c3d")
    k, a = d.names.index("LKNE"), d.names.index("LANK")
    p = d.positions.copy()
    p[164:214, [k, a]] = p[164:214, [a, k]]
    assert detect_swaps(d.names, p, d.rate, unit=d.unit) == [Swap("LKNE", "LANK", 164, 214)]
    import ikfit

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = ikfit.run(data=d.replace(positions=p))
    assert r.ok and not r.problems, r.problems
    assert [(s.a, s.b, s.start, s.stop) for s in r.prepared.swaps] == [("LKNE", "LANK", 164, 214)]


@pytest.mark.parametrize("pair", [("LKNE", "RKNE"), ("LKNE", "LANK"), ("LTOE", "RTOE"),
                                  ("LSHO", "RSHO"), ("LANK", "LTOE")])  # fmt: skip
@pytest.mark.parametrize("gap", ["before", "after", "both", "one before"])
def test_a_swap_across_a_gap_is_found(pair, gap):
    """Labels crossed where two markers come back from a gap (a tracker's commonest error), or
    crossed back inside one: where the constant-velocity test cannot judge, the markers' mates
    (``gap_labels``) tell which labelling holds. Before, a swap that began in a gap was found
    from its end to the trial's end (the right frames kept swapped, the rest left out), and one
    that ended in a gap lasted to the end."""
    d = demo_markers(noise_mm=1.0)[0]
    n = d.names
    i, k = n.index(pair[0]), n.index(pair[1])
    p = d.positions.copy()
    p[100:141, [i, k]] = p[100:141, [k, i]]
    if gap in ("before", "both"):
        p[95:100, [i, k]] = np.nan
    if gap == "one before":
        p[90:100, i] = np.nan
    if gap in ("after", "both"):
        p[141:146, [i, k]] = np.nan
    stop = 146 if gap in ("after", "both") else 141
    assert detect_swaps(n, p, d.rate) == [Swap(*pair, 100, stop)]


def test_a_swap_across_a_gap_in_a_real_capture(data_dir):
    """The pyCGM2 walk with both knee markers gone for 8 frames and back crossed, then crossed
    back in a gap of 4: the stretch between found exactly, and no other."""
    d = _read(data_dir / "c3d/vicon-nexus_pycgm2-cgm24_walking01.c3d")
    k, j = d.names.index("LKNE"), d.names.index("RKNE")
    p = d.positions.copy()
    p[200:290, [k, j]] = p[200:290, [j, k]]
    p[192:200, [k, j]] = np.nan
    p[290:294, [k, j]] = np.nan
    assert detect_swaps(d.names, p, d.rate, unit=d.unit) == [Swap("LKNE", "RKNE", 200, 294)]


@pytest.mark.parametrize("gap", [False, True])
def test_a_swap_from_the_first_frame_is_found_not_its_end(data_dir, gap):
    """Labels crossed from the first frame of the pyCGM2 walk to a quarter of it (and there
    crossed back, or back in a gap of 3): the stretch is found, not the rest of the trial after
    it. A trade there reads the same either way; the markers' mates say which side is swapped.
    Before, the frames after the swap were taken as the swap (the knees left out for 370
    frames, their first 123 kept crossed)."""
    d = _read(data_dir / "c3d/vicon-nexus_pycgm2-cgm24_walking01.c3d")
    for a, b in (("LKNE", "RKNE"), ("LASI", "RASI"), ("LHEE", "LTOE")):
        i, k = d.names.index(a), d.names.index(b)
        p = d.positions.copy()
        p[:123, [i, k]] = p[:123, [k, i]]
        if gap:
            p[123:126, [i, k]] = np.nan
        got = detect_swaps(d.names, p, d.rate, unit=d.unit)
        assert got == [Swap(a, b, 0, 126 if gap else 123)], (a, b, got)


@pytest.mark.parametrize("pair", [("LKNE", "RKNE"), ("LANK", "LTOE"), ("LKNE", "LANK"),
                                  ("LSHO", "RSHO")])  # fmt: skip
def test_a_short_swap_or_a_knock_after_a_gap_stays_short(pair):
    """Right after a gap the tracker is blind for two frames: labels crossed there for 1 or 2
    frames are found as just those frames (a reading of the trial with an unseen trade back
    costs less than one with the rest of it swapped), and one marker drawn most of the way to
    the other's place for 5 frames after the gap (a knock, soft tissue) is no swap. (On the CMU
    synthetic trial of ``bench_subject``, seed 3, a judgement at the frame after a gap once set
    the labels for the rest of the trial: its right hand and thumb markers were left out from
    frame 239 to its end; ``bench_subject`` shows it gone.)"""
    d = demo_markers(noise_mm=1.0)[0]
    n = d.names
    i, k = n.index(pair[0]), n.index(pair[1])
    for length in (1, 2):
        p = d.positions.copy()
        p[100:103, [i, k]] = np.nan
        p[103 : 103 + length, [i, k]] = p[103 : 103 + length, [k, i]]
        assert detect_swaps(n, p, d.rate) == [Swap(*pair, 103, 103 + length)], length
    p = d.positions.copy()
    p[100:103, [i, k]] = np.nan
    p[103:108, i] += 0.8 * (d.positions[103:108, k] - d.positions[103:108, i])
    assert detect_swaps(n, p, d.rate) == []


def test_markers_that_glitch_together_are_not_a_swap(data_dir):
    """3 % of the pyCGM2 walk's samples thrown 150 mm at random: some frames have two markers off
    their paths at once, one landing near the other's place. They are jumps, left out before the
    swaps are looked for, so no swap is found. Before, seeds 1, 4 and 5 of these gave "swaps"
    that lasted to the end of the trial (LPSI/RPSI from frame 122: both left out for 371
    frames). ``detect_swaps`` on the glitches as they are finds fewer since a trade must hold
    for the frames after it (``trading_pairs``), but not none: cleaning leaves out jumps first."""
    import ikfit

    d = _read(data_dir / "c3d/vicon-nexus_pycgm2-cgm24_walking01.c3d")
    cfg = ikfit.preset_config("plug-in-gait-lower")
    for seed in (1, 4, 5):
        rng = np.random.default_rng(seed)
        p = d.positions.copy()
        m = rng.random(p.shape[:2]) < 0.03
        p[m] += rng.normal(0.0, 150.0, (int(m.sum()), 3))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            prepared = ikfit.prepare(d.replace(positions=p), cfg)
        assert prepared.swaps == (), (seed, prepared.swaps)
        assert prepared.jumps.sum() >= 0.95 * m[:, [d.names.index(n) for n in
                                                     prepared.model.names]].sum()  # fmt: skip


def test_a_jump_is_not_a_swap(demo):
    p = demo.positions.copy()
    p[150, demo.names.index("LKNE")] += 60.0
    assert detect_swaps(demo.names, p, demo.rate) == []


def test_real_captures_have_no_swaps(data_dir):
    for rel in REAL:
        d = _read(data_dir / rel)
        assert detect_swaps(d.names, d.positions, d.rate, unit=d.unit) == [], rel


# -- gaps ---------------------------------------------------------------------------------------


def test_gap_report(demo):
    p = demo.positions.copy()
    p[0:3, 1] = np.nan
    p[100:130, 1] = np.nan
    p[299, 1] = np.nan
    p[50:80, 4, 2] = np.nan  # one coordinate missing is a missing marker
    rep = gap_report(p, demo.names, demo.rate)
    assert rep.gaps[1] == ((0, 3), (100, 30), (299, 1))
    assert rep.gaps[4] == ((50, 30),)
    assert rep.gaps[0] == ()
    assert rep.valid_percent[1] == pytest.approx(100 * (300 - 34) / 300)
    assert rep.valid_percent[0] == 100.0
    assert rep.longest_gap_s()["RSHO"] == pytest.approx(0.5)
    # 34 + 30 of the 10 x 300 samples gone, in 3 + 1 gaps; RSHO (marker 1) keeps 266 of 300
    seen, least = 100 * (1 - (34 + 30) / 3000), 100 * 266 / 300
    assert demo.names[1] == "RSHO" and (f"{seen:.1f}", f"{least:.1f}") == ("97.9", "88.7")
    assert rep.describe() == (
        f"gaps: {seen:.1f}% of samples seen, 4 gaps in 2/10 markers; least seen RSHO {least:.1f}%"
    )


def test_gap_report_of_a_real_capture(data_dir):
    d = _read(data_dir / "c3d/vicon370_gait-raw.c3d")
    rep = gap_report(d.positions, d.names, d.rate)
    seen = d.valid
    for k in range(len(d.names)):
        assert sum(g[1] for g in rep.gaps[k]) == int((~seen[:, k]).sum())
        assert rep.valid_percent[k] == pytest.approx(100 * seen[:, k].mean())
        for start, length in rep.gaps[k]:
            assert not seen[start : start + length, k].any()
            assert start == 0 or seen[start - 1, k]
            assert start + length == d.n_frames or seen[start + length, k]


def test_prepare_cleans_and_converts_its_own_copy():
    # prepare works in place on one copy of the selected markers (a long trial is copied once):
    # the caller's data is left as it was, and the result is what the step-by-step MarkerData
    # conversions of the cleaned markers give in float32 (the prepared markers' precision), bit
    # for bit
    from ikfit._config import preset_config
    from ikfit._pipeline.inputs import prepare

    data, _ = demo_markers(n_frames=240)
    p = data.positions.copy()
    p[37, 2] += 80.0  # a jump
    p[100:140, [4, 5]] = p[100:140, [5, 4]]  # the knees' labels swapped
    data = data.replace(positions=p[:, ::-1], names=data.names[::-1])  # not the config's order
    before = data.positions.copy()
    cfg = preset_config("paper")
    prep = prepare(data, cfg)
    np.testing.assert_array_equal(data.positions, before)
    sel = data.select([m.name for m in cfg.markers])
    jumps = detect_jumps(sel.positions, sel.rate, unit=sel.unit)
    swaps = detect_swaps(sel.names, sel.positions, sel.rate, unit=sel.unit)
    assert jumps[37, 2] and [(s.a, s.b, s.start, s.stop) for s in swaps] == [
        ("LKNE", "RKNE", 100, 140)]  # fmt: skip
    cleaned = np.where(jumps[..., None], np.nan, sel.positions)
    cleaned[100:140, 4:6] = np.nan
    # mm to the skeleton's inches, then Z up to Y up: (x, y, z) -> (x, z, -y), one product
    from ikfit._units import unit_scale, up_rotation

    want = cleaned.astype(np.float32) * unit_scale("mm", cfg.skeleton.unit) @ up_rotation("z").T
    assert prep.positions.dtype == np.float32
    assert prep.positions.tobytes() == want.astype(np.float32).tobytes()
