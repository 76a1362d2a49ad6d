"""Format detection from content, read_markers dispatch, and the inspection table."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ikfit._errors import IkfitError, IkfitWarning
from ikfit._inspect import format_inspection, marker_summary
from ikfit._markers import MarkerData
from ikfit.io._detect import detect_format, read_markers
from test_formats_text import MOTIVE, NEXUS2, QTM


@pytest.mark.parametrize(
    "name,text,fmt",
    [
        ("a.txt", NEXUS2, "vicon-csv"),  # the extension says nothing
        ("b.csv", QTM, "qtm-tsv"),
        ("c.trc", MOTIVE, "motive-csv"),
        ("d.csv", "Frame,Time,LASI_X,LASI_Y,LASI_Z\n1,0,1,2,3\n", "csv"),
        ("e.tsv", "PathFileType\t4\t(X/Y/Z)\tx.trc\n", "trc"),
    ],
)
def test_detect_text_layouts(tmp_path, name, text, fmt):
    path = tmp_path / name
    path.write_bytes(b"\xef\xbb\xbf" + text.replace("\n", "\r\n").encode())
    assert detect_format(path) == fmt


def test_detect_real_files(data_dir):
    assert detect_format(data_dir / "c3d" / "vicon370_gait-raw.c3d") == "c3d"
    assert detect_format(data_dir / "csv" / "vicon_trajectories_static.csv") == "vicon-csv"
    assert detect_format(data_dir / "opensim-gait2354" / "subject01_walk1.trc") == "trc"


@pytest.mark.parametrize(
    "content",
    [b"", b"   \n", bytes(range(256)) * 8, b"HIERARCHY\nROOT Hips\n", b"<?xml version='1.0'?>"],
)
def test_detect_garbage_names_file_and_formats(tmp_path, content):
    path = tmp_path / "mystery.bin"
    path.write_bytes(content)
    with pytest.raises(IkfitError, match="mystery.bin") as err:
        detect_format(path)
    assert "c3d" in str(err.value) and "motive-csv" in str(err.value)


def test_read_markers_dispatches_by_content(tmp_path, data_dir):
    p = tmp_path / "export.txt"
    p.write_text(QTM)
    d = read_markers(p, up="z")
    assert d.meta["format"] == "qtm-tsv" and d.up == "z" and d.n_markers == 3
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IkfitWarning)
        c = read_markers(data_dir / "c3d" / "motion-analysis_helen-hayes_walk1.c3d")
    assert c.meta["format"] == "c3d" and c.n_markers == 25
    v = read_markers(data_dir / "csv" / "vicon_trajectories_static.csv")
    assert v.meta["format"] == "vicon-csv" and v.n_markers == 35


def test_read_markers_trc_path(data_dir):
    d = read_markers(data_dir / "opensim-gait2354" / "subject01_walk1.trc")
    assert d.n_markers == 41 and d.rate == 60.0 and d.n_frames == 151


def test_read_markers_plain_csv_path(tmp_path):
    p = tmp_path / "plain.csv"
    p.write_text("Frame,Time,LASI_X,LASI_Y,LASI_Z\n1,0,1,2,3\n2,0.01,1,2,3\n")
    d = read_markers(p, rate=100.0, unit="mm")
    assert d.names == ("LASI",) and d.n_frames == 2


def _synthetic():
    pos = np.zeros((10, 2, 3))
    pos[2:5, 0] = np.nan  # a 3-frame gap
    pos[7, 0] = np.nan  # a 1-frame gap
    pos[:, 1] = np.nan  # never seen... except frame 9
    pos[9, 1] = 1.0
    return MarkerData(
        names=("LASI", "RASI"),
        positions=pos,
        rate=50.0,
        unit="mm",
        up="z",
        first_frame=3,
        events=(("Left Foot Strike", 0.1),),
        meta={"skipped": {"LHipAngles": "angle", "PELO": "segment axis"}, "empty": ("LHEE",)},
    )


def test_marker_summary_counts_valid_and_longest_gap():
    rows = marker_summary(_synthetic())
    assert rows[0] == {
        "name": "LASI",
        "valid_frames": 6,
        "valid_percent": 60.0,
        "longest_gap_frames": 3,
        "longest_gap_s": 0.06,
    }
    assert rows[1]["valid_frames"] == 1 and rows[1]["longest_gap_frames"] == 9
    assert rows[1]["longest_gap_s"] == pytest.approx(0.18)


def test_format_inspection_table():
    text = format_inspection(_synthetic(), "c3d", preset_match="plug-in-gait: 2 of 39")
    lines = text.splitlines()
    assert "format          c3d" in lines
    assert "rate            50 Hz" in lines
    assert "frames          10 (first frame 3)" in lines
    assert "duration        0.200 s (frames / rate)" in lines
    assert "units           mm" in lines and "up axis         z" in lines
    assert "events          1" in lines and "markers         2" in lines
    assert "matches preset  plug-in-gait: 2 of 39" in lines
    assert any(ln.split() == ["LASI", "60.0", "3", "0.060"] for ln in lines)
    assert any(ln.split() == ["RASI", "10.0", "9", "0.180"] for ln in lines)
    assert "skipped as non-markers: 2" in lines
    assert "  angle (1): LHipAngles" in lines and "  segment axis (1): PELO" in lines
    assert "dropped, no valid sample (1): LHEE" in lines
    assert "matches preset  not checked" in format_inspection(_synthetic(), "c3d")


def test_inspection_of_a_real_file(data_dir):
    d = read_markers(data_dir / "c3d" / "vicon370_gait-raw.c3d")
    lines = format_inspection(d, d.meta["format"]).splitlines()
    assert "frames          142 (first frame 1)" in lines and "rate            50 Hz" in lines
    assert any(ln.split() == ["LASI", "80.3", "28", "0.560"] for ln in lines)
