"""Which axis is up: a TRC's is told from its markers like any file's that does not say (TRC's Y
convention is OpenSim's, not every lab's export), the run summary says when the markers overrule
the convention, ikfit's own TRC files are Y up and read back as the data they came from, and
every fitted figure stands upright in the BVH world (Y up)."""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ikfit._cli import main
from ikfit._config import preset_unit
from ikfit._errors import IkfitWarning
from ikfit._kinematics import forward_kinematics
from ikfit._up_axis import guess_up
from ikfit.io._bvh import read_bvh
from ikfit.io._detect import read_markers
from ikfit.io._trc import read_trc, write_trc

C3D = ("c3d", "vicon370_gait-raw.c3d")  # Vicon gait, Z up (the file says so), mm
WALK = ("opensim-gait2354", "subject01_walk1.trc")  # OpenSim's example, Y up


def _quiet_read(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IkfitWarning)  # the C3D's non-marker points
        return read_markers(path)


@pytest.fixture(scope="module")
def lab_trc(tmp_path_factory, data_dir):
    """The Vicon gait trial exported to TRC in its lab axes, as lab software writes it: the
    C3D's coordinates as they are, Z up (declared Y here so that the writer keeps them)."""
    path = tmp_path_factory.mktemp("lab") / "gait_lab_axes.trc"
    write_trc(path, _quiet_read(data_dir.joinpath(*C3D)).replace(up="y"))
    return path


def _fit(argv, capsys) -> str:
    assert main(argv) == 0
    return capsys.readouterr().out


def _joints(bvh) -> np.ndarray:
    """(frames, nodes, 3) joint positions in the BVH world, the skeleton's unit."""
    fk = jax.jit(jax.vmap(lambda q: forward_kinematics(bvh.skeleton, q).positions))
    return np.asarray(fk(jnp.asarray(bvh.motion)))


def _upright_angles(bvh) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, how far the figure's top (the joints within 10 % of its height from the top at
    rest: the head, or the pelvis of a lower body) sits above its bottom (the toes and feet)
    along the BVH's +Y, and the angle (degrees) of that bottom-to-top line from +Y."""
    sk = bvh.skeleton
    rest = np.asarray(sk.rest_positions())
    span = rest[:, 1].max() - rest[:, 1].min()
    top = rest[:, 1] >= rest[:, 1].max() - 0.1 * span
    bottom = rest[:, 1] <= rest[:, 1].min() + 0.1 * span
    pos = _joints(bvh)
    line = pos[:, top].mean(axis=1) - pos[:, bottom].mean(axis=1)
    cos = line[:, 1] / np.linalg.norm(line, axis=1)
    return line[:, 1] / span, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


CASES = ["z-up-trc", "y-up-trc", "demo-csv", "c3d"]


@pytest.mark.parametrize("case", CASES)
def test_every_output_figure_stands_upright(case, lab_trc, data_dir, tmp_path, capsys):
    """The fitted skeleton's top is above its feet along +Y in every frame and the figure leans
    little from vertical, whatever the input's axes (a Z-up TRC fitted as Y up lay on its back:
    90 degrees). The summary names the axis it used, and says so when the markers overruled
    TRC's Y convention."""
    out = tmp_path / "fit.bvh"
    if case == "demo-csv":
        text = _fit(["run", "--demo", "-o", str(out)], capsys)
    else:
        src = {"z-up-trc": lab_trc, "y-up-trc": data_dir.joinpath(*WALK),
               "c3d": data_dir.joinpath(*C3D)}[case]  # fmt: skip
        text = _fit(["run", str(src), "-o", str(out)], capsys)
    expected_up = {"z-up-trc": "Z", "y-up-trc": "Y", "demo-csv": "Z", "c3d": "Z"}[case]
    assert f"mm, {expected_up} up)" in text.splitlines()[int(case == "demo-csv")]
    overruled = [ln for ln in text.splitlines() if ln.startswith("up axis ")]
    if case == "z-up-trc":
        assert len(overruled) == 1 and "Z, from the markers" in overruled[0]
        assert "not Y as TRC's convention has it" in overruled[0]
    else:
        assert overruled == []
    bvh = read_bvh(out)
    bvh = read_bvh(out, unit=preset_unit(bvh.skeleton))
    height, angle = _upright_angles(bvh)
    assert (height > 0.5).all(), f"top below the feet in {int((height <= 0.5).sum())} frames"
    assert np.median(angle) < 15.0 and angle.max() < 30.0


def test_the_z_up_trc_fits_as_its_c3d(lab_trc, data_dir, tmp_path, capsys):
    """The same trial as a Z-up TRC and as its C3D gives the same fit (to the TRC's 5
    decimals: the joints within a millimetre)."""
    a = _fit(["run", str(lab_trc), "-o", str(tmp_path / "a.bvh")], capsys)
    b = _fit(["run", str(data_dir.joinpath(*C3D)), "-o", str(tmp_path / "b.bvh")], capsys)
    rms = [float(t.split("\nmarker RMS")[1].split("mm")[0]) for t in (a, b)]
    assert rms[0] == pytest.approx(rms[1], abs=0.01)
    ja, jb = (_joints(read_bvh(tmp_path / f"{k}.bvh", unit="mm")) for k in "ab")
    assert np.abs(ja - jb).max() < 1.0  # mm


def test_write_trc_turns_stated_axes_y_up(data_dir, tmp_path):
    data = _quiet_read(data_dir.joinpath(*C3D))  # Z up, as the C3D says
    out = tmp_path / "gait.trc"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a stated axis needs no warning
        write_trc(out, data)
    back = read_trc(out)
    assert back.up is None and guess_up(back).axis == "y"
    p = data.positions
    by_hand = np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)  # +90 degrees about X
    np.testing.assert_allclose(back.positions, by_hand, atol=0.5e-5 + 1e-9, equal_nan=True)


def test_write_trc_of_the_demo_csv_fits_with_the_papers_locked_pelvis(tmp_path, capsys):
    """The issue's case: the demo's CSV (Z up, which CSV does not say) written with
    ``ikfit.write_trc`` was a Z-up TRC that the paper preset fitted at 216 mm RMS."""
    assert main(["run", "--demo", "-o", str(tmp_path / "demo.bvh")]) == 0
    csv_text = capsys.readouterr().out
    data = read_markers(tmp_path / "demo.csv")
    assert data.up is None
    out = tmp_path / "demo.trc"
    with pytest.warns(IkfitWarning, match="its markers say z .*written turned Y up"):
        write_trc(out, data)
    back = read_trc(out)
    np.testing.assert_allclose(back.positions, data.to_y_up("z").positions, atol=0.5e-5 + 1e-9)
    first = out.read_bytes()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # ikfit's own file: Y up by its markers, as written
        write_trc(out, back)
    assert out.read_bytes() == first
    text = _fit(["run", str(out), "-c", "paper", "-o", str(tmp_path / "trc.bvh")], capsys)
    rms = [float(t.split("\nmarker RMS")[1].split("mm")[0]) for t in (csv_text, text)]
    assert rms[1] < 0.8 and rms[1] == pytest.approx(rms[0], abs=0.01)
    assert "(trc, 10 markers, mm, Y up)" in text


def test_unstated_axes_without_head_or_foot_markers_are_written_as_given(tmp_path):
    from ikfit._markers import MarkerData

    pos = np.random.default_rng(3).normal(size=(4, 3, 3)) * np.array([1.0, 1.0, 50.0])
    data = MarkerData(("M1", "M2", "M3"), pos, 100.0)  # tallest along z, but nothing to say so
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        write_trc(tmp_path / "m.trc", data)
    np.testing.assert_allclose(read_trc(tmp_path / "m.trc").positions, pos, atol=0.5e-5 + 1e-9)


def test_inspect_says_what_the_markers_say_where_the_file_does_not(lab_trc, capsys):
    assert main(["inspect", str(lab_trc)]) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("up axis"))
    assert "not stated (the format's convention: y); the markers say +z" in line
