"""OpenSim interop: ikfit's skeleton as an OpenSim model, checked against OpenSim itself.

The model text is checked without OpenSim; where the ``opensim`` package (4.6, PyPI) is
installed, OpenSim's own kinematics of the written model must put every marker where ikfit's
forward kinematics does, OpenSim's IK on a trial must reach ikfit's marker RMS, and an
``ikfit run --angles x.mot --osim x.osim`` pair must load in OpenSim and reproduce ikfit's
fitted markers.
"""

from __future__ import annotations

import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import ikfit
from ikfit._cli import main
from ikfit._compare import default_markers
from ikfit._fit.channels import fixed_channels, free_channels
from ikfit._fit.driver import fit, optimality_mm
from ikfit._kinematics import MarkerModel, model_markers_batch
from ikfit._opensim import (
    channels_from_mot,
    coordinate_names,
    import_opensim,
    markers_from_mot,
    osim_model_text,
    osim_name,
    run_opensim_ik,
    to_opensim_values,
    write_osim,
)
from ikfit._units import unit_scale
from ikfit.io._angles import read_angles
from ikfit.io._trc import write_trc


def _cmu(data_dir):
    bvh = ikfit.read_bvh(data_dir / "bvh" / "cmu_131_01.bvh", unit="cm")
    return bvh.skeleton, default_markers(bvh.skeleton, seed=1)


def test_model_text_has_a_body_per_joint_a_coordinate_per_channel_and_every_marker():
    cfg = ikfit.preset_config("paper")
    sk = cfg.skeleton
    fixed = [3, 4]
    root = ET.fromstring(osim_model_text(sk, cfg.markers, locked=fixed, limits=cfg.limits))
    model = root.find("Model")
    joints = [n for n, e in zip(sk.names, sk.end_site, strict=True) if not e]
    bodies = [b.get("name") for b in model.iter("Body")]
    assert bodies == [osim_name(n) for n in joints]
    coords = model.findall(".//Coordinate")
    assert [c.get("name") for c in coords] == coordinate_names(sk)
    locked = [c.get("name") for c in coords if c.findtext("locked") == "true"]
    assert locked == [coordinate_names(sk)[i] for i in fixed]
    # a limit becomes a clamped range in radians
    ((joint, chans),) = [(j, c) for j, c in cfg.limits.items() if c][:1]
    chan, (lo, hi) = next(iter(chans.items()))
    c = next(c for c in coords if c.get("name") == osim_name(f"{joint}_{chan}"))
    assert c.findtext("clamped") == "true"
    np.testing.assert_allclose([float(x) for x in c.findtext("range").split()],
                               np.radians([lo, hi]))  # fmt: skip
    markers = model.findall(".//Marker")
    assert [m.get("name") for m in markers] == [osim_name(m.name) for m in cfg.markers]
    m0 = cfg.markers[0]
    np.testing.assert_allclose([float(x) for x in markers[0].findtext("location").split()],
                               np.asarray(m0.offset) * unit_scale(sk.unit, "m"))  # fmt: skip
    # each CustomJoint's rotation axes are the BVH channel order, first listed = rotation1
    hip = sk.index(joints[1])
    cj = model.find(f".//CustomJoint[@name='{osim_name(joints[1] + '_joint')}']")
    axes = [ta.findtext("axis") for ta in cj.iter("TransformAxis")][:3]
    rot = [c for c in sk.channels[hip] if c.endswith("rotation")]
    assert axes[: len(rot)] == [" ".join("1.0" if a == c[0] else "0.0" for a in "XYZ")
                                for c in rot]  # fmt: skip


def test_mot_values_round_trip_through_opensim_units():
    sk = ikfit.preset_config("gait2354").skeleton
    q = np.random.default_rng(0).uniform(-60, 60, size=(4, sk.n_channels))
    v = to_opensim_values(sk, q)
    pos = [k for k, (_, c) in enumerate(sk.channel_labels()) if c.endswith("position")]
    np.testing.assert_allclose(v[:, pos], q[:, pos] / 1000.0)  # mm -> m
    back = channels_from_mot(sk, coordinate_names(sk), v, in_degrees=False)
    np.testing.assert_allclose(back, q, atol=1e-12)


def test_a_marker_on_a_missing_joint_is_refused():
    sk = ikfit.preset_config("paper").skeleton
    with pytest.raises(ikfit.IkfitError, match="Nowhere"):
        osim_model_text(sk, [ikfit.Marker("m", "Nowhere")])


# -- against OpenSim itself --------------------------------------------------------------------


def _opensim_markers(osim, path, skeleton, markers, q):
    """Every marker's ground position (m) in OpenSim for each frame of BVH values ``q``."""
    model = osim.Model(str(path))
    state = model.initSystem()
    coords = model.getCoordinateSet()
    out = np.zeros((len(q), len(markers), 3))
    for f, values in enumerate(to_opensim_values(skeleton, q)):
        for name, v in zip(coordinate_names(skeleton), values, strict=True):
            coords.get(name).setValue(state, float(v), False)
        model.realizePosition(state)
        for k, mk in enumerate(markers):
            p = model.getMarkerSet().get(osim_name(mk.name)).getLocationInGround(state)
            out[f, k] = [p.get(i) for i in range(3)]
    return out


@pytest.mark.parametrize("which", ["paper", "gait2354", "cmu"])
def test_opensim_puts_every_marker_where_ikfit_does(which, tmp_path, data_dir):
    pytest.importorskip("opensim")
    osim = import_opensim()
    if which == "cmu":
        sk, markers = _cmu(data_dir)
    else:
        cfg = ikfit.preset_config(which)
        sk, markers = cfg.skeleton, list(cfg.markers)
    path = tmp_path / "m.osim"
    write_osim(path, sk, markers)
    q = np.random.default_rng(5).uniform(-70, 70, size=(3, sk.n_channels))
    ours = model_markers_batch(MarkerModel.build(sk, markers), q) * unit_scale(sk.unit, "m")
    theirs = _opensim_markers(osim, path, sk, markers, q)
    assert ours.dtype == np.float64
    assert np.abs(ours - theirs).max() < 1e-9  # metres


def test_gait2354_preset_markers_are_where_opensim_puts_them_on_its_own_model(data_dir):
    """OpenSim's own kinematics of the example's scaled model (subject01_simbody.osim, every
    coordinate at its default: standing, pelvis 1.015 m up) against the gait2354 preset's rest
    pose: every marker within 0.01 mm. What is left (~0.003 mm below the knee) is OpenSim's
    SimmSpline against the natural spline make_presets.py evaluates the knee's moving centre
    with at angle 0."""
    pytest.importorskip("opensim")
    osim = import_opensim()
    model = osim.Model(str(data_dir / "opensim-gait2354" / "subject01_simbody.osim"))
    state = model.initSystem()
    model.realizePosition(state)
    cfg = ikfit.preset_config("gait2354")
    rest = cfg.skeleton.rest_positions()
    ours = {m.name: rest[cfg.skeleton.index(m.joint)] + np.asarray(m.offset) for m in cfg.markers}
    marker_set = model.getMarkerSet()
    theirs = {}
    for k in range(marker_set.getSize()):
        p = marker_set.get(k).getLocationInGround(state)
        theirs[marker_set.get(k).getName()] = 1000.0 * np.array([p.get(i) for i in range(3)])
    assert set(theirs) == set(ours)
    worst = max(np.abs(theirs[n] - ours[n]).max() for n in ours)
    assert worst < 0.01, worst  # mm


def test_markers_from_mot_are_where_opensims_ik_left_the_model(data_dir, tmp_path):
    """OpenSim's model markers at the angles of its own IK of the walk (``markers_from_mot``:
    the .mot's coordinates set on subject01_simbody.osim, the knee's spline translations
    following) miss the walk's markers by what OpenSim's tool reported for that IK: a mean frame
    RMS of 21.94 mm over the 31 markers of the setup (``subject01_walk1_ik`` in
    benchmarks/README.md, OpenSim 4.6's ``_ik_marker_errors.sto``), frame for frame at the
    capture's times."""
    pytest.importorskip("opensim")
    folder = data_dir / "opensim-gait2354"
    model = markers_from_mot(folder / "subject01_simbody.osim", folder / "subject01_walk1_ik.mot")
    assert model.positions.shape == (73, 39, 3) and model.rate == pytest.approx(60.0)
    walk = ikfit.read_markers(folder / "subject01_walk1.trc")
    t = np.arange(walk.positions.shape[0]) / walk.rate
    rows = np.flatnonzero((t >= 0.4 - 1e-9) & (t <= 1.6 + 1e-9))
    common = [n for n in model.names if n in walk.names]
    assert len(common) == 31  # the static-only knee and ankle markers are not in the walk
    ours = model.positions[:, [model.names.index(n) for n in common]]
    theirs = walk.positions[rows][:, [walk.names.index(n) for n in common]]
    d = np.linalg.norm(ours - theirs, axis=2)
    assert np.nanmean(np.sqrt(np.nanmean(d**2, axis=1))) == pytest.approx(21.94, abs=0.01)
    # the same table in radians (its header saying so) places the same markers
    text = (folder / "subject01_walk1_ik.mot").read_text()
    head, body = text.split("endheader\n")
    labels, times, values = read_angles(folder / "subject01_walk1_ik.mot")
    rotational = [not n.endswith(("_tx", "_ty", "_tz")) for n in labels]
    values = np.where(rotational, np.radians(values), values)
    table = np.column_stack([times, values])
    rows = "\n".join("\t".join(f"{v:.10f}" for v in row) for row in table)
    radians = tmp_path / "radians.mot"
    radians.write_text(head.replace("inDegrees=yes", "inDegrees=no") + "endheader\n"
                       + body.splitlines()[0] + "\n" + rows + "\n")  # fmt: skip
    again = markers_from_mot(folder / "subject01_simbody.osim", radians)
    np.testing.assert_allclose(again.positions, model.positions, atol=1e-6)
    # a table of another model is refused, not half applied
    other = tmp_path / "other.mot"
    other.write_text(radians.read_text().replace("knee_angle_r", "knee_flexion_r"))
    with pytest.raises(ikfit.IkfitError, match="knee_flexion_r"):
        markers_from_mot(folder / "subject01_simbody.osim", other)


def test_opensim_ik_and_ikfit_reach_the_same_optimum_on_the_same_trc(tmp_path):
    """Same TRC, same model, same weights, same limits (without them both flip the feet 180
    degrees, differently: another minimum)."""
    pytest.importorskip("opensim")
    cfg = ikfit.preset_config("paper")
    data, _ = ikfit.demo_markers(n_frames=40)
    prep = ikfit.prepare(data, cfg, clean=False)
    mm = unit_scale(cfg.skeleton.unit, "mm")
    trc = tmp_path / "demo.trc"
    write_trc(trc, ikfit.MarkerData(prep.model.names, prep.positions * mm, prep.rate,
                                    unit="mm", up="y"))  # fmt: skip
    again = ikfit.prepare(ikfit.read_trc(trc), cfg, clean=False)
    # plain weighted least squares, the problem OpenSim's IK solves
    res = fit(again.model, again.positions, weights=again.weights, options=cfg.solver.plain(),
              limits=cfg.limits)  # fmt: skip
    free = free_channels(again.model, cfg.solver)
    locked = fixed_channels(again.model, cfg.solver)
    osim_path = tmp_path / "demo.osim"
    write_osim(osim_path, cfg.skeleton, cfg.markers, locked=locked, limits=cfg.limits)
    t0 = time.perf_counter()
    mot, seconds = run_opensim_ik(osim_path, trc, tmp_path / "out",
                                  weights={m.name: m.weight for m in cfg.markers},
                                  accuracy=1e-8)  # fmt: skip
    wall = time.perf_counter() - t0
    # the tool's own run, timed inside the call: more than nothing, less than the whole call
    # (model loading, task setup and file writing) on this test's clock
    assert 0 < seconds < wall
    labels, times, values = read_angles(mot)
    assert len(times) == 40
    q_os = channels_from_mot(cfg.skeleton, labels, values)

    def rms(q):
        p = model_markers_batch(again.model, q)
        return np.sqrt(np.nanmean(np.sum((p - again.positions) ** 2, axis=2))) * mm

    # Converged tightly (OpenSim's default accuracy 1e-5 stops ~0.06 mm short here), both find
    # the same pose: ikfit's default tolerances are this close to OpenSim's optimum.
    assert abs(rms(q_os) - rms(res.channels)) < 1e-3  # mm, of ~0.5 mm of noise
    assert np.abs(q_os[:, free] - res.channels[:, free]).max() < 0.05  # degrees
    np.testing.assert_array_equal(q_os[:, locked], 0.0)  # locked in OpenSim, fixed in ikfit
    # ikfit's optimality test, on an optimum another solver found: it passes (and 3 degrees off
    # one channel, it does not)
    gn = optimality_mm(again.model, again.positions, q_os, weights=again.weights,
                       options=cfg.solver, limits=cfg.limits)  # fmt: skip
    assert np.all(gn < cfg.solver.tol_mm), gn.max()
    off = q_os.copy()
    off[:, cfg.skeleton.channel_index("Left Thigh", "Xrotation")] += 3.0
    assert np.all(optimality_mm(again.model, again.positions, off, weights=again.weights,
                                options=cfg.solver, limits=cfg.limits) > cfg.solver.tol_mm)  # fmt: skip


def test_ikfit_run_mot_and_osim_load_in_opensim_and_give_the_fitted_markers(tmp_path):
    pytest.importorskip("opensim")
    osim = import_opensim()
    assert main(["run", "--demo", "-o", str(tmp_path / "demo.bvh")]) == 0
    code = main(["run", str(tmp_path / "demo.csv"), "-c", "paper", "-o", str(tmp_path / "f.bvh"),
                 "--angles", str(tmp_path / "f.mot"), "--osim", str(tmp_path / "f.osim"),
                 "--markers-out", str(tmp_path / "f.trc")])  # fmt: skip
    assert code == 0
    bvh = ikfit.read_bvh(tmp_path / "f.bvh", unit="in")
    labels, _, values = read_angles(tmp_path / "f.mot")
    q = channels_from_mot(bvh.skeleton, labels, values)
    np.testing.assert_allclose(q, bvh.motion, atol=1e-4)
    fitted = ikfit.read_trc(tmp_path / "f.trc")  # mm, Y up: TRC's convention, OpenSim's frame
    cfg = ikfit.preset_config("paper")
    rows = [0, 150, 299]
    p = _opensim_markers(osim, tmp_path / "f.osim", bvh.skeleton, cfg.markers, q[rows]) * 1000
    np.testing.assert_allclose(p, fitted.positions[rows], atol=0.05)  # mm


def test_opensim_is_a_method_of_run_and_compare():
    pytest.importorskip("opensim")
    cfg = ikfit.preset_config("paper")
    data, truth = ikfit.demo_markers(n_frames=30)
    r = ikfit.run(data=data, config=cfg, method="opensim")
    assert r.fit.method == "opensim" and r.fit.n_frames == 30
    lsq = ikfit.run(data=data, config=cfg)
    assert abs(r.fit.rms_mm() - lsq.fit.rms_mm()) < 0.15  # OpenSim's accuracy 1e-5: ~0.06 mm more
    assert r.fit.at_limit.shape == r.fit.channels.shape
    trial = ikfit.Trial("demo", data, cfg, truth=truth)
    t0 = time.perf_counter()
    rows = ikfit.compare([trial], {"lsq": ikfit.Method("lsq"), "opensim": ikfit.Method("opensim")})
    wall = time.perf_counter() - t0
    by = {row["method"]: row for row in rows}
    # each method's rate is over its own fit, which took less than both fits together
    assert by["opensim"]["frames"] == 30 and by["opensim"]["frames_per_s"] > 30 / wall
    assert abs(by["opensim"]["joint_centre_error_mm"] - by["lsq"]["joint_centre_error_mm"]) < 0.5


def test_run_method_opensim_without_opensim_is_one_clear_error(monkeypatch, tmp_path, capsys):
    import builtins

    real_import = builtins.__import__

    def no_opensim(name, *args, **kwargs):
        if name == "opensim":
            raise ImportError("no opensim here")
        return real_import(name, *args, **kwargs)

    assert main(["run", "--demo", "-o", str(tmp_path / "demo.bvh")]) == 0
    capsys.readouterr()
    monkeypatch.setattr(builtins, "__import__", no_opensim)
    code = main(["run", str(tmp_path / "demo.csv"), "-c", "paper", "--method", "opensim",
                 "-o", str(tmp_path / "o.bvh")])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "pip install opensim" in err[0]
    assert not (tmp_path / "o.bvh").exists()


def test_a_hinge_becomes_coordinate_couplers_whose_splines_are_a_turn_about_its_axis():
    """gait2354's hinged ankles in the model text: each talus keeps three coordinates, its X and
    Y rotations tied to its Z by a spline whose nodes are the Euler angles of a turn about the
    hinge's axis (against scipy's rotations: BVH "Zrotation Xrotation Yrotation" is scipy's
    intrinsic "ZXY")."""
    rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    cfg = ikfit.preset_config("gait2354")
    root = ET.fromstring(osim_model_text(cfg.skeleton, cfg.markers, hinges=cfg.solver.hinge))
    couplers = root.findall(".//CoordinateCouplerConstraint")
    assert len(couplers) == 4
    for c in couplers:
        lead = c.findtext("independent_coordinate_names")
        dep = c.findtext("dependent_coordinate_name")
        joint = lead.rsplit("_", 1)[0]
        assert lead == f"{joint}_Zrotation" and dep in (f"{joint}_Xrotation", f"{joint}_Yrotation")
        x = np.array(c.findtext(".//SimmSpline/x").split(), float)
        y = np.array(c.findtext(".//SimmSpline/y").split(), float)
        assert np.all(np.diff(x) > 0) and x.min() < np.radians(-80) and x.max() > np.radians(80)
        axis = np.array(dict(cfg.solver.hinge)[joint])
        # turns about the axis up to +-86 degrees: their Euler angles lie on the spline
        want = rotation.from_rotvec(np.outer(np.linspace(-1.5, 1.5, 31), axis)).as_euler("ZXY")
        col = "ZXY".index(dep.rsplit("_", 1)[1][0])  # the dependent channel's axis letter
        np.testing.assert_allclose(np.interp(want[:, 0], x, y), want[:, col], atol=2e-3)


def test_opensim_turns_a_hinged_ankle_about_its_axis_as_ikfit_does(data_dir):
    """OpenSim's IK on the gait2354 walk (40 frames, the preset not calibrated, plain least
    squares) with the preset's hinges as couplers: each talus stays on its axis, and every
    rotation channel lands where ikfit's fit puts it (median 0.03, at most 1.2 deg measured;
    with both ankles free: 0.07 and 2.2)."""
    pytest.importorskip("opensim")
    rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    from ikfit._opensim import fit_opensim
    from ikfit._pipeline import prepare, read_input

    cfg = ikfit.preset_config("gait2354")
    data = read_input(data_dir / "opensim-gait2354" / "subject01_walk1.trc", cfg)
    prep = prepare(data, cfg)
    model, pos = prep.model, np.asarray(prep.positions[:40], dtype=float)
    opts = cfg.solver.plain()
    ours = fit(model, pos, weights=prep.weights, options=opts, limits=cfg.limits).channels
    theirs, _ = fit_opensim(model, pos, prep.rate, weights=prep.weights,
                            locked=fixed_channels(model, opts), limits=cfg.limits,
                            hinges=cfg.solver.hinge)  # fmt: skip
    sk = model.skeleton
    for joint, axis in cfg.solver.hinge:
        i = sk.channel_index(joint, "Zrotation")
        v = rotation.from_euler("ZXY", theirs[:, i : i + 3], degrees=True).as_rotvec(degrees=True)
        a = np.asarray(axis) / np.linalg.norm(axis)
        assert np.linalg.norm(v - np.outer(v @ a, a), axis=1).max() < 0.05  # degrees off the axis
    rot = [k for k, (_, c) in enumerate(sk.channel_labels()) if c.endswith("rotation")]
    d = np.abs(np.asarray(ours, float)[:, rot] - theirs[:, rot])
    assert np.median(d) < 0.1 and d.max() < 2.0, (np.median(d), d.max())
