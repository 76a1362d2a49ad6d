"""The default gives the same angles for a capture changed in ways that change nothing of the
motion: turned and moved on the floor, in another unit, its columns in another order, its labels
with a subject prefix, its up axis unstated; read backwards, up to what the fit carries from frame
to frame (``benchmarks/bench_invariance.py`` prints the same for every shared capture)."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

import ikfit
from ikfit._synth_layouts import turned_on_floor
from ikfit._units import unit_scale


def _run(data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ikfit.run(data=data)


def _joint_angles(result) -> np.ndarray:
    """(frames, channels) every rotation channel but the root's (a turned capture turns it)."""
    return np.asarray(result.fit.channels, float)[:, result.skeleton.joint_rotation_columns()]


@pytest.fixture(scope="module")
def capture(data_dir):
    """vicon370's walk (13 markers, no heels, LASI and RASI gone from frame 114, RTOE from 126)
    and the default's answer to it."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        data = ikfit.read_markers(data_dir / "c3d" / "vicon370_gait-raw.c3d")
    return data, _joint_angles(_run(data))


CHANGES = {
    "turned 137 deg, moved 4.7 m": lambda d: turned_on_floor(d, 137.0, (4000.0, -2500.0)),
    "in metres": lambda d: d.replace(positions=d.positions * unit_scale(d.unit, "m"), unit="m"),
    "in inches": lambda d: d.replace(positions=d.positions * unit_scale(d.unit, "in"), unit="in"),
    "columns in another order": lambda d: d.replace(
        names=d.names[::-1], positions=d.positions[:, ::-1].copy()),
    "labels Sub01:...": lambda d: d.replace(names=tuple("Sub01:" + n for n in d.names)),
    "labels pat_...": lambda d: d.replace(names=tuple("pat_" + n for n in d.names)),
    "labels S01-...": lambda d: d.replace(names=tuple("S01-" + n for n in d.names)),
    "up not stated": lambda d: dataclasses.replace(d, up=None),
}


@pytest.mark.parametrize("change", list(CHANGES))
def test_a_capture_changed_in_nothing_of_its_motion_gives_the_same_angles(capture, change):
    """To the float32 fit's digits: within 0.05 deg in every frame (measured: 0.01 at most).
    Before, the prefixed labels were an error: the preset was chosen by the names without the
    prefix, and then none of its markers was found; a prefix set off by another separator than a
    colon (``pat_LASI``, ``S01-LASI``) matched no preset at all ("no preset matches", exit 2)."""
    data, base = capture
    angles = _joint_angles(_run(CHANGES[change](data)))
    d = (angles - base + 180.0) % 360.0 - 180.0
    assert np.abs(d).max() < 0.05, (change, np.abs(d).max())


def test_the_capture_read_backwards_gives_the_same_angles_up_to_the_prior(capture):
    """Reversed, the fit carries other frames into each (its warm start and velocity prior), so
    the angles differ a little (RMS 0.52 deg over every channel); no channel by more than
    2 deg RMS. Before, the right ankle differed by 6.2 deg RMS (18.6 deg in its last 16 frames,
    where no foot marker is seen: held from the frame before, one way, and at rest the other)."""
    data, base = capture
    angles = _joint_angles(_run(data.replace(positions=data.positions[::-1].copy())))[::-1]
    d = (angles - base + 180.0) % 360.0 - 180.0
    per_channel = np.sqrt(np.mean(d**2, axis=0))
    assert per_channel.max() < 2.0, per_channel.max()
    assert np.sqrt(np.mean(d**2)) < 1.0
