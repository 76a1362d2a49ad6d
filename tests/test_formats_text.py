"""Vicon CSV, QTM TSV and Motive CSV: vendor layouts written here, the real Vicon export, and
the errors bad input must give."""

from __future__ import annotations

import numpy as np
import pytest

from ikfit._errors import IkfitError
from ikfit.io._optitrack import read_motive_csv
from ikfit.io._qualisys import read_qtm_tsv
from ikfit.io._vicon_csv import read_vicon_csv

NEXUS2 = """\
Devices
1000
,,Force Plate 1 - Force,,,
Frame,Sub Frame,Fx,Fy,Fz
,,N,N,N
1,0,0.1,0.2,700
1,1,0.1,0.2,701

Trajectories
100
,,Pat01:LASI,,,Pat01:RASI,,,Pat01:SACR,,,*7,,
Frame,Sub Frame,X,Y,Z,X,Y,Z,X,Y,Z,X,Y,Z
,,mm,mm,mm,mm,mm,mm,mm,mm,mm,mm,mm,mm
5,0,100.5,200.25,950,300,200,951,200,50,960,1,2,3
6,0,,,,301,201,952,201,51,961,1,2,3
7,0,102.5,202.25,952,302,202,953,202,52,962,,,

Model Outputs
100
,,Pat01:LHipAngles,,
Frame,Sub Frame,X,Y,Z
,,deg,deg,deg
5,0,1,2,3
"""

QTM = (
    "NO_OF_FRAMES\t4\nNO_OF_CAMERAS\t10\nNO_OF_MARKERS\t3\nFREQUENCY\t150\nNO_OF_ANALOG\t0\n"
    "ANALOG_FREQUENCY\t0\nDESCRIPTION\t--\nTIME_STAMP\t2021-03-04, 09:10:11.500\t1234.5\n"
    "DATA_INCLUDED\t3D\nEVENT\tRight Foot Strike\t3\t0.0133\n"
    "MARKER_NAMES\tL_ASIS\tR_ASIS\tSACRUM\nTRAJECTORY_TYPES\tMeasured\tMeasured\tGap-filled\n"
    "Frame\tTime\tL_ASIS X\tL_ASIS Y\tL_ASIS Z\tR_ASIS X\tR_ASIS Y\tR_ASIS Z\tSACRUM X\tSACRUM Y"
    "\tSACRUM Z\n"
    "1\t0.00000\t10.0\t20.0\t900.0\t250.0\t20.0\t901.0\t130.0\t-120.0\t950.0\n"
    "2\t0.00667\t0.000\t0.000\t0.000\t251.0\t21.0\t902.0\t131.0\t-121.0\t951.0\n"
    "3\t0.01333\t12.0\t22.0\t902.0\t252.0\t22.0\t903.0\t132.0\t-122.0\t952.0\n"
    "4\t0.02000\t13.0\t23.0\t903.0\t253.0\t23.0\t904.0\t133.0\t-123.0\t953.0\n"
)

MOTIVE = """\
Format Version,1.23,Take Name,walk_03,Take Notes,,Capture Frame Rate,120.000000,\
Export Frame Rate,120.000000,Capture Start Time,2022-06-01 10.11.12.131 AM,Capture Start Frame,\
4410,Total Frames in Take,3,Total Exported Frames,3,Rotation Type,Quaternion,Length Units,Meters,\
Coordinate Space,Global

,Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,\
Rigid Body Marker,Rigid Body Marker,Rigid Body Marker,Marker,Marker,Marker,Marker,Marker,Marker,\
Marker,Marker,Marker
,Name,Pelvis,Pelvis,Pelvis,Pelvis,Pelvis,Pelvis,Pelvis,Pelvis:Marker1,Pelvis:Marker1,\
Pelvis:Marker1,Skel:LASI,Skel:LASI,Skel:LASI,Skel:RASI,Skel:RASI,Skel:RASI,Unlabeled 1000,\
Unlabeled 1000,Unlabeled 1000
,ID,1,1,1,1,1,1,1,1,1,1,1:1,1:1,1:1,1:2,1:2,1:2,1000,1000,1000
,Parent,,,,,,,,,,,,,,,,,,,
,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Position,Position,Position,\
Position,Position,Position,Position,Position,Position,Position,Position,Position
Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,X,Y,Z,X,Y,Z,X,Y,Z,X,Y,Z
0,0.000000,0,0,0,1,0.1,0.9,0.2,0.1,0.95,0.2,0.15,0.95,0.25,-0.1,0.95,0.25,1,1,1
1,0.008333,0,0,0,1,0.1,0.9,0.2,0.1,0.95,0.2,,,,-0.1,0.96,0.26,1,1,1
2,0.016667,0,0,0,1,0.1,0.9,0.2,0.1,0.95,0.2,0.17,0.97,0.27,-0.1,0.97,0.27,1,1,1
"""


def _write(tmp_path, name, text, *, crlf=False, bom=False):
    data = text.replace("\n", "\r\n") if crlf else text
    raw = data.encode("utf-8")
    if bom:
        raw = b"\xef\xbb\xbf" + raw
    path = tmp_path / name
    path.write_bytes(raw)
    return path


# --- Vicon -------------------------------------------------------------------------------


@pytest.mark.parametrize("crlf,bom", [(False, False), (True, True)])
def test_nexus2_reads_only_the_trajectories_block(tmp_path, crlf, bom):
    d = read_vicon_csv(_write(tmp_path, "n2.csv", NEXUS2, crlf=crlf, bom=bom))
    assert d.names == ("LASI", "RASI", "SACR")
    assert d.meta["skipped"] == {"*7": "unlabelled"}
    assert d.rate == 100.0 and d.n_frames == 3 and d.unit == "mm" and d.up == "z"
    assert d.first_frame == 5
    np.testing.assert_array_equal(d.positions[0, 0], [100.5, 200.25, 950.0])
    assert np.isnan(d.positions[1, 0]).all()
    assert d.valid.sum() == 8


def test_vicon_workstation_static_csv(data_dir):
    d = read_vicon_csv(data_dir / "csv" / "vicon_trajectories_static.csv")
    assert d.n_markers == 35
    assert d.names[:3] == ("LFHD", "RFHD", "LBHD") and d.names[-1] == "RTOE"
    assert d.rate == 100.0 and d.n_frames == 275 and d.unit == "mm" and d.up == "z"
    assert d.valid.all()
    reasons = list(d.meta["skipped"].values())
    # 35 markers + 19 segments x 4 axes + 4 unlabelled *111-*114 + 26 angles = 141 trajectories
    assert reasons.count("segment axis") == 76
    assert reasons.count("unlabelled") == 4 and reasons.count("angle") == 26
    np.testing.assert_allclose(d.positions[0, 0], [174.5749207, 324.513031, 1728.94397])


@pytest.mark.parametrize(
    "text,match",
    [
        ("", "empty"),
        ("Trajectories\n0\n,,A:X1,,\nFrame,Sub Frame,X,Y,Z\n1,0,1,2,3\n", "positive"),
        ("Trajectories\nabc\n,,A:X1,,\nFrame,Sub Frame,X,Y,Z\n1,0,1,2,3\n", "not a number"),
        ("Trajectories\n100\n,,A:X1,,\nFrame,Sub Frame,X,Y,Z\n1,0,1,2\n", "truncated"),
        ("Trajectories\n100\n,,A:X1,,\nFrame,Sub Frame,X,Y,Z\n1,0,1,zz,3\n", "'zz'"),
        ("Trajectories\n100\n,,A:X1,,\nFrame,Sub Frame,X,Y,Z\n1,0,1,inf,3\n", "infinite"),
        ("Trajectories\n100\n,,A:X1,,\n", "ends after"),
        ("Devices\n1000\n", "no 'Trajectories'"),
    ],
)
def test_vicon_bad_input(tmp_path, text, match):
    with pytest.raises(IkfitError, match=match) as err:
        read_vicon_csv(_write(tmp_path, "bad.csv", text))
    assert "bad.csv" in str(err.value)


def test_vicon_error_names_line_and_column(tmp_path):
    text = "Trajectories\n100\n,,A:X1,,\nFrame,Sub Frame,X,Y,Z\n,,mm,mm,mm\n1,0,1,2,3\n2,0,1,zz,3\n"
    with pytest.raises(IkfitError) as err:
        read_vicon_csv(_write(tmp_path, "bad.csv", text))
    assert err.value.line == 7 and "column 4 (A:X1 Y)" in str(err.value)


# --- Qualisys ----------------------------------------------------------------------------


@pytest.mark.parametrize("crlf,bom", [(False, False), (True, True)])
def test_qtm_tsv(tmp_path, crlf, bom):
    d = read_qtm_tsv(_write(tmp_path, "walk.tsv", QTM, crlf=crlf, bom=bom))
    assert d.names == ("L_ASIS", "R_ASIS", "SACRUM")
    assert d.rate == 150.0 and d.n_frames == 4 and d.unit == "mm" and d.up is None
    assert d.first_frame == 1
    assert np.isnan(d.positions[1, 0]).all() and d.valid.sum() == 11
    np.testing.assert_array_equal(d.positions[3, 2], [133.0, -123.0, 953.0])
    assert d.events == (("Right Foot Strike", 0.0133),)
    assert d.meta["trajectory_types"] == ("Measured", "Measured", "Gap-filled")


def test_qtm_without_frame_columns(tmp_path):
    head, _, _ = QTM.partition("Frame\tTime")
    rows = [ln.split("\t", 2)[2] for ln in QTM.splitlines()[-4:]]
    d = read_qtm_tsv(_write(tmp_path, "w.tsv", head + "\n".join(rows) + "\n"), up="z")
    assert d.n_frames == 4 and d.up == "z" and d.valid.sum() == 11


@pytest.mark.parametrize(
    "edit,match",
    [
        (lambda t: t.rsplit("\n", 2)[0] + "\n", "NO_OF_FRAMES is 4 but the file holds 3"),
        (lambda t: t.replace("FREQUENCY\t150", "FREQUENCY\t0"), "positive"),
        (lambda t: t.replace("NO_OF_MARKERS\t3", "NO_OF_MARKERS\t4"), "lists 3"),
        (lambda t: t.replace("902.0\t252.0", "nan?\t252.0"), "'nan\\?' is not a number"),
        (lambda t: t.replace("DATA_INCLUDED\t3D", "DATA_INCLUDED\t6D"), "expected 3D"),
        (lambda t: t.replace("MARKER_NAMES", "MARKERS"), "no MARKER_NAMES"),
    ],
)
def test_qtm_bad_input(tmp_path, edit, match):
    with pytest.raises(IkfitError, match=match):
        read_qtm_tsv(_write(tmp_path, "bad.tsv", edit(QTM)))


# --- OptiTrack ---------------------------------------------------------------------------


@pytest.mark.parametrize("crlf,bom", [(False, False), (True, True)])
def test_motive_keeps_labelled_marker_positions(tmp_path, crlf, bom):
    d = read_motive_csv(_write(tmp_path, "take.csv", MOTIVE, crlf=crlf, bom=bom))
    assert d.names == ("LASI", "RASI")
    assert d.rate == 120.0 and d.n_frames == 3 and d.unit == "m" and d.up == "y"
    assert d.first_frame == 0
    np.testing.assert_array_equal(d.positions[0, 0], [0.15, 0.95, 0.25])
    assert np.isnan(d.positions[1, 0]).all() and d.valid.sum() == 5
    assert d.meta["skipped"] == {
        "Pelvis": "rigid body",
        "Pelvis:Marker1": "rigid body marker",
        "Unlabeled 1000": "unlabelled",
    }
    assert d.meta["take"] == "walk_03"


@pytest.mark.parametrize(
    "edit,match",
    [
        (lambda t: t.replace("Export Frame Rate,120.000000", "Export Frame Rate,-5"), "positive"),
        (lambda t: t.replace("Length Units,Meters", "Length Units,Furlongs"), "Furlongs"),
        (lambda t: t.rsplit("\n", 2)[0] + "\n", "Total Exported Frames is 3"),
        (lambda t: t.replace("-0.1,0.97", "-0.1,x"), "'x' is not a number"),
        (lambda t: t.replace("Format Version", "Formats"), "Format Version"),
    ],
)
def test_motive_bad_input(tmp_path, edit, match):
    with pytest.raises(IkfitError, match=match):
        read_motive_csv(_write(tmp_path, "bad.csv", edit(MOTIVE)))


@pytest.mark.parametrize("reader", [read_vicon_csv, read_qtm_tsv, read_motive_csv])
def test_random_bytes_and_empty_files(tmp_path, reader):
    rng = np.random.default_rng(0)
    junk = tmp_path / "junk.dat"
    junk.write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(IkfitError, match="junk.dat"):
        reader(junk)
    empty = tmp_path / "empty.dat"
    empty.write_bytes(b"")
    with pytest.raises(IkfitError, match="empty"):
        reader(empty)
