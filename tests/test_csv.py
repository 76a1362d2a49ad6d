"""Plain CSV reader and writer: header layouts, delimiters, gaps, rates, errors, round trips."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ikfit._errors import IkfitError, IkfitWarning
from ikfit._markers import MarkerData
from ikfit.io._csv import read_csv, write_csv
from ikfit.io._trc import read_trc

ROWS = [[1, 2, 3, 4, 5, 6], [7, 8, 9, 10, 11, 12], [13, 14, 15, 16, 17, 18]]
EXPECTED = np.array(ROWS, dtype=float).reshape(3, 2, 3)


def write(tmp_path, text, name="m.csv", encoding="utf-8"):
    p = tmp_path / name
    p.write_bytes(text.encode(encoding))
    return p


def table(header_lines, rows=ROWS, sep=",", frame=True, time=True, rate=100):
    lines = [sep.join(h) for h in header_lines]
    for i, row in enumerate(rows):
        cells = ([str(i + 1)] if frame else []) + ([f"{i / rate:.6f}"] if time else [])
        lines.append(sep.join(cells + [str(v) for v in row]))
    return "\n".join(lines) + "\n"


def coords(a="LASI", b="R.Toe.Tip", fmt="{}_{}"):
    return [fmt.format(n, x) for n in (a, b) for x in "XYZ"]


# --- header layouts ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "fmt", ["{}_{}", "{}:{}", "{} {}", "{}.{}", "{}_{}", "{}_{} (mm)", "{}:{} [mm]"]
)
@pytest.mark.parametrize("case", [str.upper, str.lower])
def test_single_header_suffix_styles(tmp_path, fmt, case):
    header = ["Frame", "Time"] + [
        fmt.format(n, case(x)) for n in ("LASI", "R.Toe.Tip") for x in "XYZ"
    ]
    d = read_csv(write(tmp_path, table([header])))
    assert d.names == ("LASI", "R.Toe.Tip")
    assert np.array_equal(d.positions, EXPECTED)
    assert (d.rate, d.unit, d.up, d.first_frame) == (100.0, "mm", None, 1)
    assert d.meta["unit_assumed"] is ("mm" not in fmt)


def test_names_with_dots_and_spaces_split_at_the_last_separator(tmp_path):
    header = ["Time"] + coords("Left Knee.Lat", "R.Toe.Tip")
    d = read_csv(write(tmp_path, table([header], frame=False)))
    assert d.names == ("Left Knee.Lat", "R.Toe.Tip")
    header = ["Time"] + coords("Left Knee", "R Toe", fmt="{} {}")
    assert read_csv(write(tmp_path, table([header], frame=False))).names == ("Left Knee", "R Toe")


@pytest.mark.parametrize("frame", ["Frame", "Frame#", "frame", "Field #"])
@pytest.mark.parametrize("time", ["Time", "Time (s)", "t", "TIME"])
def test_frame_and_time_column_names(tmp_path, frame, time):
    d = read_csv(write(tmp_path, table([[frame, time] + coords()])))
    assert d.rate == 100.0 and d.n_frames == 3 and d.names == ("LASI", "R.Toe.Tip")


def test_time_in_milliseconds(tmp_path):
    text = "Time (ms),A_X,A_Y,A_Z\n0,1,2,3\n8.333,1,2,3\n16.667,1,2,3\n25,1,2,3\n"
    assert read_csv(write(tmp_path, text)).rate == 120.0


def test_no_frame_or_time_column_needs_a_rate(tmp_path):
    path = write(tmp_path, table([coords()], frame=False, time=False))
    with pytest.raises(IkfitError, match=r"no time column; pass the frame rate \(rate=") as e:
        read_csv(path)
    assert e.value.path == str(path)
    d = read_csv(path, rate=250)
    assert d.rate == 250.0 and d.first_frame == 1 and d.meta["rate_from"] == "argument"
    assert np.array_equal(d.positions, EXPECTED)


def test_frame_column_sets_first_frame(tmp_path):
    text = table([["Frame", "Time"] + coords()]).replace("\n1,", "\n7,").replace("\n2,", "\n8,")
    text = text.replace("\n3,", "\n9,")
    assert read_csv(write(tmp_path, text)).first_frame == 7


@pytest.mark.parametrize(
    "names_row",
    [
        ["Frame", "Time", "LASI", "", "", "R.Toe.Tip", "", ""],
        ["", "", "LASI", "", "", "R.Toe.Tip", "", ""],
        ["", "", "LASI", "LASI", "LASI", "R.Toe.Tip", "R.Toe.Tip", "R.Toe.Tip"],
    ],
)
@pytest.mark.parametrize(
    "axes_row",
    [["", "", "X", "Y", "Z", "X", "Y", "Z"], ["Frame", "Time", "x", "y", "z", "x", "y", "z"],
     ["", "", "X1", "Y1", "Z1", "X2", "Y2", "Z2"]],
)  # fmt: skip
def test_names_row_and_xyz_row(tmp_path, names_row, axes_row):
    if not (names_row[0] or axes_row[0]):
        names_row, axes_row = names_row[:], axes_row[:]
        names_row[:2] = ["Frame", "Time"]
    d = read_csv(write(tmp_path, table([names_row, axes_row])))
    assert d.names == ("LASI", "R.Toe.Tip")
    assert np.array_equal(d.positions, EXPECTED) and d.rate == 100.0


def test_names_row_axes_in_another_order(tmp_path):
    text = table(
        [["", "A", "", "", "B", "", ""], ["Time", "Z", "X", "Y", "Y", "Z", "X"]], frame=False
    )
    d = read_csv(write(tmp_path, text))
    assert d.positions[0].tolist() == [[2, 3, 1], [6, 4, 5]]


def test_units_row_gives_the_unit(tmp_path):
    text = table([["", "", "A", "", "", "B", "", ""], ["Frame", "Time"] + ["X", "Y", "Z"] * 2,
                  ["", "s"] + ["m"] * 6])  # fmt: skip
    d = read_csv(write(tmp_path, text))
    assert d.unit == "m" and d.meta["unit_assumed"] is False and d.n_frames == 3


def test_unit_argument_wins_over_the_header(tmp_path):
    path = write(tmp_path, table([["Frame", "Time"] + coords(fmt="{}_{} (mm)")]))
    d = read_csv(path, unit="metres")
    assert d.unit == "m" and d.meta["unit_assumed"] is False
    with pytest.raises(IkfitError, match="unknown length unit 'parsec'"):
        read_csv(path, unit="parsec")


def test_conflicting_unit_hints_are_an_error(tmp_path):
    header = ["Time", "A_X (mm)", "A_Y (mm)", "A_Z (mm)", "B_X (m)", "B_Y (m)", "B_Z (m)"]
    with pytest.raises(IkfitError, match=r"several length units \(m, mm\)") as e:
        read_csv(write(tmp_path, table([header], frame=False)))
    assert e.value.line == 1


def test_up_argument(tmp_path):
    path = write(tmp_path, table([["Frame", "Time"] + coords()]))
    assert read_csv(path).up is None
    assert read_csv(path, up="Z").up == "z"
    with pytest.raises(IkfitError, match="up axis 'q'"):
        read_csv(path, up="q")


# --- delimiters, encodings, gaps --------------------------------------------------------------


@pytest.mark.parametrize("sep", [",", ";", "\t"])
def test_delimiters_are_sniffed(tmp_path, sep):
    d = read_csv(write(tmp_path, table([["Frame", "Time"] + coords()], sep=sep)))
    assert d.meta["delimiter"] == sep
    assert np.array_equal(d.positions, EXPECTED) and d.names == ("LASI", "R.Toe.Tip")


def test_semicolon_with_decimal_commas(tmp_path):
    text = "Frame;Time;A_X;A_Y;A_Z\n1;0,000;1,5;-2,25;3\n2;0,010;4;5;6\n3;0,020;7;8;9,125\n"
    d = read_csv(write(tmp_path, text))
    assert d.rate == 100.0
    assert d.positions[:, 0].tolist() == [[1.5, -2.25, 3], [4, 5, 6], [7, 8, 9.125]]


def test_names_with_commas_are_quoted(tmp_path):
    text = 'Time,"A,1_X","A,1_Y","A,1_Z"\n0,1,2,3\n0.01,4,5,6\n'
    d = read_csv(write(tmp_path, text))
    assert d.names == ("A,1",) and d.meta["delimiter"] == ","


def test_bom_and_crlf(tmp_path):
    text = table([["Frame", "Time"] + coords()]).replace("\n", "\r\n")
    p = tmp_path / "m.csv"
    p.write_bytes(b"\xef\xbb\xbf" + text.encode())
    d = read_csv(p)
    assert d.names == ("LASI", "R.Toe.Tip") and np.array_equal(d.positions, EXPECTED)


def test_latin1_names(tmp_path):
    text = (
        "Time,Genou_X,Genou_Y,Genou_Z,Hanché_X,Hanché_Y,Hanché_Z\n0,1,2,3,4,5,6\n0.01,1,2,3,4,5,6\n"
    )
    assert read_csv(write(tmp_path, text, encoding="latin-1")).names == ("Genou", "Hanché")


@pytest.mark.parametrize("gap", ["", "NaN", "nan", "0"])
def test_gap_styles(tmp_path, gap):
    rows = [[1, 2, 3, 4, 5, 6], [gap, gap, gap, 10, 11, 12], [13, 14, 15, gap, gap, gap]]
    d = read_csv(write(tmp_path, table([["Frame", "Time"] + coords()], rows=rows)))
    assert d.valid.tolist() == [[True, True], [False, True], [True, False]]
    assert d.meta["zero_gaps"] == (2 if gap == "0" else 0)
    assert d.positions[1, 1].tolist() == [10, 11, 12]


def test_partial_triple_reads_as_gap_with_a_warning(tmp_path):
    rows = [[1, "", 3, 4, 5, 6], [7, 8, 9, 10, 11, 12]]
    with pytest.warns(IkfitWarning, match="only some of X/Y/Z.*'LASI' in data row 1"):
        d = read_csv(write(tmp_path, table([["Frame", "Time"] + coords()], rows=rows)))
    assert d.valid.tolist() == [[False, True], [True, True]]


def test_blank_lines_and_trailing_delimiters(tmp_path):
    text = "\n\nTime,A_X,A_Y,A_Z,\n0,1,2,3,\n\n0.01,4,5,6,\n,,,,\n\n"
    d = read_csv(write(tmp_path, text))
    assert d.n_frames == 2 and d.positions[:, 0].tolist() == [[1, 2, 3], [4, 5, 6]]


def test_duplicate_marker_keeps_the_first_and_warns(tmp_path):
    header = ["Time", "A_X", "A_Y", "A_Z", "B_X", "B_Y", "B_Z", "A_X", "A_Y", "A_Z"]
    text = table([header], rows=[list(range(1, 10)), list(range(11, 20))], frame=False)
    with pytest.warns(IkfitWarning, match="'A' appear more than once.*keeping the first"):
        d = read_csv(write(tmp_path, text))
    assert d.names == ("A", "B")
    assert d.positions[:, 0].tolist() == [[1, 2, 3], [11, 12, 13]]


def test_duplicate_in_names_row_layout(tmp_path):
    text = table([["", "A", "", "", "A", "", ""], ["Time"] + ["X", "Y", "Z"] * 2], frame=False)
    with pytest.warns(IkfitWarning, match="'A' appear more than once"):
        assert read_csv(write(tmp_path, text)).names == ("A",)


# --- rate -------------------------------------------------------------------------------------


def test_rate_from_millisecond_rounded_times(tmp_path):
    """OpenSim-style times rounded to ms (0.017 s steps): the median step would say 58.8 Hz."""
    lines = ["Time,A_X,A_Y,A_Z"] + [f"{round(i / 60, 3):.3f},1,2,3" for i in range(151)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = read_csv(write(tmp_path, "\n".join(lines)))
    assert d.rate == 60.0 and d.meta["rate_from"] == "time column"


@pytest.mark.parametrize("rate", [29.97, 50.0, 59.94, 100.0, 120.0, 148.5, 250.0, 1000.0])
def test_rate_from_six_decimal_times_is_exact(tmp_path, rate):
    lines = ["Time,A_X,A_Y,A_Z"] + [f"{i / rate:.6f},1,2,3" for i in range(20)]
    assert read_csv(write(tmp_path, "\n".join(lines))).rate == rate


def test_coarse_times_give_the_simplest_rate_that_reproduces_them(tmp_path):
    lines = ["Time,A_X,A_Y,A_Z"] + [f"{i / 60:.2f},1,2,3" for i in range(4)]  # 0, .02, .03, .05
    assert read_csv(write(tmp_path, "\n".join(lines))).rate == 60.0
    # 1900.75 Hz over 6 frames of 6-decimal times: 1900 Hz would print 5 / 1900 = 0.002632, not
    # 0.002631, so it is no candidate; 1901 Hz prints every time the file holds (to a start offset
    # within the last digit), so the file cannot tell it from 1900.75 and 1901 is the simplest.
    lines = ["Time,A_X,A_Y,A_Z"] + [f"{i / 1900.75:.6f},1,2,3" for i in range(6)]
    assert read_csv(write(tmp_path, "\n".join(lines))).rate == 1901.0


def test_rate_argument_wins_and_a_disagreeing_time_column_warns(tmp_path):
    path = write(tmp_path, table([["Frame", "Time"] + coords()], rate=100))
    with pytest.warns(IkfitWarning, match="off the even 50 Hz grid.*implies 100 Hz"):
        d = read_csv(path, rate=50)
    assert d.rate == 50.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert read_csv(path, rate=100).rate == 100.0


def test_dropped_frame_is_an_error(tmp_path):
    lines = ["Time,A_X,A_Y,A_Z"] + [f"{i / 60:.6f},1,2,3" for i in (0, 1, 2, 4, 5, 6)]
    with pytest.raises(IkfitError, match="off the even.*dropped frame") as e:
        read_csv(write(tmp_path, "\n".join(lines)))
    assert e.value.line is not None and 3 <= e.value.line <= 7


@pytest.mark.parametrize("times", [("0", "0.01", "0.01"), ("0", "0.02", "0.01")])
def test_time_must_increase(tmp_path, times):
    lines = ["Time,A_X,A_Y,A_Z"] + [f"{t},1,2,3" for t in times]
    with pytest.raises(IkfitError, match="does not increase") as e:
        read_csv(write(tmp_path, "\n".join(lines)))
    assert e.value.line == 4 if times[1] == "0.01" else 3


@pytest.mark.parametrize("rate", [0, -10, math.inf, math.nan, "fast"])
def test_bad_rate_argument(tmp_path, rate):
    path = write(tmp_path, table([coords()], frame=False, time=False))
    with pytest.raises(IkfitError, match="rate"):
        read_csv(path, rate=rate)


def test_one_frame_without_rate(tmp_path):
    path = write(tmp_path, "Time,A_X,A_Y,A_Z\n0,1,2,3\n")
    with pytest.raises(IkfitError, match="one frame only; pass the frame rate"):
        read_csv(path)
    assert read_csv(path, rate=60).n_frames == 1


def test_non_consecutive_frames_warn(tmp_path):
    text = table([["Frame"] + coords()], time=False).replace("\n3,", "\n4,")
    with pytest.warns(IkfitWarning, match="frame 4 follows frame 2"):
        read_csv(write(tmp_path, text), rate=10)


# --- bad input --------------------------------------------------------------------------------

GOOD = "Frame,Time,A_X,A_Y,A_Z\n1,0.00,1,2,3\n2,0.01,4,5,6\n3,0.02,7,8,9\n"


@pytest.mark.parametrize(
    ("text", "line", "match"),
    [
        ("", None, "empty file"),
        ("\r\n \n\n", None, "empty file"),
        ("Frame,Time\n1,0\n2,0.01\n", 1, "no marker columns"),
        ("Frame,Time,A_X,A_Y,A_Z\n", 1, "no data rows"),
        (GOOD.replace("1,0.00,1,2,3", "1,0.00,1,2"), 2, "2 of|4 cells but the header has 5"),
        (GOOD.replace("4,5,6", "4,five,6"), 3, "marker 'A' Y: 'five' is not a number"),
        (GOOD.replace("4,5,6", "4,inf,6"), 3, "marker 'A' Y: 'inf' is infinite"),
        (GOOD.replace("4,5,6", "4,5,-Inf"), 3, "infinite"),
        (GOOD.replace("A_Z", "B_Z"), 1, "marker 'A' has X, Y but no Z"),
        (GOOD.replace("A_X", "A_Y"), 1, "marker 'A' has Y, Z but no X column"),
        (GOOD.replace("A_Y,A_Z", "B_Y,C_Z"), 1, "marker 'A' has X but no Y or Z"),
        (GOOD.replace("Time", "Speed"), 1, "column 2 'Speed': expected Frame, Time or a marker"),
        (GOOD.replace("Time,", "Time,,"), 1, "column 3 ''"),
        (GOOD.replace("Time", "Frame"), 1, "two frame columns"),
        (GOOD.replace("Frame", "t"), 1, "two time columns"),
        (GOOD.replace("\n2,0.01", "\n2.5,0.01"), 3, "frame number '2.5'"),
        (GOOD.replace("\n2,0.01", "\n2,"), 3, "no time in the time column"),
        (GOOD.replace("\n2,0.01", "\n2,soon"), 3, "time: 'soon' is not a number"),
        (GOOD.replace("7,8,9", "7,8,9,10"), 4, "value '10' in a column the header does not name"),
        ("Frame,Time (furlong),A_X,A_Y,A_Z\n1,0,1,2,3\n", 1, "Time \\(furlong\\)"),
        (",A,,\nX,Y,Z,X\n1,2,3,4\n", 1, "column 1 \\('X'\\) has no marker name above it"),
        ("A_X,A_Y,A_Z\n1,2,3\n", None, "no time column"),
    ],
)
def test_bad_input_names_file_and_line(tmp_path, text, line, match):
    path = write(tmp_path, text)
    with pytest.raises(IkfitError, match=match) as e:
        read_csv(path)
    assert str(e.value).startswith(str(path)) and e.value.path == str(path)
    assert e.value.line == line


def test_missing_file(tmp_path):
    with pytest.raises(IkfitError, match="file not found"):
        read_csv(tmp_path / "nope.csv")


# --- writer -----------------------------------------------------------------------------------


def _data(**kw):
    pos = np.array([[[1.0, 2.0, 3.0], [np.nan] * 3], [[4.0, 5.0, 6.0], [7.125, -8.5, 9.0]]])
    return MarkerData(**{"names": ("R.Toe.Tip", "Left, Knee"), "positions": pos, "rate": 50.0} | kw)


def test_writer_exact_bytes(tmp_path):
    out = tmp_path / "o.csv"
    write_csv(out, _data(unit="m", first_frame=3), precision=2)
    assert out.read_bytes().decode() == (
        'Frame,Time,R.Toe.Tip_X (m),R.Toe.Tip_Y (m),R.Toe.Tip_Z (m),"Left, Knee_X (m)",'
        '"Left, Knee_Y (m)","Left, Knee_Z (m)"\n'
        "3,0.040000,1.00,2.00,3.00,,,\n"
        "4,0.060000,4.00,5.00,6.00,7.12,-8.50,9.00\n"
    )


def test_write_read_keeps_metadata(tmp_path):
    out = tmp_path / "o.csv"
    d = _data(unit="cm", first_frame=5, rate=59.94)
    write_csv(out, d)
    back = read_csv(out)
    assert (back.names, back.rate, back.unit, back.first_frame) == (d.names, 59.94, "cm", 5)
    assert back.meta["unit_assumed"] is False and back.meta["rate_from"] == "time column"
    assert np.array_equal(back.positions, d.positions, equal_nan=True)


def test_real_trc_through_csv(data_dir, tmp_path):
    d = read_trc(data_dir / "opensim-gait2354" / "subject01_walk1.trc")
    out = tmp_path / "walk.csv"
    write_csv(out, d, precision=6)
    back = read_csv(out)
    assert back.names == d.names and back.rate == 60.0 and back.unit == "mm"
    assert np.array_equal(back.positions, d.positions)


def test_write_twice_identical_bytes_and_no_temp_files(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    write_csv(a, _data())
    write_csv(b, _data())
    write_csv(a, read_csv(a))
    assert a.read_bytes() == b.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "b.csv"]


def test_writer_refuses_to_overwrite_its_input(tmp_path):
    src = tmp_path / "in.csv"
    write_csv(src, _data())
    before = src.read_bytes()
    with pytest.raises(IkfitError, match="is the input file"):
        write_csv(src, read_csv(src), protect=(src,))
    assert src.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["in.csv"]


@pytest.mark.parametrize("name", ["a\tb", "", "A ", "A\nB"])
def test_writer_rejects_unwritable_names_and_leaves_target(tmp_path, name):
    out = tmp_path / "o.csv"
    out.write_text("old")
    with pytest.raises(IkfitError, match="marker name"):
        write_csv(out, _data(names=(name, "B")))
    assert out.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["o.csv"]


# --- property ---------------------------------------------------------------------------------

NAME = st.text(alphabet="ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789._-, ",
               min_size=1, max_size=12).map(str.strip).filter(bool)  # fmt: skip
RATE = st.sampled_from([24.0, 50.0, 59.94, 60.0, 100.0, 120.0, 240.0, 1000.0]) | st.floats(
    1.0, 2000.0
).map(lambda r: round(r, 2))


@st.composite
def marker_data(draw):
    names = draw(st.lists(NAME, min_size=1, max_size=6, unique=True))
    n = draw(st.integers(2, 12))
    values = st.floats(-5000, 5000, allow_nan=False)
    pos = np.array(draw(st.lists(values, min_size=n * len(names) * 3, max_size=n * len(names) * 3)))
    pos = pos.reshape(n, len(names), 3)
    gaps = np.array(draw(st.lists(st.booleans(), min_size=n * len(names), max_size=n * len(names))))
    pos[gaps.reshape(n, len(names))] = np.nan
    return MarkerData(
        names=names,
        positions=pos,
        rate=draw(RATE),
        unit=draw(st.sampled_from(["mm", "m", "cm", "in"])),
        first_frame=draw(st.integers(-5, 1000)),
    )


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(d=marker_data(), precision=st.integers(0, 8))
def test_property_round_trip(tmp_path, d, precision):
    out = tmp_path / "p.csv"
    write_csv(out, d, precision=precision)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        back = read_csv(out)
    assert back.names == d.names and back.unit == d.unit and back.first_frame == d.first_frame
    # Times carry 6 decimals, so the time column pins the rate only to an interval of half-width
    # rate^2 * 1e-6 / (frames - 1) around the end-to-end estimate; the reader's pick and the true
    # rate both lie inside it.
    assert abs(back.rate - d.rate) <= 2 * d.rate**2 * 1e-6 / (d.n_frames - 1) + 1e-9
    printed = np.array(
        [float(f"{v:.{precision}f}") if v == v else math.nan for v in d.positions.ravel()]
    ).reshape(d.positions.shape)
    printed[(printed == 0).all(axis=2)] = np.nan  # (0, 0, 0) reads as a gap by convention
    assert np.array_equal(back.positions, printed, equal_nan=True)
    write_csv(out, back, precision=precision)
    second = out.read_bytes()
    write_csv(out, read_csv(out), precision=precision)
    assert out.read_bytes() == second


def test_a_row_of_bare_delimiters_between_data_rows_is_a_frame_of_gaps(tmp_path):
    # as before the reader streamed its rows: only the file's trailing bare rows are dropped
    text = "Time,A_X,A_Y,A_Z\n0,1,2,3\n,,,\n0.02,4,5,6\n,,,\n"
    with pytest.raises(IkfitError, match="no time in the time column"):
        read_csv(write(tmp_path, text), rate=50)
    d = read_csv(write(tmp_path, "A_X,A_Y,A_Z\n1,2,3\n,,\n4,5,6\n,,\n"), rate=50)
    assert d.n_frames == 3 and d.valid[:, 0].tolist() == [True, False, True]
    # tab-separated: a line of tabs is blank to str.strip but a row to the reader
    d = read_csv(write(tmp_path, "A_X\tA_Y\tA_Z\n1\t2\t3\n\t\t\n4\t5\t6\n"), rate=50)
    assert d.n_frames == 3 and d.valid[:, 0].tolist() == [True, False, True]


@pytest.mark.parametrize("fmt", ["trc", "csv"])
def test_a_long_capture_is_read_without_holding_its_cells(tmp_path, fmt):
    # The text readers parse each row into the positions array as it comes, walking the file
    # (``TextLines``), not holding its text: an hour at 120 Hz is half a billion cells, which
    # held as Python strings took 5-7x the file and the array together (40,000 frames x 44
    # markers: 724 MiB to read a 46 MB TRC); the text held whole, 1.4x; neither, 0.65x.
    import tracemalloc

    from ikfit.io._trc import read_trc, write_trc

    rng = np.random.default_rng(0)
    p = rng.normal(size=(4000, 20, 3)) * 100
    p[rng.random(p.shape[:2]) < 0.03] = np.nan
    data = MarkerData(tuple(f"M{k}" for k in range(20)), p, 100.0, unit="mm", up="y")
    path = tmp_path / f"long.{fmt}"
    (write_trc if fmt == "trc" else write_csv)(path, data)
    reader = read_trc if fmt == "trc" else read_csv
    tracemalloc.start()
    try:
        back = reader(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    np.testing.assert_allclose(back.positions, p, atol=1e-5)
    assert peak < back.positions.nbytes + 0.5 * path.stat().st_size  # the text is not held


@pytest.mark.parametrize(
    "raw",
    [
        b"a\nb\n",
        b"a\r\nb\r\n",
        b"a\rb",
        b"\xef\xbb\xbfFrame,Time\n1,0\n",  # a UTF-8 BOM
        b"M\xe9,x\n1,2\n",  # not UTF-8: Windows' code page
        b"x\n\n\n",
        b"y" * 8191 + b"\r\nz\r\n",  # a CRLF across the reader's buffer
        b"".join(b"%d\r\n" % k for k in range(300)),  # past the lines kept from the first walk
    ],
)
def test_text_lines_walk_the_file_as_the_whole_text_splits(tmp_path, raw):
    # TextLines reads a file's lines from the file each time they are walked; they are what
    # decoding the whole text and splitting it gives (the readers' reading before it)
    from ikfit.io._tabular import TextLines

    path = tmp_path / "t.txt"
    path.write_bytes(raw)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("cp1252", errors="replace")
    want = text.replace("\r\n", "\n").replace("\r", "\n").split("\n")
    if want[-1] == "":
        want.pop()
    lines = TextLines(path)
    assert list(lines) == want and len(lines) == len(want)
    assert [lines[i] for i in range(len(want))] == want
    assert lines[-1] == want[-1] and list(lines[1:]) == want[1:]
    with pytest.raises(IndexError):
        lines[len(want)]
