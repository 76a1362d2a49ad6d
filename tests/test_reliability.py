"""Bad input as users make it: every case either works where a user would expect it to, or fails
with one line (``ikfit: error: FILE[:LINE]: what was expected``), exit code 2, no traceback, no
output file, the input untouched; the library raises IkfitError and nothing else. Then: nothing is
ever lost (every writer is atomic, a killed run leaves the old file or a complete new one, stale
temporaries of a killed run are cleaned), runs are byte-for-byte repeatable, no NaN or Inf is ever
written, and a fit that cannot be right says why.

The capture behind the cases is the built-in demo walk (10 markers, 300 frames, 60 Hz, mm, Z up)
written in each format and then damaged, so the cases that fit share one compiled shape.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from ikfit import (
    IkfitError,
    IkfitWarning,
    demo_markers,
    read_bvh,
    read_markers,
    write_bvh,
    write_csv,
    write_trc,
)
from ikfit._atomic import remove_stale_temporaries
from ikfit._cli import main
from ikfit._pipeline import run, write_text
from ikfit._presets import paper_skeleton
from ikfit._viewer import write_viewer

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
NAMES = ("LSHO", "RSHO", "LTHI", "RTHI", "LKNE", "RKNE", "LANK", "RANK", "LTOE", "RTOE")
PAPER_JOINTS = {
    "LSHO": "Left Shoulder", "RSHO": "Right Shoulder", "LTHI": "Left Thigh",
    "RTHI": "Right Thigh", "LKNE": "Left Shin", "RKNE": "Right Shin", "LANK": "Left Foot",
    "RANK": "Right Foot", "LTOE": "Left Toe", "RTOE": "Right Toe",
}  # fmt: skip


# -- the demo capture in every format -----------------------------------------------------------


def _cells(row) -> list[str]:
    return ["" if not np.isfinite(v) else f"{v:.5f}" for v in row]


def qtm_tsv(data) -> str:
    n, m = data.n_frames, data.n_markers
    head = [
        f"NO_OF_FRAMES\t{n}", "NO_OF_CAMERAS\t8", f"NO_OF_MARKERS\t{m}",
        f"FREQUENCY\t{data.rate:g}", "NO_OF_ANALOG\t0", "ANALOG_FREQUENCY\t0",
        "DESCRIPTION\t--", "TIME_STAMP\t2024-01-02, 03:04:05.678\t1.0", "DATA_INCLUDED\t3D",
        "MARKER_NAMES\t" + "\t".join(data.names),
        "Frame\tTime\t" + "\t".join(f"{k} {a}" for k in data.names for a in "XYZ"),
    ]  # fmt: skip
    rows = [
        "\t".join([str(i + 1), f"{i / data.rate:.5f}", *_cells(data.positions[i].ravel())])
        for i in range(n)
    ]
    return "\n".join(head + rows) + "\n"


def vicon_csv(data) -> str:
    head = [
        "Trajectories",
        f"{data.rate:g}",
        ",," + ",".join(f"Walker:{k},," for k in data.names),
        "Frame,Sub Frame," + ",".join("X,Y,Z" for _ in data.names),
        ",," + ",".join("mm,mm,mm" for _ in data.names),
    ]
    rows = [
        ",".join([str(i + 1), "0", *_cells(data.positions[i].ravel())])
        for i in range(data.n_frames)
    ]
    return "\n".join(head + rows) + "\n"


def motive_csv(data) -> str:
    y_up = data.to_unit("m").to_y_up("z")  # Motive's world is metres, Y up
    m = data.n_markers
    meta = (
        "Format Version,1.23,Take Name,demo,Capture Frame Rate,60.000000,"
        f"Export Frame Rate,60.000000,Total Exported Frames,{data.n_frames},"
        "Rotation Type,Quaternion,Length Units,Meters,Coordinate Space,Global"
    )
    head = [
        meta,
        "",
        ",Type," + ",".join(["Marker"] * 3 * m),
        ",Name," + ",".join(f"Walker:{k}" for k in data.names for _ in range(3)),
        ",ID," + ",".join(f"1:{j}" for j in range(m) for _ in range(3)),
        ",," + ",".join(["Position"] * 3 * m),
        "Frame,Time (Seconds)," + ",".join("X,Y,Z" for _ in range(m)),
    ]
    rows = [
        ",".join([str(i), f"{i / 60:.6f}", *(f"{v:.6f}" for v in y_up.positions[i].ravel())])
        for i in range(data.n_frames)
    ]
    return "\n".join(head + rows) + "\n"


def c3d_bytes(data, folder: Path) -> bytes:
    ezc3d = pytest.importorskip("ezc3d")
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [data.rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(data.names)
    c.add_parameter("POINT", "UNITS", ["mm"])
    pts = np.ones((4, data.n_markers, data.n_frames))
    pts[:3] = np.transpose(data.positions, (2, 1, 0))
    c["data"]["points"] = pts
    path = folder / "demo.c3d"
    c.write(str(path))
    return path.read_bytes()


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> dict:
    """The demo capture as bytes of each format, and the MarkerData itself."""
    folder = tmp_path_factory.mktemp("formats")
    data, _ = demo_markers()
    write_csv(folder / "demo.csv", data)
    write_trc(folder / "demo.trc", data)
    return {
        "data": data,
        "csv": (folder / "demo.csv").read_bytes(),
        "trc": (folder / "demo.trc").read_bytes(),
        "tsv": qtm_tsv(data).encode(),
        "vicon": vicon_csv(data).encode(),
        "motive": motive_csv(data).encode(),
        "c3d": c3d_bytes(data, folder),
    }


# -- damage -------------------------------------------------------------------------------------


def lines_of(raw: bytes) -> list[bytes]:
    return raw.split(b"\n")


def edit_line(raw: bytes, index: int, fn: Callable[[bytes], bytes]) -> bytes:
    lines = lines_of(raw)
    lines[index] = fn(lines[index])
    return b"\n".join(lines)


def edit_cell(raw: bytes, index: int, column: int, value: bytes, sep: bytes) -> bytes:
    def fn(line: bytes) -> bytes:
        cells = line.split(sep)
        cells[column] = value
        return sep.join(cells)

    return edit_line(raw, index, fn)


def trc_value(raw: bytes, column: int, value: bytes) -> bytes:
    """Change a cell of the TRC values row (DataRate, CameraRate, NumFrames, NumMarkers, Units)."""
    return edit_cell(raw, 2, column, value, b"\t")


def keep_rows(raw: bytes, header_lines: int, n: int) -> bytes:
    lines = [ln for ln in lines_of(raw) if ln]
    return b"\n".join(lines[: header_lines + n]) + b"\n"


def all_gaps_csv(raw: bytes) -> bytes:
    lines = [ln for ln in lines_of(raw) if ln]
    rows = [b",".join(ln.split(b",")[:2] + [b""] * 30) for ln in lines[1:]]
    return b"\n".join([lines[0], *rows]) + b"\n"


def random_bytes(n: int, seed: int) -> bytes:
    return np.random.default_rng(seed).bytes(n)


def random_text(n: int, seed: int) -> bytes:
    return bytes(np.random.default_rng(seed).integers(32, 127, n, dtype=np.uint8))


def unicode_names(raw: bytes) -> bytes:
    head, _, rest = raw.partition(b"\n")
    for k in NAMES:
        head = head.replace(f"{k}_".encode(), f"{k}-\u00e9\u2192\u5f8c_".encode())
    return head + b"\n" + rest


def paper_toml(markers: dict[str, str] | None = None, extra: str = "") -> str:
    markers = markers or PAPER_JOINTS
    body = "".join(f'"{k}" = {{ joint = "{j}" }}\n' for k, j in markers.items())
    lock = (
        '[solver]\nlock = ["Hip:Xrotation", "Abdomen", "Left Collar", "Right Collar", '
        '"Left Thigh:Yrotation", "Right Thigh:Yrotation", "Left Shin:Yrotation", '
        '"Right Shin:Yrotation", "Left Foot:Yrotation", "Right Foot:Yrotation"]\n'
    )
    return '[skeleton]\npreset = "paper"\n[markers]\n' + body + lock + extra


def bad_skeleton_bvh(frames_declared: int) -> bytes:
    from ikfit import format_bvh

    sk = paper_skeleton()
    text = format_bvh(sk, np.zeros((3, sk.n_channels)), 1 / 60)
    return text.replace("Frames: 3", f"Frames: {frames_declared}").encode()


# -- the corpus ---------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Case:
    id: str
    name: str  # the input's file name (may contain spaces)
    make: Callable[[dict], bytes]
    args: tuple[str, ...] = ("-c", "paper")
    ok: bool = False  # the run works (exit 0, a BVH of `frames` frames)
    words: tuple[str, ...] = ()  # the error line (or, for ok, stderr) contains each
    read_ok: bool | None = None  # read_markers: True works, False IkfitError, None either
    frames: int = 300
    files: tuple[tuple[str, Callable[[dict], bytes]], ...] = ()  # more files beside the input
    line: int | None = None  # the error names this line: "FILE:LINE:"


def _trc(d):
    return d["trc"]


def _csv(d):
    return d["csv"]


CASES = [
    # empty and random files under every extension
    *[
        Case(f"empty{ext}", f"trial{ext}", lambda d: b"", words=("empty",), read_ok=False)
        for ext in (".c3d", ".trc", ".csv", ".tsv", ".bvh")
    ],
    *[
        Case(f"random{ext}", f"trial{ext}", lambda d, s=k: random_bytes(4096, s),
             words=("binary",), read_ok=False)
        for k, ext in enumerate((".c3d", ".trc", ".csv", ".tsv", ".bvh"))
    ],  # fmt: skip
    Case("random-text.csv", "trial.csv", lambda d: random_text(5000, 7),
         words=("expected Frame, Time or a marker coordinate",), read_ok=False, line=1),
    # truncated files
    Case("c3d-cut-in-half", "cut.c3d", lambda d: d["c3d"][: len(d["c3d"]) // 2],
         words=("cut short", "declares 300 frames"), read_ok=False),
    Case("c3d-header-only", "head.c3d", lambda d: d["c3d"][:512],
         words=("not a readable C3D",), read_ok=False),
    Case("trc-cut-in-half", "cut.trc", lambda d: d["trc"][: len(d["trc"]) // 2],
         words=("NumFrames is 300",), read_ok=False, line=3),
    Case("trc-last-row-cut-in-a-triple", "cut.trc",
         lambda d: d["trc"].rstrip(b"\n").rsplit(b"\t", 5)[0] + b"\n",
         words=("cut short inside marker",), read_ok=False, line=306),
    Case("csv-last-row-cut", "cut.csv", lambda d: d["csv"].rstrip(b"\n").rsplit(b",", 4)[0],
         words=("cut short",), read_ok=False, line=301),
    # header counts that disagree with the data
    Case("trc-numframes-500", "walk.trc", lambda d: trc_value(d["trc"], 2, b"500"),
         words=("NumFrames is 500 but the file has 300 data rows",), read_ok=False, line=3),
    Case("trc-numframes-one-off-warns", "walk.trc", lambda d: trc_value(d["trc"], 2, b"301"),
         ok=True, words=("NumFrames is 301",), read_ok=True),
    Case("trc-nummarkers-11", "walk.trc", lambda d: trc_value(d["trc"], 3, b"11"),
         words=("NumMarkers is 11",), read_ok=False, line=4),
    Case("qtm-no-of-frames-350", "walk.tsv",
         lambda d: d["tsv"].replace(b"NO_OF_FRAMES\t300", b"NO_OF_FRAMES\t350"),
         words=("NO_OF_FRAMES is 350", "300 data rows"), read_ok=False, line=1),
    Case("skeleton-bvh-frames-9-of-3", "walk.csv", _csv,
         args=("-c", "{dir}/cfg.toml"), words=("bad.bvh", "Frames: 9 but 3 rows"),
         files=(("bad.bvh", lambda d: bad_skeleton_bvh(9)),
                ("cfg.toml", lambda d: paper_toml().replace(
                    'preset = "paper"', 'bvh = "bad.bvh"\nunit = "in"').encode()))),
    # cells that are not coordinates
    Case("csv-text-cell", "walk.csv", lambda d: edit_cell(d["csv"], 10, 5, b"12.3.4", b","),
         words=("'12.3.4' is not a number", "RSHO"), read_ok=False, line=11),
    Case("trc-text-cell", "walk.trc", lambda d: edit_cell(d["trc"], 20, 4, b"abc", b"\t"),
         words=("'abc' is not a number",), read_ok=False, line=21),
    Case("qtm-text-cell", "walk.tsv", lambda d: edit_cell(d["tsv"], 30, 4, b"x1", b"\t"),
         words=("'x1' is not a number",), read_ok=False, line=31),
    Case("vicon-text-cell", "walk.csv", lambda d: edit_cell(d["vicon"], 9, 3, b"?", b","),
         words=("'?' is not a number",), read_ok=False, line=10),
    Case("csv-inf", "walk.csv", lambda d: edit_cell(d["csv"], 10, 5, b"inf", b","),
         words=("infinite",), read_ok=False, line=11),
    Case("trc-minus-inf", "walk.trc", lambda d: edit_cell(d["trc"], 20, 4, b"-Infinity", b"\t"),
         words=("infinite",), read_ok=False, line=21),
    Case("qtm-inf", "walk.tsv", lambda d: edit_cell(d["tsv"], 30, 4, b"inf", b"\t"),
         words=("infinite",), read_ok=False, line=31),
    # gaps work
    Case("csv-nan-cell", "walk.csv", lambda d: edit_cell(d["csv"], 10, 5, b"NaN", b","),
         ok=True, read_ok=True),
    Case("csv-empty-cells", "walk.csv",
         lambda d: edit_cell(edit_cell(d["csv"], 10, 5, b"", b","), 50, 20, b"", b","),
         ok=True, read_ok=True),
    Case("trc-nan-triple", "walk.trc",
         lambda d: edit_line(d["trc"], 40, lambda ln: ln.replace(ln.split(b"\t")[2], b"NaN", 1)),
         ok=True, read_ok=True),
    Case("csv-all-markers-missing", "gaps.csv", lambda d: all_gaps_csv(d["csv"]),
         words=("missing in every frame",), read_ok=True),
    Case("csv-all-markers-missing-up-given", "gaps.csv", lambda d: all_gaps_csv(d["csv"]),
         args=("-c", "paper", "--up", "z"), words=("missing in every frame",), read_ok=True),
    # a single frame
    Case("trc-single-frame", "static.trc",
         lambda d: trc_value(trc_value(keep_rows(d["trc"], 5, 1), 2, b"1"), 7, b"1"),
         ok=True, frames=1, read_ok=True),
    Case("csv-single-frame-needs-a-rate", "static.csv", lambda d: keep_rows(d["csv"], 1, 1),
         words=("one frame only", "--rate"), read_ok=False),
    Case("csv-single-frame-with-rate", "static.csv", lambda d: keep_rows(d["csv"], 1, 1),
         args=("-c", "paper", "--rate", "60"), ok=True, frames=1),
    # names
    Case("trc-duplicate-names", "dup.trc",
         lambda d: edit_line(d["trc"], 3, lambda ln: ln.replace(b"RSHO", b"LSHO")),
         words=("'LSHO'", "more than once"), read_ok=False, line=4),
    Case("csv-duplicate-names-warn", "dup.csv",
         lambda d: edit_line(d["csv"], 0, lambda ln: ln.replace(b"RSHO", b"LSHO")),
         ok=True, words=("'LSHO' appear more than once", "RSHO"), read_ok=True),
    Case("csv-unicode-names", "walk.csv", lambda d: unicode_names(d["csv"]),
         args=("-c", "{dir}/unicode.toml"), ok=True, read_ok=True,
         files=(("unicode.toml", lambda d: paper_toml(
             {f"{k}-\u00e9\u2192\u5f8c": j for k, j in PAPER_JOINTS.items()}).encode()),)),
    # rates and units
    Case("trc-rate-zero", "walk.trc", lambda d: trc_value(d["trc"], 0, b"0"),
         words=("DataRate", "positive"), read_ok=False, line=3),
    Case("trc-rate-negative", "walk.trc", lambda d: trc_value(d["trc"], 0, b"-60"),
         words=("DataRate", "positive"), read_ok=False, line=3),
    Case("qtm-frequency-zero", "walk.tsv",
         lambda d: d["tsv"].replace(b"FREQUENCY\t60", b"FREQUENCY\t0"),
         words=("FREQUENCY", "positive"), read_ok=False, line=4),
    Case("cli-rate-zero", "static.csv", lambda d: keep_rows(d["csv"], 1, 1),
         args=("-c", "paper", "--rate", "0"), words=("rate", "positive")),
    Case("trc-units-furlongs", "walk.trc", lambda d: trc_value(d["trc"], 4, b"furlongs"),
         words=("'furlongs'", "mm, cm, m or in"), read_ok=False, line=3),
    # encodings and line endings work
    Case("csv-crlf-and-bom", "walk.csv", lambda d: b"\xef\xbb\xbf" + d["csv"].replace(b"\n", b"\r\n"),
         ok=True, read_ok=True),
    Case("trc-crlf", "walk.trc", lambda d: d["trc"].replace(b"\n", b"\r\n"), ok=True, read_ok=True),
    Case("qtm-bom-crlf", "walk.tsv", lambda d: b"\xef\xbb\xbf" + d["tsv"].replace(b"\n", b"\r\n"),
         ok=True, read_ok=True),
    Case("path-with-spaces", "my walk 1.csv", _csv, ok=True, read_ok=True),
    # every other format of the same capture works
    Case("c3d-works", "walk.c3d", lambda d: d["c3d"], ok=True, read_ok=True),
    Case("vicon-works", "walk.csv", lambda d: d["vicon"], ok=True, read_ok=True),
    Case("motive-works", "walk.csv", lambda d: d["motive"], ok=True, read_ok=True),
    # configs
    Case("config-typo-in-key", "walk.csv", _csv, args=("-c", "{dir}/cfg.toml"),
         words=("cfg.toml", "unknown key 'max_step'"),
         files=(("cfg.toml", lambda d: paper_toml(extra="max_step = 5\n").encode()),)),
    Case("config-unknown-section", "walk.csv", _csv, args=("-c", "{dir}/cfg.toml"),
         words=("cfg.toml", "unknown section [solvr]"),
         files=(("cfg.toml", lambda d: (paper_toml() + "[solvr]\nx = 1\n").encode()),)),
    Case("config-marker-on-unknown-joint", "walk.csv", _csv, args=("-c", "{dir}/cfg.toml"),
         words=("cfg.toml", "LKNE", "no joint 'Left Knee'"),
         files=(("cfg.toml", lambda d: paper_toml(
             {**PAPER_JOINTS, "LKNE": "Left Knee"}).encode()),)),
    Case("config-marker-unknown-key", "walk.csv", _csv, args=("-c", "{dir}/cfg.toml"),
         words=("cfg.toml", "unknown key 'ofset'"),
         files=(("cfg.toml", lambda d: paper_toml().replace(
             '"LSHO" = { joint = "Left Shoulder" }',
             '"LSHO" = { joint = "Left Shoulder", ofset = [0, 0, 1] }').encode()),)),
    Case("config-not-toml", "walk.csv", _csv, args=("-c", "{dir}/cfg.toml"),
         words=("cfg.toml", "not valid TOML"), files=(("cfg.toml", lambda d: b"[skeleton\n"),)),
    Case("config-file-missing", "walk.csv", _csv, args=("-c", "{dir}/nope.toml"),
         words=("nope.toml", "cannot read config")),
    Case("config-unknown-preset", "walk.csv", _csv, args=("-c", "paperr"),
         words=("unknown preset 'paperr'", "paper")),
]  # fmt: skip


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.strip()]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, demo, tmp_path, capsys):
    src = tmp_path / "in"
    out_dir = tmp_path / "out"
    src.mkdir()
    out_dir.mkdir()
    path = src / case.name
    path.write_bytes(case.make(demo))
    for name, make in case.files:
        (src / name).write_bytes(make(demo))
    before = _snapshot(src)
    out = out_dir / "result.bvh"
    args = [a.replace("{dir}", str(src)) for a in case.args]

    code = main(["run", str(path), *args, "-o", str(out)])
    err = capsys.readouterr().err
    lines = _lines(err)

    assert _snapshot(src) == before  # the input untouched, nothing added beside it
    assert "Traceback" not in err
    assert all(ln.startswith(("ikfit: warning: ", "ikfit: error: ")) for ln in lines), err
    if case.ok:
        assert code == 0, err
        assert sorted(p.name for p in out_dir.iterdir()) == ["result.bvh"]
        bvh = read_bvh(out, unit="in")
        assert bvh.n_frames == case.frames
        assert np.isfinite(bvh.motion).all()
        assert bvh.frame_time == pytest.approx(1 / 60)
        for word in case.words:
            assert word in err
        assert not any(ln.startswith("ikfit: error: ") for ln in lines)
    else:
        assert code == 2
        errors = [ln for ln in lines if ln.startswith("ikfit: error: ")]
        assert len(errors) == 1 and errors[0] == lines[-1], err
        line = errors[0]
        assert len(line) < 700
        named = case.files[0][0] if case.files and case.id.startswith("skeleton") else None
        if named is None and not case.id.startswith(("config-", "cli-")):
            assert str(path) in line  # names the file
        if case.line is not None:
            assert f"{path}:{case.line}: " in line
        for word in case.words:
            assert word in line, line
        assert list(out_dir.iterdir()) == []  # no output, no temporary file

    if case.read_ok is not None:  # the library: the reader alone
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if case.read_ok:
                data = read_markers(path)
                assert data.n_frames == case.frames and data.n_markers >= 9
            else:
                with pytest.raises(IkfitError) as info:
                    read_markers(path)
                assert str(path) in str(info.value)


def test_corpus_has_at_least_30_cases_that_fail_and_some_that_work():
    assert sum(not c.ok for c in CASES) >= 30
    assert sum(c.ok for c in CASES) >= 10
    assert len({c.id for c in CASES}) == len(CASES)


# -- the command line and the output path -------------------------------------------------------


def _one_error(capsys) -> str:
    err = capsys.readouterr().err
    lines = _lines(err)
    assert "Traceback" not in err
    assert lines and lines[-1].startswith("ikfit: error: "), err
    assert all(ln.startswith("ikfit: warning: ") for ln in lines[:-1]), err
    return lines[-1]


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["run", "x.csv", "--rate", "abc"], ("--rate", "'abc'", "ikfit run --help")),
        (["run", "x.csv", "--method", "fastest"], ("--method", "'fastest'")),
        (["run", "x.csv", "--up", "w"], ("--up", "'w'")),
        (["frobnicate"], ("invalid choice", "'frobnicate'")),
        ([], ("required",)),
        (["run"], ("needs an input file",)),
    ],
)
def test_command_line_mistakes_are_one_line_and_exit_2(argv, words, capsys):
    assert main(argv) == 2
    line = _one_error(capsys)
    for word in words:
        assert word in line


@pytest.fixture
def walk(demo, tmp_path) -> Path:
    path = tmp_path / "in" / "walk.csv"
    path.parent.mkdir()
    path.write_bytes(demo["csv"])
    return path


def test_output_folder_missing_or_a_file(walk, capsys):
    assert main(["run", str(walk), "-o", str(walk.parent / "no" / "x.bvh")]) == 2
    assert "does not exist" in _one_error(capsys)
    assert main(["run", str(walk), "-o", str(walk / "x.bvh")]) == 2  # under a regular file
    assert "is a file, not a folder" in _one_error(capsys)
    assert sorted(p.name for p in walk.parent.iterdir()) == ["walk.csv"]


def _cannot_create_in(folder: Path) -> bool:
    try:
        fd, probe = tempfile.mkstemp(dir=folder)
    except OSError:
        return True
    os.close(fd)
    os.unlink(probe)
    return False


def test_read_only_output_folder(walk, tmp_path, capsys):
    """A folder the writer cannot create a file in: a 0555 folder, or where chmod does not stop
    this user (root), sysfs, where the kernel lets nobody, root included, create a file."""
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        if not _cannot_create_in(folder):  # root
            folder = Path("/sys")
            if not (folder.is_dir() and _cannot_create_in(folder)):
                pytest.skip("chmod 0555 does not stop this user and there is no sysfs (Linux)")
        before = sorted(os.listdir(folder))
        assert main(["run", str(walk), "-c", "paper", "-o", str(folder / "x.bvh")]) == 2
        assert f"cannot write in {folder}" in _one_error(capsys)
        assert sorted(os.listdir(folder)) == before
    finally:
        (tmp_path / "ro").chmod(0o755)


def test_output_equal_to_the_input_however_spelt(walk, capsys):
    before = walk.read_bytes()
    link = walk.parent / "link.csv"
    link.symlink_to(walk)
    hard = walk.parent / "hard.csv"
    os.link(walk, hard)
    spellings = [str(walk), str(walk.parent / ".." / "in" / "walk.csv"), str(link), str(hard)]
    for out in spellings:
        assert main(["run", str(walk), "-c", "paper", "-o", out]) == 2
        assert "is the input" in _one_error(capsys)
    # a capture named .bvh: the default output (INPUT with .bvh) is the input itself
    named = walk.parent / "walk.bvh"
    named.write_bytes(before)
    assert main(["run", str(named), "-c", "paper"]) == 2
    assert "is the input" in _one_error(capsys)
    assert walk.read_bytes() == before and named.read_bytes() == before
    assert sorted(p.name for p in walk.parent.iterdir()) == [
        "hard.csv", "link.csv", "walk.bvh", "walk.csv"
    ]  # fmt: skip


def _motion_text(frames: int, *, value: str = "0") -> bytes:
    sk = paper_skeleton()
    from ikfit import format_bvh

    text = format_bvh(sk, np.zeros((frames, sk.n_channels)), 1 / 60)
    head, _, motion = text.partition("Frame Time: ")
    time_line, _, rows = motion.partition("\n")
    return (head + "Frame Time: 0.02\n" + rows.replace("0.000000", value, 1)).encode()


@pytest.mark.parametrize(
    ("content", "words"),
    [
        (b"", ("expected HIERARCHY",)),
        (random_bytes(3000, 11), ("UTF-8",)),
        (random_text(3000, 12), ("expected HIERARCHY",)),
        (_motion_text(4)[:-40], ("truncated motion",)),
        (_motion_text(4).replace(b"Frames: 4", b"Frames: 9"), ("Frames: 9 but 4 rows",)),
        (_motion_text(4, value="nan"), ("'nan'", "finite")),
        (_motion_text(4, value="1e999"), ("out of range",)),
        (_motion_text(4).replace(b"Frame Time: 0.02", b"Frame Time: 0"), ("positive",)),
        (_motion_text(4).split(b"MOTION")[0], ("missing MOTION",)),
    ],
    ids=["empty", "random", "random-text", "cut", "frames-off", "nan", "overflow",
         "frame-time-0", "no-motion"],
)  # fmt: skip
def test_bad_bvh_for_view_and_read_bvh(tmp_path, capsys, content, words):
    path = tmp_path / "bad.bvh"
    path.write_bytes(content)
    assert main(["view", str(path), "--unit", "in", "-o", str(tmp_path / "v.html")]) == 2
    line = _one_error(capsys)
    assert str(path) in line
    for word in words:
        assert word in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.bvh"]
    with pytest.raises(IkfitError, match="bad.bvh"):
        read_bvh(path, unit="in")


# -- nothing lost -------------------------------------------------------------------------------


def _writers(demo):
    data = demo["data"]
    sk = paper_skeleton()
    motion = np.zeros((5, sk.n_channels))
    from ikfit import Bvh

    def picture(kind):
        def draw(p):
            pytest.importorskip("matplotlib")
            if kind == "mp4":
                pytest.importorskip("imageio_ffmpeg", reason="MP4 needs imageio-ffmpeg")
            from ikfit._render import render_animation, render_strip

            bvh = Bvh(sk, motion, 1 / 60)
            if kind == "png":
                return render_strip(bvh, p, n=2)
            return render_animation(bvh, p, size_px=96)

        return draw

    return {
        "write_bvh": lambda p: write_bvh(p, sk, motion, 1 / 60),
        "write_trc": lambda p: write_trc(p, data),
        "write_csv": lambda p: write_csv(p, data),
        "write_viewer": lambda p: write_viewer(Bvh(sk, motion, 1 / 60), p, unit="in"),
        "write_text": lambda p: write_text(p, "result\n"),
        "render_mp4": picture("mp4"),
        "render_gif": picture("gif"),
        "render_png": picture("png"),
    }


WRITERS = ["write_bvh", "write_trc", "write_csv", "write_viewer", "write_text", "render_mp4",
           "render_gif", "render_png"]  # fmt: skip


def _target(tmp_path, writer):
    return tmp_path / (
        "out." + (writer[len("render_") :] if writer.startswith("render_") else "file")
    )


@pytest.mark.parametrize("writer", WRITERS)
def test_every_writer_is_atomic(writer, demo, tmp_path, monkeypatch):
    """A disk that fails at the last moment (fsync: ENOSPC) leaves the old file whole, no
    temporary file, and an IkfitError: only a write through atomic_write behaves so."""
    import errno

    import ikfit._atomic as atomic

    target = _target(tmp_path, writer)
    target.write_bytes(b"the old bytes\n")

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic.os, "fsync", full)
    with pytest.raises(IkfitError, match="No space left on device"):
        _writers(demo)[writer](target)
    assert target.read_bytes() == b"the old bytes\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == [target.name]
    monkeypatch.undo()
    _writers(demo)[writer](target)  # and with a working disk it writes
    assert target.read_bytes() != b"the old bytes\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == [target.name]


@pytest.mark.parametrize("writer", WRITERS)
def test_every_output_gets_the_permissions_a_plain_write_gives(writer, demo, tmp_path):
    """Not the temporary file's 0600: a new output gets what ``open(path, "w")`` gives under the
    umask (measured here on a plain file, not computed), and a replaced output keeps its mode,
    as a plain write leaves it."""
    import stat

    def mode(p):
        return stat.S_IMODE(os.stat(p).st_mode)

    old_umask = os.umask(0o027)
    try:
        plain = tmp_path / "plain"
        plain.write_text("x")  # the reference: a plain write, under the same umask
        target = _target(tmp_path, writer)
        _writers(demo)[writer](target)
        assert mode(target) == mode(plain) == 0o640
        os.chmod(target, 0o604)  # the user's own choice on existing files ...
        os.chmod(plain, 0o604)
        plain.write_text("y")  # ... which a plain write keeps
        _writers(demo)[writer](target)
        assert mode(target) == mode(plain) == 0o604
    finally:
        os.umask(old_umask)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["plain", target.name])


def test_a_full_disk_during_a_run_is_one_line(walk, tmp_path, monkeypatch, capsys):
    import errno

    import ikfit._atomic as atomic

    out = tmp_path / "out.bvh"
    out.write_bytes(b"old\n")

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic.os, "fsync", full)
    assert main(["run", str(walk), "-c", "paper", "-o", str(out)]) == 2
    assert "No space left on device" in _one_error(capsys)
    assert out.read_bytes() == b"old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in", "out.bvh"]


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_writers_refuse_nan_and_inf(bad, demo, tmp_path):
    sk = paper_skeleton()
    motion = np.zeros((5, sk.n_channels))
    motion[2, 4] = bad
    target = tmp_path / "out.bvh"
    target.write_bytes(b"old\n")
    with pytest.raises(IkfitError, match="NaN or Inf"):
        write_bvh(target, sk, motion, 1 / 60)
    with pytest.raises(IkfitError, match="positive"):
        write_bvh(target, sk, np.zeros((5, sk.n_channels)), bad)
    from ikfit import Bvh

    with pytest.raises(IkfitError, match="NaN or Inf"):
        write_viewer(Bvh(sk, motion, 1 / 60), tmp_path / "v.html", unit="in")
    # marker files: NaN is a gap (an empty cell), Inf cannot even make a MarkerData
    pos = demo["data"].positions.copy()
    pos[3, 2, 1] = np.inf if np.isinf(bad) else np.nan
    if np.isinf(bad):
        with pytest.raises(IkfitError, match="Inf"):
            demo["data"].replace(positions=pos)
    else:
        write_trc(tmp_path / "gap.trc", demo["data"].replace(positions=pos))
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # turned Y up (Z up data), the triple is a whole gap
            back = read_markers(tmp_path / "gap.trc")
        assert np.isnan(back.positions[3, 2]).all() and np.isfinite(back.positions[4]).all()
        write_csv(tmp_path / "gap.csv", demo["data"].replace(positions=pos))  # as given
        with pytest.warns(IkfitWarning, match="only some of X/Y/Z"):  # the whole triple a gap
            back = read_markers(tmp_path / "gap.csv")
        assert np.isnan(back.positions[3, 2]).all() and np.isfinite(back.positions[4]).all()
    assert target.read_bytes() == b"old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) in (
        ["out.bvh"],
        ["gap.csv", "gap.trc", "out.bvh"],
    )


def test_stale_temporaries_of_a_dead_run_are_removed_and_nothing_else(tmp_path):
    target = tmp_path / "walk.bvh"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    stale = tmp_path / f".walk.bvh.{dead}.abc123.tmp"  # a killed run's half file
    alive = tmp_path / f".walk.bvh.{os.getppid()}.def456.tmp"  # a running process's
    fresh = tmp_path / f".walk.bvh.{dead}.ghi789.tmp"  # written after this process started
    other = tmp_path / f".other.bvh.{dead}.jkl012.tmp"  # another target's
    for p in (stale, alive, other):
        p.write_bytes(b"half")
        os.utime(p, (1_000_000_000, 1_000_000_000))
    fresh.write_bytes(b"half")
    write_text(target, "new\n")
    assert target.read_text() == "new\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [alive.name, fresh.name, other.name, target.name]
    )
    assert remove_stale_temporaries(target) == []


def test_same_input_and_config_give_the_same_bytes(walk, tmp_path):
    a, b = tmp_path / "a.bvh", tmp_path / "b.bvh"
    run(walk, config="paper", output=a)
    run(walk, config="paper", output=b)
    assert a.read_bytes() == b.read_bytes()
    d1, d2 = tmp_path / "d1", tmp_path / "d2"
    d1.mkdir()
    d2.mkdir()
    assert main(["run", "--demo", "-o", str(d1 / "demo.bvh")]) == 0
    assert main(["run", "--demo", "-o", str(d2 / "demo.bvh")]) == 0
    for name in ("demo.csv", "demo.bvh"):
        assert (d1 / name).read_bytes() == (d2 / name).read_bytes()
    assert (d1 / "demo.bvh").read_bytes() == a.read_bytes()  # the demo CSV is walk.csv's bytes


# -- a fit that cannot be right says why ---------------------------------------------------------


def _warnings(err: str) -> list[str]:
    return [ln for ln in _lines(err) if ln.startswith("ikfit: warning: ")]


def test_wrong_unit_warns_with_the_unit_that_fits(demo, tmp_path, capsys):
    path = tmp_path / "metres.trc"  # millimetre numbers declared as metres
    path.write_bytes(trc_value(demo["trc"], 4, b"m"))
    # an implausible fit: written, but exit status 3 (EXIT_IMPLAUSIBLE), and the reason said
    assert main(["run", str(path), "-c", "paper", "-o", str(tmp_path / "o.bvh")]) == 3
    warned = [w for w in _warnings(capsys.readouterr().err) if "skeleton's size" in w]
    assert len(warned) == 1
    assert "look like mm, not m as the file says" in warned[0] and str(path) in warned[0]


def test_markers_on_the_wrong_joints_warn(walk, tmp_path, capsys):
    """The config places its markers (on the joints, as the paper's does): calibration may move
    a landmark only so far from its place, so two markers on each other's joints stay a misfit:
    with the labels kept, implausible, exit 3. By default the two look traded (each runs near
    the other's place), and the run fits them traded back: exit 0, a check saying so, and the
    motion of the config that places them right (within 0.05: measured 0.006). (Markers only
    named, with no offset, are found from the data: there this swap is largely absorbed into
    the estimated offsets -- 7.5 mm RMS, verdict ok, measured 2026-12-18 -- a known gap.)"""
    swapped = {**PAPER_JOINTS, "LKNE": "Left Foot", "LANK": "Left Shin"}
    cfg, right = tmp_path / "swapped.toml", tmp_path / "right.toml"
    cfg.write_text(paper_toml(swapped).replace(" }\n", ", offset = [0, 0, 0] }\n"))
    right.write_text(paper_toml(PAPER_JOINTS).replace(" }\n", ", offset = [0, 0, 0] }\n"))
    kept = ["run", str(walk), "-c", str(cfg), "-o", str(tmp_path / "kept.bvh"), "--keep-labels"]
    assert main(kept) == 3
    warned = [w for w in _warnings(capsys.readouterr().err) if "implausible" in w]
    assert len(warned) == 1 and "wrong joints" in warned[0] and "LANK" in warned[0]
    assert main(["run", str(walk), "-c", str(cfg), "-o", str(tmp_path / "o.bvh")]) == 0
    said = _warnings(capsys.readouterr().err)
    assert [w for w in said if "labels LKNE/LANK looked traded" in w or
            "labels LANK/LKNE looked traded" in w] and not [w for w in said if "implausible" in w]
    assert main(["run", str(walk), "-c", str(right), "-o", str(tmp_path / "right.bvh")]) == 0
    capsys.readouterr()
    np.testing.assert_allclose(read_bvh(tmp_path / "o.bvh").motion,
                               read_bvh(tmp_path / "right.bvh").motion, atol=0.05)  # fmt: skip


def test_a_good_fit_does_not_warn(walk, tmp_path, capsys):
    assert main(["run", str(walk), "-c", "paper", "-o", str(tmp_path / "o.bvh")]) == 0
    assert _warnings(capsys.readouterr().err) == []


def test_damaged_real_c3d_that_crashed_ezc3d(data_dir, tmp_path, capsys):
    """Regression: one byte of the parameter section (offset 836 set to 135) made ezc3d
    segfault, killing the interpreter; now the file is reported as damaged."""
    good = (data_dir / "c3d" / "vicon370_gait-raw.c3d").read_bytes()
    raw = bytearray(good)
    raw[836] = 135
    path = tmp_path / "damaged.c3d"
    path.write_bytes(bytes(raw))
    with pytest.raises(IkfitError, match="crashed on it"):
        read_markers(path)
    assert main(["run", str(path), "-o", str(tmp_path / "o.bvh")]) == 2
    assert "damaged.c3d" in _one_error(capsys)
    cut = tmp_path / "cut.c3d"  # regression: a C3D cut in half read as a shorter trial
    cut.write_bytes(good[: len(good) // 2])
    with pytest.raises(IkfitError, match="declares 142 frames, the file holds 66"):
        read_markers(cut)


# -- the kill test ------------------------------------------------------------------------------

# Runs `ikfit run --demo -o OUT.bvh` in a child interpreter with two hooks that only make the
# moments reachable: the child prints "PHASE fit" as the fit starts and "PHASE write NAME" when
# a temporary file NAME is half written, and at the phase named by its first argument it waits
# there (up to 60 s) for the signal the test sends.
HARNESS = """
import os, signal, sys, time
sys.path.insert(0, {src!r})
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# Ctrl-C as a terminal delivers it: a process started with SIGINT ignored (inherited from its
# parent, as a shell's background job has it) keeps it ignored and never sees the interrupt.
# Once in CI (pytest -n 2, 2026-12-20) the SIGINT child ran to the end and exited 0 with
# nothing on stderr, what an inherited SIG_IGN gives; not reproduced since, cause unproven
signal.signal(signal.SIGINT, signal.default_int_handler)
mode, argv = sys.argv[1], sys.argv[2:]
import ikfit._pipeline.runner as pipeline
real_fdopen, real_fit = os.fdopen, pipeline.fit_prepared

class HalfWritten:
    def __init__(self, f, name):
        self.f, self.name = f, name
    def __enter__(self):
        return self
    def __exit__(self, *exc):
        return self.f.__exit__(*exc)
    def write(self, text):
        self.f.write(text[: len(text) // 2])
        self.f.flush()
        print("PHASE write", self.name, flush=True)
        time.sleep(60)
        return self.f.write(text[len(text) // 2 :])
    def flush(self):
        self.f.flush()
    def fileno(self):
        return self.f.fileno()

def fdopen(fd, *args, **kwargs):
    f = real_fdopen(fd, *args, **kwargs)
    name = os.path.basename(os.readlink(f"/proc/self/fd/{{fd}}"))
    slow = {{"csv": ".csv.", "bvh": ".bvh."}}.get(mode)
    return HalfWritten(f, name) if slow and slow in name else f

def fit_prepared(*args, **kwargs):
    print("PHASE fit", flush=True)
    if mode == "fit":
        time.sleep(60)
    return real_fit(*args, **kwargs)

os.fdopen, pipeline.fit_prepared = fdopen, fit_prepared
from ikfit._cli import main
sys.exit(main(argv))
"""


def _child(tmp_path: Path, out: Path, mode: str, sig: int | None, cache: Path):
    script = tmp_path / "harness.py"
    script.write_text(HARNESS.format(src=str(SRC)))
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": str(cache)}
    proc = subprocess.Popen(
        [sys.executable, str(script), mode, "run", "--demo", "-o", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    want = {"fit": "PHASE fit", "csv": "PHASE write", "bvh": "PHASE write"}.get(mode)
    seen = []
    try:
        if sig is not None and want is None:  # a kill at a moment of the start-up
            time.sleep(0.5)
            proc.send_signal(sig)
        elif sig is not None:
            for line in proc.stdout:
                seen.append(line)
                if line.startswith(want) and (mode != "bvh" or ".bvh." in line):
                    if mode != "fit":  # mid-write, really: the half file is there
                        assert tmp_path.joinpath(line.split()[-1]).stat().st_size > 0
                    proc.send_signal(sig)
                    break
            else:
                pytest.fail(f"the child ended before {want!r}: {''.join(seen)}")
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, "".join(seen) + stdout, stderr


def _temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the harness reads /proc")
def test_killed_or_interrupted_runs_never_lose_the_output(tmp_path, tmp_path_factory):
    cache = tmp_path_factory.mktemp("jax-cache")
    work = tmp_path / "work"
    work.mkdir()
    out, csv = work / "OUT.bvh", work / "OUT.csv"
    old = b"the previous result, which must survive\n"
    out.write_bytes(old)

    # SIGKILL during start-up: nothing touched
    code, _, _ = _child(work, out, "none", signal.SIGKILL, cache)
    assert code == -signal.SIGKILL
    assert out.read_bytes() == old and not csv.exists()

    # SIGKILL while the demo CSV is half written: no CSV, the old BVH; the half file stays
    code, _, _ = _child(work, out, "csv", signal.SIGKILL, cache)
    assert code == -signal.SIGKILL
    assert out.read_bytes() == old and not csv.exists()
    assert [t.split(".")[2] for t in _temporaries(work)] == ["csv"]

    # SIGKILL as the fit starts: the CSV is complete (and the stale half CSV removed)
    code, _, _ = _child(work, out, "fit", signal.SIGKILL, cache)
    assert code == -signal.SIGKILL
    assert out.read_bytes() == old and _temporaries(work) == []
    assert read_markers(csv).n_frames == 300

    # SIGKILL while the BVH is half written: the old BVH, whole
    code, _, _ = _child(work, out, "bvh", signal.SIGKILL, cache)
    assert code == -signal.SIGKILL
    assert out.read_bytes() == old
    assert [t.split(".")[2] for t in _temporaries(work)] == ["bvh"]

    # a run to the end: a complete new BVH, and the killed run's temporary gone
    code, stdout, stderr = _child(work, out, "none", None, cache)
    assert code == 0, stderr
    new = out.read_bytes()
    assert read_bvh(out, unit="in").n_frames == 300
    assert _temporaries(work) == []

    # SIGINT (Ctrl-C) as the fit starts, and while the BVH is half written: exit 130, one line,
    # the file as it was, no temporary left
    for mode in ("fit", "bvh"):
        code, _, stderr = _child(work, out, mode, signal.SIGINT, cache)
        assert code == 130, stderr
        assert _lines(stderr)[-1] == "ikfit: interrupted; nothing half-written was left"
        assert "Traceback" not in stderr
        assert out.read_bytes() == new
        assert _temporaries(work) == []
    assert sorted(p.name for p in work.iterdir()) == ["OUT.bvh", "OUT.csv", "harness.py"]
