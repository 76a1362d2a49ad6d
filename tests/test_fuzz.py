"""Fuzzing the readers: random bytes and mutated valid files of every format give a MarkerData
(or Bvh, or Config) that keeps its invariants, or an IkfitError: never another exception, never
a warning other than IkfitWarning, never a hang (hypothesis' deadline). And the BVH writer and
reader round-trip any skeleton and motion. Sized to about 30 s in all; raise ``FUZZ_SCALE`` for a
longer run (``FUZZ_SCALE=20 pytest tests/test_fuzz.py``).

Every crash these found is a fixed bug with its exact bytes in ``test_found_by_fuzzing``.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ikfit import (
    IkfitError,
    IkfitWarning,
    MarkerData,
    format_bvh,
    make_skeleton,
    parse_bvh,
    read_markers,
)
from ikfit._config import load_config
from ikfit._skeleton import CHANNEL_NAMES

SCALE = float(os.environ.get("FUZZ_SCALE", "1"))


def fuzz(n: int, deadline_ms: int = 3000):
    return settings(
        max_examples=max(1, int(n * SCALE)),
        deadline=deadline_ms,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
        derandomize=True,  # the same examples in CI every time; FUZZ_SCALE widens the search
        database=None,
    )


# -- small valid files of every format (the seeds the mutations start from) ----------------------

NAMES = ("LASI", "RASI", "LKNE")
XYZ = np.array(
    [[[100.0, 200.0, 900.0], [350.0, 210.0, 905.0], [120.0, 250.0, 500.0]],
     [[101.0, 201.0, 901.0], [351.0, 211.0, 906.0], [121.0, 251.0, 501.0]],
     [[102.0, 202.0, 902.0], [352.0, 212.0, 907.0], [122.0, 252.0, 502.0]],
     [[103.0, 203.0, 903.0], [353.0, 213.0, 908.0], [123.0, 253.0, 503.0]]]
)  # fmt: skip


def _rows(sep: str, lead) -> list[str]:
    return [sep.join([*lead(i), *(f"{v:.3f}" for v in XYZ[i].ravel())]) for i in range(len(XYZ))]


SEEDS = {
    "trc": "PathFileType\t4\t(X/Y/Z)\tw.trc\n"
    "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\t"
    "OrigNumFrames\n100.00\t100.00\t4\t3\tmm\t100.00\t1\t4\n"
    "Frame#\tTime\t" + "".join(f"{n}\t\t\t" for n in NAMES) + "\n"
    "\t\t" + "".join(f"{a}{i}\t" for i in range(1, 4) for a in "XYZ") + "\n\n"
    + "\n".join(_rows("\t", lambda i: [str(i + 1), f"{i / 100:.6f}"])) + "\n",
    "csv": "Frame,Time," + ",".join(f"{n}_{a} (mm)" for n in NAMES for a in "XYZ") + "\n"
    + "\n".join(_rows(",", lambda i: [str(i + 1), f"{i / 100:.6f}"])) + "\n",
    "csv-names-row": ",," + ",".join(f"{n},," for n in NAMES) + "\n"
    "Frame,Time," + ",".join("X,Y,Z" for _ in NAMES) + "\n"
    + "\n".join(_rows(",", lambda i: [str(i + 1), f"{i / 100:.6f}"])) + "\n",
    "qtm": "NO_OF_FRAMES\t4\nNO_OF_CAMERAS\t8\nNO_OF_MARKERS\t3\nFREQUENCY\t100\n"
    "DATA_INCLUDED\t3D\nEVENT\tLeft Foot Strike\t2\t0.01\nMARKER_NAMES\t" + "\t".join(NAMES)
    + "\nFrame\tTime\t" + "\t".join(f"{n} {a}" for n in NAMES for a in "XYZ") + "\n"
    + "\n".join(_rows("\t", lambda i: [str(i + 1), f"{i / 100:.5f}"])) + "\n",
    "vicon": "Trajectories\n100\n,," + ",".join(f"S:{n},," for n in NAMES) + "\n"
    "Frame,Sub Frame," + ",".join("X,Y,Z" for _ in NAMES) + "\n,," + ",".join(
        "mm,mm,mm" for _ in NAMES) + "\n"
    + "\n".join(_rows(",", lambda i: [str(i + 1), "0"])) + "\n",
    "motive": "Format Version,1.23,Take Name,t,Export Frame Rate,100.0,Total Exported Frames,4,"
    "Length Units,Millimeters\n\n,Type," + ",".join(["Marker"] * 9) + "\n,Name,"
    + ",".join(f"A:{n}" for n in NAMES for _ in range(3)) + "\n,ID,"
    + ",".join(["1"] * 9) + "\n,," + ",".join(["Position"] * 9) + "\n"
    "Frame,Time (Seconds)," + ",".join("X,Y,Z" for _ in NAMES) + "\n"
    + "\n".join(_rows(",", lambda i: [str(i), f"{i / 100:.6f}"])) + "\n",
}  # fmt: skip
SEEDS = {k: v.encode() for k, v in SEEDS.items()}

# Tokens a damaged or hand-edited file holds where a number or a separator should be.
TOKENS = [b"", b"nan", b"NaN", b"inf", b"-Infinity", b"1e999", b"-0", b"0", b"1e-320", b"--1",
          b"0x10", b"1_000", b"\xff\xfe", b"\x00", "\u00e9\u5f8c".encode(), b"\r", b"\t", b",",
          b";", b"\n", b"\r\n", b'"', b" ", b"-", b"9" * 400, b"\xef\xbb\xbf"]  # fmt: skip


@st.composite
def mutated(draw, seed: bytes) -> bytes:
    data = bytearray(seed)
    for _ in range(draw(st.integers(1, 6))):
        op = draw(st.sampled_from(["flip", "token", "delete", "insert", "truncate", "dup-line"]))
        at = draw(st.integers(0, max(len(data) - 1, 0)))
        if op == "flip" and data:
            data[at] = draw(st.integers(0, 255))
        elif op == "token":
            end = at + draw(st.integers(0, 8))
            data[at:end] = draw(st.sampled_from(TOKENS))
        elif op == "delete":
            del data[at : at + draw(st.integers(1, 40))]
        elif op == "insert":
            data[at:at] = draw(st.binary(max_size=20))
        elif op == "truncate":
            del data[at:]
        elif op == "dup-line":
            lines = bytes(data).split(b"\n")
            k = draw(st.integers(0, len(lines) - 1))
            lines.insert(k, lines[k])
            data = bytearray(b"\n".join(lines))
    return bytes(data)


def _check_markers(path: Path, fmt: str | None = None) -> MarkerData | None:
    """read_markers gives valid MarkerData or IkfitError; nothing else escapes."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.simplefilter("ignore", IkfitWarning)
        try:
            data = read_markers(path)
        except IkfitError as e:
            assert str(path) in str(e) or "ezc3d" in str(e)
            assert str(e).strip()
            return None
    n, m = data.n_frames, data.n_markers
    assert data.positions.shape == (n, m, 3) and n >= 1
    assert not np.isinf(data.positions).any()
    assert np.isfinite(data.rate) and data.rate > 0
    assert len(set(data.names)) == m, data.names  # unique names
    assert all(isinstance(x, str) for x in data.names)
    assert data.unit in ("mm", "cm", "m", "in")
    return data


@pytest.mark.parametrize("fmt", list(SEEDS))
def test_seeds_read(fmt, tmp_path):
    path = tmp_path / "seed.txt"
    path.write_bytes(SEEDS[fmt])
    data = _check_markers(path)
    assert data is not None and data.n_frames == 4 and data.n_markers == 3
    np.testing.assert_allclose(data.to_unit("mm").positions, XYZ)


@pytest.mark.parametrize("fmt", list(SEEDS))
def test_mutated_text_files(fmt, tmp_path):
    path = tmp_path / f"fuzz.{fmt}"

    @fuzz(60)
    @given(raw=mutated(SEEDS[fmt]))
    def check(raw):
        path.write_bytes(raw)
        _check_markers(path)

    check()


@fuzz(60)
@given(raw=st.binary(max_size=3000), name=st.sampled_from(["x.c3d", "x.trc", "x.csv", "x.tsv"]))
def test_random_bytes(tmp_path_factory, raw, name):
    path = tmp_path_factory.mktemp("rnd") / name
    path.write_bytes(raw)
    _check_markers(path)


@fuzz(120)
@given(text=st.text(alphabet=st.sampled_from(list("0123456789.,;\t\n -eE+XYZxyzTimeFrame#_:NaN")),
                    max_size=400))  # fmt: skip
def test_random_number_soup(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("soup") / "x.csv"
    path.write_text(text)
    _check_markers(path)


@pytest.fixture(scope="module")
def c3d_seed(tmp_path_factory) -> bytes:
    ezc3d = pytest.importorskip("ezc3d")
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(NAMES)
    c.add_parameter("POINT", "UNITS", ["mm"])
    pts = np.ones((4, 3, 4))
    pts[:3] = np.transpose(XYZ, (2, 1, 0))
    c["data"]["points"] = pts
    path = tmp_path_factory.mktemp("c3d") / "seed.c3d"
    c.write(str(path))
    return path.read_bytes()


def test_mutated_c3d(c3d_seed, tmp_path, monkeypatch):
    """Each C3D read starts a child interpreter (ezc3d segfaults or loops on some damage), so
    fewer examples, and the child's time limit is cut to 3 s (a tiny file reads in 0.3 s)."""
    import ikfit.io._c3d as c3d

    monkeypatch.setattr(c3d, "PROBE_TIMEOUT_S", 3.0)
    path = tmp_path / "fuzz.c3d"
    path.write_bytes(c3d_seed)
    assert _check_markers(path).n_frames == 4

    @fuzz(20, deadline_ms=8000)
    @given(data=st.data())
    def check(data):
        raw = bytearray(c3d_seed)
        for _ in range(data.draw(st.integers(1, 4))):
            at = data.draw(st.integers(2, len(raw) - 1))  # keep the C3D signature
            raw[at] = data.draw(st.integers(0, 255))
        if data.draw(st.booleans()):
            raw = raw[: data.draw(st.integers(512, len(raw)))]
        path.write_bytes(bytes(raw))
        _check_markers(path)

    check()


# -- BVH ----------------------------------------------------------------------------------------

_CHANNELS = st.lists(st.sampled_from(CHANNEL_NAMES), unique=True, max_size=6)
_OFFSET = st.tuples(*[st.floats(-100, 100, allow_nan=False).map(lambda v: round(v, 3))] * 3)


@st.composite
def skeletons(draw):
    n = draw(st.integers(1, 6))
    joints = []
    for i in range(n):
        parent = None if i == 0 else f"j {draw(st.integers(0, i - 1))}"
        joints.append((f"j {i}", parent, draw(_OFFSET), tuple(draw(_CHANNELS))))
    ends = {f"j {i}": draw(_OFFSET) for i in range(n) if draw(st.booleans())}
    return make_skeleton(joints, unit="cm", end_sites=ends)


@fuzz(80)
@given(sk=skeletons(), frames=st.integers(0, 5), data=st.data())
def test_bvh_round_trip(sk, frames, data):
    motion = np.array(
        data.draw(
            st.lists(
                st.lists(
                    st.floats(-1e4, 1e4, allow_nan=False),
                    min_size=sk.n_channels,
                    max_size=sk.n_channels,
                ),
                min_size=frames,
                max_size=frames,
            )
        )  # fmt: skip
    ).reshape(frames, sk.n_channels)
    frame_time = data.draw(st.floats(1e-4, 1.0))
    text = format_bvh(sk, motion, frame_time)
    back = parse_bvh(text, unit="cm")
    assert back.skeleton.names == sk.names and back.skeleton.parents == sk.parents
    assert back.skeleton.channels == sk.channels
    np.testing.assert_allclose(back.skeleton.offsets, sk.offsets, atol=5e-7)
    np.testing.assert_allclose(back.motion, motion, atol=5e-7)
    assert back.frame_time == frame_time  # printed with the digits that read back exactly
    assert format_bvh(back.skeleton, back.motion, back.frame_time) == text  # a fixed point


BVH_SEED = format_bvh(
    make_skeleton([("Hips", None, (0, 0, 0), ("Xposition", "Yposition", "Zposition",
                                               "Zrotation", "Xrotation", "Yrotation")),
                   ("Left Leg", "Hips", (1, -2, 0), ("Zrotation", "Xrotation", "Yrotation"))],
                  end_sites={"Left Leg": (0, -3, 0)}),
    np.arange(18, dtype=float).reshape(2, 9) - 4.5, 1 / 30,
).encode()  # fmt: skip


def _check_bvh(raw: bytes, tmp: Path):
    from ikfit import read_bvh

    path = tmp / "fuzz.bvh"
    path.write_bytes(raw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.simplefilter("ignore", IkfitWarning)
        try:
            bvh = read_bvh(path, unit="cm")
        except IkfitError as e:
            assert str(path) in str(e)
            return
    assert bvh.motion.shape == (bvh.n_frames, bvh.skeleton.n_channels)
    assert np.isfinite(bvh.motion).all() and np.isfinite(bvh.skeleton.offsets).all()
    assert np.isfinite(bvh.frame_time) and bvh.frame_time > 0


@fuzz(150)
@given(raw=mutated(BVH_SEED))
def test_mutated_bvh(tmp_path_factory, raw):
    _check_bvh(raw, tmp_path_factory.mktemp("bvh"))


@fuzz(40)
@given(raw=st.binary(max_size=2000))
def test_random_bvh_bytes(tmp_path_factory, raw):
    _check_bvh(raw, tmp_path_factory.mktemp("bvh"))


# -- configs ------------------------------------------------------------------------------------

CONFIG_SEED = b"""[skeleton]
preset = "paper"
[input]
up = "z"
unit = "mm"
rate = 60.0
[markers]
LKNE = { joint = "Left Shin", offset = [0.0, 1.0, 0.0], weight = 1.0 }
RKNE = "Right Shin"
[solver]
method = "lsq"
lock = ["Hip:Xrotation", "Abdomen"]
max_steps = 50
"""


@fuzz(120)
@given(raw=mutated(CONFIG_SEED))
def test_mutated_config(tmp_path_factory, raw):
    path = tmp_path_factory.mktemp("cfg") / "c.toml"
    path.write_bytes(raw)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            cfg = load_config(path)
        except IkfitError as e:
            assert str(path) in str(e) or "preset" in str(e)
            return
    assert cfg.markers and all(m.joint in cfg.skeleton.names for m in cfg.markers)


# -- what fuzzing found -------------------------------------------------------------------------


def test_found_by_fuzzing_c3d_with_zero_points_hangs_ezc3d(c3d_seed, tmp_path, monkeypatch):
    """Regression: header byte 2 (the point count's low byte) set to 0 and the file cut at 709
    bytes sends ezc3d into an endless loop; the read now ends with an IkfitError."""
    import ikfit.io._c3d as c3d

    monkeypatch.setattr(c3d, "PROBE_TIMEOUT_S", 2.0)
    raw = bytearray(c3d_seed)
    raw[2] = 0
    path = tmp_path / "hang.c3d"
    path.write_bytes(bytes(raw[:709]))
    with pytest.raises(IkfitError, match="did not finish reading it"):
        read_markers(path)
