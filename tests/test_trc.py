"""TRC reader and writer: OpenSim's real files, every malformation, round trips."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ikfit._errors import IkfitError, IkfitWarning
from ikfit._markers import MarkerData
from ikfit.io._trc import read_trc, write_trc

KEYS = "\t".join(
    ["DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units"]
    + ["OrigDataRate", "OrigDataStartFrame", "OrigNumFrames"]
)


def trc_text(names, rows, *, rate="60.00", frames=None, units="mm", sep="\t", blank=True):
    """A TRC file in OpenSim's layout; ``rows`` are lists of cells after frame and time."""
    n = len(rows) if frames is None else frames
    lines = [
        "PathFileType\t4\t(X/Y/Z)\tt.trc",
        KEYS.replace("\t", sep),
        sep.join([rate, rate, str(n), str(len(names)), units, rate, "1", str(n)]),
        sep.join(["Frame#", "Time"] + [c for name in names for c in (name, "", "")]),
        sep.join(["", ""] + [f"{a}{i + 1}" for i in range(len(names)) for a in "XYZ"]),
    ]
    if blank:
        lines.append("")
    for i, row in enumerate(rows):
        lines.append(sep.join([str(i + 1), f"{i / float(rate):.6f}", *row]))
    return "\n".join(lines) + "\n"


def write(tmp_path, text, name="t.trc"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8", newline="")
    return p


def header_facts(path):
    """The values row and the names row parsed independently of the reader."""
    lines = path.read_text().split("\n")
    values = dict(zip(lines[1].split("\t"), (v.strip() for v in lines[2].split("\t")), strict=True))
    names = [c for c in lines[3].split("\t")[2:] if c.strip()]
    rows = [line for line in lines[5:] if line.strip()]
    return values, names, rows


# --- real files -------------------------------------------------------------------------------


def test_walk1_matches_its_header(data_dir):
    path = data_dir / "opensim-gait2354" / "subject01_walk1.trc"
    values, names, rows = header_facts(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = read_trc(path)
    assert (d.rate, d.n_frames, d.n_markers, d.unit) == (60.0, 151, 41, "mm")
    assert (d.up, d.meta["up_convention"]) == (None, "y")  # TRC does not say; OpenSim's is Y
    assert d.n_frames == int(values["NumFrames"]) == len(rows)
    assert d.n_markers == int(values["NumMarkers"])
    assert list(d.names) == names
    for name in ("R.ASIS", "V.Sacral", "R.Toe.Tip", "Top.Head", "R.Thigh.Upper", "R.Midfoot.Lat"):
        assert name in d.names
    assert d.valid.all()  # no gaps in this file
    assert d.first_frame == 1
    # Spot-check values against the text of the first and last data rows.
    first = rows[0].split("\t")
    assert d.positions[0, 0].tolist() == [float(v) for v in first[2:5]]
    last = rows[-1].split("\t")
    k = d.index("Top.Head")
    assert d.positions[-1, k].tolist() == [float(v) for v in last[2 + 3 * k : 5 + 3 * k]]
    assert d.source == str(path)


def test_static_matches_its_header(data_dir):
    path = data_dir / "opensim-gait2354" / "subject01_static.trc"
    values, names, rows = header_facts(path)
    d = read_trc(path)
    assert (d.rate, d.n_frames, d.n_markers, d.unit) == (60.0, 300, 49, "mm")
    assert list(d.names) == names
    for name in ("R.Knee.Lat", "R.Knee.Med", "R.Ankle.Lat", "R.Ankle.Med"):
        assert name in d.names
    assert d.valid.all()
    # Standing still: the lateral and medial knee markers are a knee-width apart (60-160 mm).
    width = np.linalg.norm(
        d.positions[:, d.index("R.Knee.Lat")] - d.positions[:, d.index("R.Knee.Med")], axis=1
    )
    assert np.all((width > 60) & (width < 160))


def test_real_file_round_trips_exactly(data_dir, tmp_path):
    path = data_dir / "opensim-gait2354" / "subject01_walk1.trc"
    d = read_trc(path)
    out = tmp_path / "walk.trc"
    write_trc(out, d, protect=(path,))
    back = read_trc(out)
    # The file has 6 decimals; written at 5 each value moves by at most half a unit in the 5th.
    assert np.abs(back.positions - d.positions).max() <= 0.5e-5 + 1e-9
    write_trc(out, d, precision=6)
    assert np.array_equal(read_trc(out).positions, d.positions)
    assert back.names == d.names and back.rate == d.rate and back.unit == d.unit


def test_writer_layout_is_opensims(data_dir, tmp_path):
    """Line for line the header OpenSim wrote, apart from the file name and NumFrames padding."""
    path = data_dir / "opensim-gait2354" / "subject01_static.trc"
    out = tmp_path / "static.trc"
    write_trc(out, read_trc(path), precision=6)
    ours, theirs = out.read_text().split("\n"), path.read_text().split("\n")
    assert ours[0] == "PathFileType\t4\t(X/Y/Z)\tstatic.trc"
    assert ours[1] == theirs[1]
    assert ours[2].split("\t") == [c.strip() for c in theirs[2].split("\t")]
    assert ours[3:6] == theirs[3:6]
    # Data rows to the byte at OpenSim's 6 decimals, but for the time: OpenSim's file rounds it to
    # milliseconds (0.017000), the writer prints (frame - 1) / rate (0.016667).
    for a, b in zip(ours[6:-1], theirs[6:-1], strict=True):
        a, b = a.split("\t"), b.split("\t")
        assert a[:1] + a[2:] == b[:1] + b[2:]
        assert abs(float(a[1]) - float(b[1])) <= 0.0005


# --- the header variants OpenSim reads ---------------------------------------------------------

# Three markers, three frames at 100 Hz in mm, and the cells as the variants below lay them out.
VARIANT_NAMES = ("Top.Head", "R.Heel", "L.Toe Tip")
VARIANT_XYZ = np.array([[[k * 100.0 + f + a / 10 for a in range(3)] for k in range(3)]
                        for f in range(3)])  # fmt: skip
VALUES = ["100.0", "100.0", "3", "3", "mm", "100.0", "1", "3"]


def variant_text(*, keys="\t", values="\t", pad="", trail="", row_trail="", cell_pad="",
                 blank_lines=1, first=1, time0=0.0, drop=None, eol="\n"):  # fmt: skip
    """A TRC laid out as OpenSim's example files and other writers lay it out: ``keys`` and
    ``values`` join the keys and values rows, ``pad`` pads each value on the left, ``trail``
    ends every header line and ``row_trail`` every data row, ``cell_pad`` pads the data cells,
    ``drop`` leaves a key out."""
    names = [k for k in KEYS.split("\t") if k != drop]
    vals = [v for k, v in zip(KEYS.split("\t"), VALUES, strict=True) if k != drop]
    if first != 1:
        vals[names.index("OrigDataStartFrame")] = str(first)
    header = [
        "PathFileType\t4\t(X/Y/Z)\tvariant.trc",
        keys.join(names),
        values.join(pad + v for v in vals),
        "Frame#\tTime\t" + "".join(f"{n}\t\t\t" for n in VARIANT_NAMES),
        "\t\t" + "\t".join(f"{a}{i}" for i in range(1, 4) for a in "XYZ"),
    ]
    lines = [line + trail for line in header] + [""] * blank_lines
    for f in range(3):
        cells = [f"{cell_pad}{v:.6f}" for v in VARIANT_XYZ[f].ravel()]
        row = [str(first + f), f"{cell_pad}{time0 + f / 100:.6f}", *cells]
        lines.append("\t".join(row) + row_trail)
    return eol.join(lines) + eol


# id, layout, OpenSim 4.6 reads it too (it refuses header rows without tabs and fewer than its 8
# keys: "Incorrect number of keys. Expected = 8"; ikfit reads those as well).
VARIANTS = [
    ("tabs", {}, True),
    ("runs-of-tabs-and-space-padding", {"values": "\t\t", "pad": "  "}, True),  # the issue's
    ("padded-keys-and-values", {"keys": "\t\t", "values": "\t \t", "pad": "     "}, True),
    ("trailing-tabs", {"trail": "\t\t\t", "row_trail": "\t"}, True),  # Hamner's running trial
    ("space-padded-cells", {"cell_pad": "  "}, True),  # Rajagopal's run ("23\t  0.230000\t...")
    ("crlf-and-padding", {"values": "\t\t", "pad": " ", "eol": "\r\n"}, True),
    ("no-blank-line", {"blank_lines": 0}, True),
    ("two-blank-lines", {"blank_lines": 2}, True),
    ("frames-from-23", {"first": 23, "time0": 0.23}, True),  # Rajagopal's run
    ("negative-start-time", {"time0": -0.033333}, True),  # Leg39's swing
    ("header-rows-space-separated", {"keys": "  ", "values": "   "}, False),
    ("no-OrigDataStartFrame", {"drop": "OrigDataStartFrame"}, False),
]


@pytest.mark.parametrize(("layout", "opensim_reads"), [v[1:] for v in VARIANTS],
                         ids=[v[0] for v in VARIANTS])  # fmt: skip
def test_header_variants_read_as_opensim_reads_them(tmp_path, layout, opensim_reads):
    path = write(tmp_path, variant_text(**layout), name="variant.trc")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing in these files deserves a warning
        d = read_trc(path)
    assert d.names == VARIANT_NAMES
    assert (d.rate, d.n_frames, d.unit, d.first_frame) == (100.0, 3, "mm", layout.get("first", 1))
    assert d.meta["header"]["NumMarkers"] == "3" and d.meta["header"]["Units"] == "mm"
    np.testing.assert_array_equal(d.positions, VARIANT_XYZ)
    assert d.meta["start_time"] == pytest.approx(layout.get("time0", 0.0))
    if opensim_reads:
        osim = pytest.importorskip("opensim")
        table = osim.TimeSeriesTableVec3(str(path))  # OpenSim's own reader, the reference
        assert tuple(table.getColumnLabels()) == d.names
        times = np.array(table.getIndependentColumn())
        np.testing.assert_allclose(times, layout.get("time0", 0.0) + np.arange(3) / 100)
        row = table.getRowAtIndex
        theirs = np.array([[[row(f)[k][a] for a in range(3)] for k in range(3)] for f in range(3)])
        np.testing.assert_array_equal(theirs, d.positions)


def test_the_issue_header_goes_through_inspect(tmp_path, capsys):
    """The header that stopped ``ikfit inspect`` ("no value for NumMarkers in the TRC values
    row") is read whole."""
    from ikfit._cli import main

    path = write(tmp_path, variant_text(values="\t\t", pad="  "), name="variant.trc")
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "frames          3 (first frame 1)" in out and "Top.Head" in out


@pytest.mark.parametrize(
    ("layout", "line", "match"),
    [
        ({"values": "\t\t\t"}, None, None),  # more padding is still fine
        ({"drop": "NumFrames"}, 2, "key row has no NumFrames"),
    ],
)
def test_header_padding_is_free_but_keys_are_not(tmp_path, layout, line, match):
    path = write(tmp_path, variant_text(**layout))
    if match is None:
        assert read_trc(path).n_frames == 3
        return
    with pytest.raises(IkfitError, match=match) as e:
        read_trc(path)
    assert e.value.line == line


def test_values_row_with_a_value_missing_is_an_error(tmp_path):
    text = variant_text().replace("100.0\t100.0\t3\t3", "100.0\t100.0\t3\t", 1)
    with pytest.raises(IkfitError, match="7 values for the 8 keys") as e:
        read_trc(write(tmp_path, text))
    assert e.value.line == 3


# --- small fixtures ---------------------------------------------------------------------------


def test_gaps_empty_nan_and_trailing_cells(tmp_path):
    rows = [
        ["1", "2", "3", "4", "5", "6"],
        ["", "", "", "4", "5", "6"],  # first marker empty
        ["NaN", "nan", "NaN", "4", "5", "6"],
        ["1", "2", "3"],  # the writer dropped the trailing empty marker
        ["1", "2", "3", "", "", "", ""],  # an extra empty cell at the end (OpenSim's trailing tab)
    ]
    d = read_trc(write(tmp_path, trc_text(["A", "B"], rows)))
    assert d.valid.tolist() == [[1, 1], [0, 1], [0, 1], [1, 0], [1, 0]]
    assert d.positions[0].tolist() == [[1, 2, 3], [4, 5, 6]]
    assert np.isnan(d.positions[1, 0]).all()


def test_zero_triple_is_a_gap(tmp_path):
    d = read_trc(write(tmp_path, trc_text(["A"], [["0", "0", "0"], ["0", "1", "0"]])))
    assert d.valid[:, 0].tolist() == [False, True]
    assert d.meta["zero_gaps"] == 1


def test_partial_triple_is_a_gap_and_warns(tmp_path):
    path = write(tmp_path, trc_text(["A"], [["1", "", "3"], ["1", "2", "3"]]))
    with pytest.warns(IkfitWarning, match="only some of X/Y/Z"):
        d = read_trc(path)
    assert d.valid[:, 0].tolist() == [False, True]


def test_names_with_spaces_and_dots(tmp_path):
    d = read_trc(write(tmp_path, trc_text(["R.Toe.Tip", "Left Knee"], [["1"] * 6])))
    assert d.names == ("R.Toe.Tip", "Left Knee")


def test_whitespace_and_comma_separated(tmp_path):
    rows = [["1", "2", "3", "4", "5", "6"], ["7", "8", "9", "NaN", "NaN", "NaN"]]
    for sep in (" ", ","):
        d = read_trc(write(tmp_path, trc_text(["A", "B"], rows, sep=sep)))
        assert d.names == ("A", "B")
        assert d.meta["delimiter"] == {" ": "whitespace", ",": "comma"}[sep]
        assert d.positions[1, 0].tolist() == [7, 8, 9] and not d.valid[1, 1]


def test_whitespace_file_cannot_drop_cells(tmp_path):
    with pytest.raises(IkfitError, match="cut short.*NaN") as e:
        read_trc(write(tmp_path, trc_text(["A", "B"], [["1", "2", "3"]], sep=" ")))
    assert e.value.line == 7


def test_header_fields(tmp_path):
    d = read_trc(write(tmp_path, trc_text(["A"], [["1", "2", "3"]] * 3, rate="120", units="m")))
    assert (d.rate, d.unit, d.up) == (120.0, "m", None)
    assert d.meta["header"]["CameraRate"] == "120"
    assert read_trc(write(tmp_path, trc_text(["A"], [["1", "2", "3"]]))).meta["start_time"] == 0.0
    assert read_trc(tmp_path / "t.trc", up="Z").up == "z"
    with pytest.raises(IkfitError, match="up axis"):
        read_trc(tmp_path / "t.trc", up="w")


def test_first_frame_from_first_row(tmp_path):
    text = trc_text(["A"], [["1", "2", "3"], ["4", "5", "6"]])
    text = text.replace("\n1\t0.000000", "\n41\t0.666667").replace(
        "\n2\t0.016667", "\n42\t0.683333"
    )
    d = read_trc(write(tmp_path, text))
    assert d.first_frame == 41 and d.meta["start_time"] == 0.666667


def test_no_blank_line_before_data(tmp_path):
    d = read_trc(write(tmp_path, trc_text(["A"], [["1", "2", "3"]] * 2, blank=False)))
    assert d.n_frames == 2


def test_crlf_and_bom(tmp_path):
    text = trc_text(["A"], [["1", "2", "3"]] * 2).replace("\n", "\r\n")
    p = tmp_path / "t.trc"
    p.write_bytes(b"\xef\xbb\xbf" + text.encode())
    d = read_trc(p)
    assert d.n_frames == 2 and d.names == ("A",)


def test_numframes_off_by_one_warns_and_uses_rows(tmp_path):
    for frames in (2, 4):
        path = write(tmp_path, trc_text(["A"], [["1", "2", "3"]] * 3, frames=frames))
        with pytest.warns(IkfitWarning, match=f"NumFrames is {frames} but the file has 3"):
            assert read_trc(path).n_frames == 3


def test_numframes_off_by_more_is_an_error(tmp_path):
    with pytest.raises(IkfitError, match="NumFrames is 5 but the file has 3") as e:
        read_trc(write(tmp_path, trc_text(["A"], [["1", "2", "3"]] * 3, frames=5)))
    assert e.value.line == 3 and str(tmp_path / "t.trc") in str(e.value)


def test_time_column_disagreeing_with_datarate_warns(tmp_path):
    text = trc_text(["A"], [["1", "2", "3"]] * 5, rate="60.00").replace(
        "60.00\t60.00", "30.00\t30.00"
    )
    with pytest.warns(IkfitWarning, match="off the even 30 Hz grid.*implies 60 Hz"):
        d = read_trc(write(tmp_path, text))
    assert d.rate == 30.0  # the header wins


def test_millisecond_rounded_times_do_not_warn(tmp_path):
    """OpenSim's walk has times rounded to 0.017 s steps at 60 Hz: that is not a disagreement."""
    text = trc_text(["A"], [["1", "2", "3"]] * 151)
    lines = text.split("\n")
    for i in range(6, 6 + 151):
        cells = lines[i].split("\t")
        cells[1] = f"{round((i - 6) / 60, 3):.6f}"
        lines[i] = "\t".join(cells)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert read_trc(write(tmp_path, "\n".join(lines))).rate == 60.0


def test_non_consecutive_frames_warn(tmp_path):
    text = trc_text(["A"], [["1", "2", "3"]] * 3).replace("\n3\t", "\n5\t")
    with pytest.warns(IkfitWarning, match="frame 5 follows frame 2"):
        read_trc(write(tmp_path, text))


@pytest.mark.parametrize(
    ("text", "line", "match"),
    [
        ("", None, "empty file"),
        ("\n\n  \n", None, "empty file"),
        ("hello\tworld\n" * 6, 1, "PathFileType"),
        ("PathFileType\t4\n" + KEYS + "\n", 2, "header cut short"),
    ],
)
def test_not_a_trc(tmp_path, text, line, match):
    with pytest.raises(IkfitError, match=match) as e:
        read_trc(write(tmp_path, text))
    assert e.value.line == line


def _break(tmp_path, old, new, rows=None, names=("A", "B")):
    rows = rows or [["1", "2", "3", "4", "5", "6"]] * 2
    text = trc_text(list(names), rows)
    assert old in text
    return write(tmp_path, text.replace(old, new, 1))


@pytest.mark.parametrize(
    ("old", "new", "line", "match"),
    [
        ("60.00\t60.00", "0\t60.00", 3, "DataRate must be a positive"),
        ("60.00\t60.00", "-60\t60.00", 3, "DataRate must be a positive"),
        ("60.00\t60.00", "fast\t60.00", 3, "DataRate 'fast' is not a number"),
        ("\tmm\t", "\tfurlongs\t", 3, "Units 'furlongs': unknown length unit"),
        ("\t2\tmm", "\t3\tmm", 4, "2 marker names but NumMarkers is 3"),
        ("NumMarkers", "NumMarks", 2, "no NumMarkers"),
        ("Frame#\tTime", "Frame#\tTim", 4, "must start with 'Frame#' and 'Time'"),
        ("\tZ2", "", 5, "expected Z2 for marker 'B'.*triple is incomplete"),
        ("\tY1\tZ1", "\tZ1\tY1", 5, "expected Y1 for marker 'A'"),
        ("\tZ2", "\tZ2\tX3", 5, "'X3'; 2 markers need only 6"),
        ("\t5\t6\n", "\t5\t6\t7\n", 7, "7 coordinate cells.*2 markers"),
        ("\t4\t5\t6\n", "\t4\t5\n", 7, "cut short inside marker 'B'"),
        ("\t4\t5\t6\n", "\t4\tfive\t6\n", 7, "marker 'B' Y: 'five' is not a number"),
        ("\t4\t5\t6\n", "\t4\tinf\t6\n", 7, "marker 'B' Y: 'inf' is infinite"),
        ("\t4\t5\t6\n", "\t4\t-Infinity\t6\n", 7, "infinite"),
        ("\n1\t0.000000", "\n1.5\t0.000000", 7, "frame number '1.5'"),
        ("\n1\t0.000000", "\n1\tnoon", 7, "time: 'noon' is not a number"),
        ("\n1\t0.000000", "\n\t0.000000", 7, "must start with a frame number"),
    ],
)
def test_bad_input_names_file_and_line(tmp_path, old, new, line, match):
    path = _break(tmp_path, old, new)
    with pytest.raises(IkfitError, match=match) as e:
        read_trc(path)
    assert e.value.path is not None and e.value.path.startswith(str(path))
    assert str(e.value).startswith(str(path))
    if line is not None:
        assert e.value.line == line


def test_duplicate_names_are_an_error(tmp_path):
    with pytest.raises(IkfitError, match="'A' appear more than once") as e:
        read_trc(write(tmp_path, trc_text(["A", "B", "A"], [["1"] * 9])))
    assert e.value.line == 4


def test_unit_aliases(tmp_path):
    for units, unit in (("mm", "mm"), ("Millimeters", "mm"), ("m", "m"), ("cm", "cm")):
        assert (
            read_trc(write(tmp_path, trc_text(["A"], [["1", "2", "3"]], units=units))).unit == unit
        )


# --- writer -----------------------------------------------------------------------------------


def _data(**kw):
    pos = np.array([[[1.0, 2.0, 3.0], [np.nan] * 3], [[4.0, 5.0, 6.0], [7.125, -8.5, 9.0]]])
    base = {"names": ("R.Toe.Tip", "Left Knee"), "positions": pos, "rate": 100.0, "up": "y"}
    return MarkerData(**base | kw)


def test_writer_exact_bytes(tmp_path):
    out = tmp_path / "o.trc"
    write_trc(out, _data(unit="m", first_frame=11), precision=2)
    assert out.read_bytes().decode() == (
        "PathFileType\t4\t(X/Y/Z)\to.trc\n"
        f"{KEYS}\n"
        "100.00\t100.00\t2\t2\tm\t100.00\t11\t2\n"
        "Frame#\tTime\tR.Toe.Tip\t\t\tLeft Knee\t\t\t\n"
        "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\t\n"
        "\n"
        "11\t0.100000\t1.00\t2.00\t3.00\t\t\t\t\n"
        "12\t0.110000\t4.00\t5.00\t6.00\t7.12\t-8.50\t9.00\t\n"
    )


def test_write_read_keeps_metadata(tmp_path):
    out = tmp_path / "o.trc"
    d = _data(unit="cm", first_frame=5, rate=59.94)
    write_trc(out, d)
    back = read_trc(out)
    assert (back.names, back.rate, back.unit, back.first_frame) == (d.names, 59.94, "cm", 5)
    assert np.array_equal(back.positions, d.positions, equal_nan=True)


def test_write_twice_identical_bytes_and_no_temp_files(tmp_path):
    a, b = tmp_path / "a.trc", tmp_path / "b.trc"
    write_trc(a, _data())
    write_trc(b, _data())
    write_trc(a, read_trc(a))
    assert a.read_bytes().replace(b"a.trc", b"b.trc", 1) == b.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.trc", "b.trc"]


def test_writer_refuses_to_overwrite_its_input(tmp_path):
    src = tmp_path / "in.trc"
    write_trc(src, _data())
    before = src.read_bytes()
    with pytest.raises(IkfitError, match="is the input file"):
        write_trc(src, read_trc(src), protect=(src,))
    with pytest.raises(IkfitError, match="is the input file"):
        write_trc(tmp_path / "." / "in.trc", read_trc(src), protect=(str(src),))
    assert src.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["in.trc"]


@pytest.mark.parametrize("name", ["a\tb", "", " A", "A\n"])
def test_writer_rejects_unwritable_names_and_leaves_target(tmp_path, name):
    out = tmp_path / "o.trc"
    out.write_text("old")
    with pytest.raises(IkfitError, match="marker name"):
        write_trc(out, _data(names=(name, "B")))
    assert out.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["o.trc"]


def test_writer_rejects_bad_precision(tmp_path):
    with pytest.raises(IkfitError, match="precision"):
        write_trc(tmp_path / "o.trc", _data(), precision=-1)
    assert not list(tmp_path.iterdir())


# --- property ---------------------------------------------------------------------------------

NAME = (
    st.text(
        alphabet="ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789._- ",
        min_size=1,
        max_size=12,
    )
    .map(str.strip)
    .filter(bool)
)


@st.composite
def marker_data(draw):
    names = draw(st.lists(NAME, min_size=1, max_size=6, unique=True))
    n = draw(st.integers(1, 12))
    coords = st.floats(-5000, 5000, allow_nan=False)
    pos = np.array(
        draw(
            st.lists(
                st.lists(
                    st.tuples(coords, coords, coords), min_size=len(names), max_size=len(names)
                ),
                min_size=n,
                max_size=n,
            )
        )
    )
    pos = pos.reshape(n, len(names), 3)
    gaps = np.array(draw(st.lists(st.booleans(), min_size=n * len(names), max_size=n * len(names))))
    pos[gaps.reshape(n, len(names))] = np.nan
    rate = draw(
        st.floats(1.0, 2000.0, allow_nan=False) | st.sampled_from([50.0, 60.0, 59.94, 120.0])
    )
    return MarkerData(
        names=names,
        positions=pos,
        rate=rate,
        unit=draw(st.sampled_from(["mm", "m", "cm"])),
        first_frame=draw(st.integers(-5, 1000)),
    )  # no up axis stated, no head or foot markers: written as given


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(d=marker_data(), precision=st.integers(0, 8))
def test_property_round_trip(tmp_path, d, precision):
    out = tmp_path / "p.trc"
    write_trc(out, d, precision=precision)
    back = read_trc(out)
    assert back.names == d.names and back.rate == d.rate and back.unit == d.unit
    assert back.first_frame == d.first_frame and back.n_frames == d.n_frames
    # Exact to the printed precision: each value is what its printed form parses to, except
    # samples that print as (0, 0, 0), which read as gaps by convention.
    printed = np.array(
        [float(f"{v:.{precision}f}") if v == v else math.nan for v in d.positions.ravel()]
    ).reshape(d.positions.shape)
    zero = (printed == 0).all(axis=2)
    printed[zero] = np.nan
    assert np.array_equal(back.positions, printed, equal_nan=True)
    first = out.read_bytes()
    write_trc(out, back, precision=precision)
    second = out.read_bytes()
    if not zero.any():
        assert second == first
    write_trc(out, read_trc(out), precision=precision)
    assert out.read_bytes() == second  # what the writer wrote, it writes again to the byte
