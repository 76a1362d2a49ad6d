"""The BVH reader and writer: the real CMU file, the seed paper's figures, every part of the format,
malformed files (an error naming the line), and round trips (exact to the printed precision)."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ikfit._errors import IkfitError, IkfitWarning
from ikfit._skeleton import CHANNEL_NAMES, END_SUFFIX, Skeleton, make_skeleton
from ikfit.io._bvh import Bvh, format_bvh, parse_bvh, read_bvh, write_bvh

# -- fixtures -------------------------------------------------------------------------------------

# The seed paper's Figure 2, completed where the figure prints "...": 19 joints with channels
# (6 + 18 x 3 = 60, the number of values in one frame of its Figure 4), names with spaces.
FIGURE_2 = """\
HIERARCHY
ROOT Hip
{
  OFFSET 0.00 0.00 0.00
  CHANNELS 6 Xposition Yposition Zposition Xrotation Zrotation Yrotation
  JOINT Abdomen
  {
    OFFSET 0.000000 0.000000 0.000000
    CHANNELS 3 Xrotation Zrotation Yrotation
    JOINT Chest
    {
      OFFSET 0.000000 5.018152 -1.882228
      CHANNELS 3 Xrotation Zrotation Yrotation
      JOINT Neck
      {
        OFFSET 0.000000 11.400000 0.300000
        CHANNELS 3 Xrotation Zrotation Yrotation
        JOINT Head
        {
          OFFSET 0.000000 3.600000 0.500000
          CHANNELS 3 Xrotation Zrotation Yrotation
          End Site
          {
            OFFSET 0.000000 8.200000 0.000000
          }
        }
      }
      JOINT Left Collar
      {
        OFFSET 0.599237 8.316447 0.784897
        CHANNELS 3 Xrotation Zrotation Yrotation
        JOINT Left Shoulder
        {
          OFFSET 6.200000 0.000000 -0.400000
          CHANNELS 3 Xrotation Zrotation Yrotation
          JOINT Left Forearm
          {
            OFFSET 11.600000 0.000000 0.000000
            CHANNELS 3 Xrotation Zrotation Yrotation
            JOINT Left Hand
            {
              OFFSET 10.200000 0.000000 0.000000
              CHANNELS 3 Xrotation Zrotation Yrotation
              End Site
              {
                OFFSET 7.200000 0.000000 0.000000
              }
            }
          }
        }
      }
      JOINT Right Collar
      {
        OFFSET -0.599237 8.316447 0.784897
        CHANNELS 3 Xrotation Zrotation Yrotation
        JOINT Right Shoulder
        {
          OFFSET -6.200000 0.000000 -0.400000
          CHANNELS 3 Xrotation Zrotation Yrotation
          JOINT Right Forearm
          {
            OFFSET -11.600000 0.000000 0.000000
            CHANNELS 3 Xrotation Zrotation Yrotation
            JOINT Right Hand
            {
              OFFSET -10.200000 0.000000 0.000000
              CHANNELS 3 Xrotation Zrotation Yrotation
              End Site
              {
                OFFSET -7.200000 0.000000 0.000000
              }
            }
          }
        }
      }
    }
  }
  JOINT Left Thigh
  {
    OFFSET 4.500466 -6.400484 -1.832696
    CHANNELS 3 Xrotation Zrotation Yrotation
    JOINT Left Shin
    {
      OFFSET 0.000000 -16.600000 0.300000
      CHANNELS 3 Xrotation Zrotation Yrotation
      JOINT Left Foot
      {
        OFFSET 0.000000 -15.900000 -0.500000
        CHANNELS 3 Xrotation Zrotation Yrotation
        End Site
        {
          OFFSET 0.000000 -2.600000 7.600000
        }
      }
    }
  }
  JOINT Right Thigh
  {
    OFFSET -4.500466 -6.400484 -1.832696
    CHANNELS 3 Xrotation Zrotation Yrotation
    JOINT Right Shin
    {
      OFFSET 0.000000 -16.600000 0.300000
      CHANNELS 3 Xrotation Zrotation Yrotation
      JOINT Right Foot
      {
        OFFSET 0.000000 -15.900000 -0.500000
        CHANNELS 3 Xrotation Zrotation Yrotation
        End Site
        {
          OFFSET 0.000000 -2.600000 7.600000
        }
      }
    }
  }
}
"""

# Figure 4's motion block: one frame wrapped over seven lines (10 + 5 x 9 + 5 = 60 values) and
# numbers run together where a minus sign separates them. The figure elides the middle of frames
# 2 and 3; they are filled with zeros here.
_ZEROS = "0.00 0.00 0.00 0.00 0.00 0.00 0.00 0.00 0.00\n"
FIGURE_4 = "".join(
    [
        "MOTION\nFrames:3\nFrame Time:0.016666\n",
        "0.12 53.71 -6.64 0.00 1.48 0.62 -0.50 3.44-11.07 0.00\n",
        _ZEROS * 3,
        "0.00 0.00 0.00 0.00 0.00-24.16 2.02 0.00 0.32\n",
        "-7.13 0.00 17.93 0.00 5.86 7.70 1.84 0.00 18.23\n",
        "10.13 0.00 28.94 0.00-19.82\n",
        "0.17 53.55 -6.61 0.00 1.64 0.93 -0.93 3.41-11.61 0.00\n",
        _ZEROS * 5,
        "10.60 0.00 29.74 0.00-20.93\n",
        "0.17 53.35 -6.38 0.00 2.17 1.70 -2.35 3.04-11.83 0.00\n",
        _ZEROS * 5,
        "10.27 0.00 31.88 0.00-22.50\n",
    ]
)
FIGURE_4_FRAME_1 = (
    [0.12, 53.71, -6.64, 0.00, 1.48, 0.62, -0.50, 3.44, -11.07, 0.00]
    + [0.0] * 27
    + [0.00, 0.00, 0.00, 0.00, 0.00, -24.16, 2.02, 0.00, 0.32]
    + [-7.13, 0.00, 17.93, 0.00, 5.86, 7.70, 1.84, 0.00, 18.23]
    + [10.13, 0.00, 28.94, 0.00, -19.82]
)

ZYX = ("Zrotation", "Yrotation", "Xrotation")

# Two roots, a non-root joint with six channels, a joint with two rotation channels, a joint
# with only a position channel, one with no channels, End Sites in the middle of child lists.
MIXED = """\
HIERARCHY
ROOT Body
{
\tOFFSET 1 2 3
\tCHANNELS 6 Zposition Xposition Yposition Yrotation Xrotation Zrotation
\tJOINT Free Arm
\t{
\t\tOFFSET 10 0 0
\t\tCHANNELS 6 Xrotation Xposition Yrotation Yposition Zrotation Zposition
\t\tEnd Site
\t\t{
\t\t\tOFFSET 5 0 0
\t\t}
\t}
\tJOINT Hinge
\t{
\t\tOFFSET 0 -4 0
\t\tCHANNELS 2 Zrotation Xrotation
\t\tJOINT Slider
\t\t{
\t\t\tOFFSET 0 -1 0
\t\t\tCHANNELS 1 Yposition
\t\t}
\t}
}
ROOT Prop
{
\tOFFSET -7 0 2.5
\tCHANNELS 3 Xposition Yposition Zposition
\tJOINT Lid
\t{
\t\tOFFSET 0 1 0
\t\tCHANNELS 0
\t}
}
MOTION
Frames: 2
Frame Time: 0.04
1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18
-1 -2 -3 -4 -5 -6 -7 -8 -9 -10 -11 -12 -13 -14 -15 -16 -17 -18
"""

TINY_HEADER = """\
HIERARCHY
ROOT A
{
  OFFSET 0 0 0
  CHANNELS 3 Xposition Yposition Zposition
  JOINT B
  {
    OFFSET 0 1 0
    CHANNELS 1 Zrotation
  }
}
"""


def tiny(motion_block: str) -> str:
    """TINY_HEADER (4 channels, 11 lines; MOTION goes on line 12) followed by ``motion_block``."""
    return TINY_HEADER + motion_block


def raises_at(text: str, line: int, *fragments: str) -> IkfitError:
    """Parsing ``text`` raises one line of IkfitError at ``test.bvh:line`` saying ``fragments``."""
    with pytest.raises(IkfitError) as info:
        parse_bvh(text, source="test.bvh")
    message = str(info.value)
    assert message.startswith(f"test.bvh:{line}: "), message
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message, message
    assert info.value.line == line
    return info.value


def assert_same_skeleton(a: Skeleton, b: Skeleton) -> None:
    assert a.names == b.names
    assert a.parents == b.parents
    assert a.channels == b.channels
    assert a.end_site == b.end_site
    assert a.unit == b.unit
    np.testing.assert_array_equal(a.offsets, b.offsets)


# -- the real CMU file ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cmu_path(data_dir):
    return data_dir / "bvh" / "cmu_131_01.bvh"


@pytest.fixture(scope="module")
def cmu(cmu_path) -> Bvh:
    return read_bvh(cmu_path)


def test_cmu_header_counts(cmu, cmu_path):
    sk = cmu.skeleton
    # What the file's header states (counted with grep: 1 ROOT, 30 JOINT, 7 End Site,
    # CHANNELS 6 once and CHANNELS 3 thirty times, "Frames: 994", "Frame Time: .0083333").
    assert len(sk.joint_names) == 31
    assert sum(sk.end_site) == 7
    assert sk.n_nodes == 38
    assert sk.n_channels == 6 + 30 * 3 == 96
    assert cmu.n_frames == 994
    assert cmu.motion.shape == (994, 96)
    assert cmu.motion.dtype == np.float64
    assert cmu.frame_time == 0.0083333
    assert cmu.rate == pytest.approx(120.0, abs=1e-3)
    assert cmu.source == str(cmu_path)
    assert sk.unit == "cm"
    assert sk.names[0] == "Hips" and sk.parents[0] == -1
    assert sk.parents.count(-1) == 1
    assert sk.channels[0] == ("Xposition", "Yposition", "Zposition") + ZYX
    # The arms (Shoulder to Fingers and Thumb, 12 joints) are Zrotation Xrotation Yrotation,
    # the other 18 joints below the root Zrotation Yrotation Xrotation.
    arms = {f"{s}{j}" for s in ("Left", "Right") for j in ("Shoulder", "Elbow", "Wrist")}
    arms |= {"lhand", "LFingers", "LThumb", "rhand", "RFingers", "RThumb"}
    zxy = ("Zrotation", "Xrotation", "Yrotation")
    for name, chans, end in zip(sk.names[1:], sk.channels[1:], sk.end_site[1:], strict=True):
        assert chans == (() if end else zxy if name in arms else ZYX), name
    assert sum(c == zxy for c in sk.channels) == 12 and sum(c == ZYX for c in sk.channels) == 18
    assert sk.names[:7] == (
        "Hips", "LHipJoint", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe", "LeftToe End"
    )  # fmt: skip
    assert sk.parents[:7] == (-1, 0, 1, 2, 3, 4, 5)
    assert sk.end_site[6] and sk.channels[6] == ()
    np.testing.assert_array_equal(sk.offsets[2], [1.24777, -1.64261, 0.71711])
    np.testing.assert_array_equal(sk.offsets[6], [0.0, 0.0, 1.13491])
    ends = [n for n, e in zip(sk.names, sk.end_site, strict=True) if e]
    assert all(n.endswith(END_SUFFIX) for n in ends)
    assert "LThumb End" in ends and "Head End" in ends
    np.testing.assert_array_equal(
        cmu.motion[0, :6], [5.23, 16.9002, -33.8986, -5.4029, 9.8098, 10.4956]
    )
    np.testing.assert_array_equal(cmu.motion[-1, -3:], [-26.5353, 76.2296, 19.734])


def test_cmu_unit_travels_in_the_skeleton(cmu_path):
    assert read_bvh(cmu_path, unit="inches").skeleton.unit == "in"
    with pytest.raises(IkfitError, match="unknown length unit"):
        read_bvh(cmu_path, unit="furlong")


def test_cmu_read_write_read_is_exact(cmu, tmp_path):
    # The file prints at most 5 decimals, so 6 decimals carry every value exactly.
    out = tmp_path / "cmu.bvh"
    write_bvh(out, cmu.skeleton, cmu.motion, cmu.frame_time)
    again = read_bvh(out)
    assert_same_skeleton(again.skeleton, cmu.skeleton)
    np.testing.assert_array_equal(again.motion, cmu.motion)
    assert again.frame_time == cmu.frame_time
    # write -> read -> write is byte-identical.
    out2 = tmp_path / "cmu2.bvh"
    write_bvh(out2, again.skeleton, again.motion, again.frame_time)
    assert out2.read_bytes() == out.read_bytes()
    assert out.read_text() == format_bvh(cmu.skeleton, cmu.motion, cmu.frame_time)


def test_cmu_round_trip_at_two_decimals(cmu):
    text = format_bvh(cmu.skeleton, cmu.motion, cmu.frame_time, precision=2)
    again = parse_bvh(text)
    assert np.abs(again.motion - cmu.motion).max() <= 0.005 + 1e-9
    assert np.abs(again.skeleton.offsets - cmu.skeleton.offsets).max() <= 0.005 + 1e-9
    assert format_bvh(again.skeleton, again.motion, again.frame_time, precision=2) == text


def test_cmu_writer_output_shape(cmu):
    lines = format_bvh(cmu.skeleton, cmu.motion, cmu.frame_time).split("\n")
    motion_at = lines.index("MOTION")
    assert lines[motion_at + 1 : motion_at + 3] == ["Frames: 994", "Frame Time: 0.0083333"]
    rows = lines[motion_at + 3 : -1]
    assert len(rows) == 994 and lines[-1] == ""
    assert all(len(r.split()) == 96 for r in rows)
    assert sum(line.strip() == "End Site" for line in lines) == 7
    assert "\tOFFSET 0.000000 0.000000 1.134910" in "\n".join(lines)  # End Site offsets kept
    assert not any(re.search(r"(^|\s)-0\.0+(\s|$)", line) for line in lines)  # no "-0.000000"


# -- the seed paper's figures ---------------------------------------------------------------------


def test_paper_figure_2_and_4():
    bvh = parse_bvh(FIGURE_2 + FIGURE_4, unit="in")
    sk = bvh.skeleton
    assert sk.joint_names[:6] == ("Hip", "Abdomen", "Chest", "Neck", "Head", "Left Collar")
    assert len(sk.joint_names) == 19 and sum(sk.end_site) == 5
    assert sk.n_channels == 60
    assert "Left Hand End" in sk.names and "Right Foot End" in sk.names
    xzy = ("Xrotation", "Zrotation", "Yrotation")
    assert sk.channels[0] == ("Xposition", "Yposition", "Zposition") + xzy
    assert sk.channels[sk.index("Left Collar")] == xzy
    assert sk.names[sk.parents[sk.index("Left Collar")]] == "Chest"
    assert sk.names[sk.parents[sk.index("Right Thigh")]] == "Hip"
    np.testing.assert_array_equal(
        sk.offsets[sk.index("Left Thigh")], [4.500466, -6.400484, -1.832696]
    )
    np.testing.assert_array_equal(sk.offsets[sk.index("Chest")], [0.0, 5.018152, -1.882228])
    assert sk.unit == "in"
    assert bvh.frame_time == 0.016666 and bvh.motion.shape == (3, 60)
    np.testing.assert_array_equal(bvh.motion[0], FIGURE_4_FRAME_1)
    np.testing.assert_array_equal(
        bvh.motion[1, :10], [0.17, 53.55, -6.61, 0.0, 1.64, 0.93, -0.93, 3.41, -11.61, 0.0]
    )
    np.testing.assert_array_equal(bvh.motion[1, -5:], [10.60, 0.0, 29.74, 0.0, -20.93])
    np.testing.assert_array_equal(bvh.motion[2, 7:9], [3.04, -11.83])
    np.testing.assert_array_equal(bvh.motion[2, -5:], [10.27, 0.0, 31.88, 0.0, -22.50])
    # Written back, names with spaces and the channel order survive; a frame is one line.
    short = format_bvh(sk, bvh.motion, bvh.frame_time, precision=2)
    assert "\n0.12 53.71 -6.64 0.00 1.48 0.62 -0.50 3.44 -11.07 0.00 0.00 " in short
    text = format_bvh(sk, bvh.motion, bvh.frame_time)
    assert "\tJOINT Left Collar\n" in text and "\t\t\tOFFSET 0.599237 8.316447 0.784897\n" in text
    again = parse_bvh(text, unit="in")
    assert_same_skeleton(again.skeleton, sk)
    np.testing.assert_array_equal(again.motion, bvh.motion)


def test_paper_figure_2_matches_the_preset_trunk():
    # The figure's own offsets are those ikfit's paper preset states.
    from ikfit._presets import paper_skeleton

    preset = paper_skeleton()
    sk = parse_bvh(FIGURE_2 + "MOTION\nFrames: 0\nFrame Time: 0.016666\n").skeleton
    for name in ("Hip", "Abdomen", "Chest", "Left Collar", "Right Collar", "Right Thigh"):
        np.testing.assert_array_equal(
            sk.offsets[sk.index(name)], preset.offsets[preset.index(name)]
        )
        assert sk.channels[sk.index(name)] == preset.channels[preset.index(name)]


# -- the rest of the format -----------------------------------------------------------------------


def test_mixed_hierarchy_several_roots_six_channel_joint_and_subsets():
    bvh = parse_bvh(MIXED)
    sk = bvh.skeleton
    assert sk.names == (
        "Body", "Free Arm", "Free Arm End", "Hinge", "Slider", "Prop", "Lid"
    )  # fmt: skip
    assert sk.parents == (-1, 0, 1, 0, 3, -1, 5)
    assert sk.end_site == (False, False, True, False, False, False, False)
    assert sk.channels == (
        ("Zposition", "Xposition", "Yposition", "Yrotation", "Xrotation", "Zrotation"),
        ("Xrotation", "Xposition", "Yrotation", "Yposition", "Zrotation", "Zposition"),
        (),
        ("Zrotation", "Xrotation"),
        ("Yposition",),
        ("Xposition", "Yposition", "Zposition"),
        (),
    )
    np.testing.assert_array_equal(
        sk.offsets,
        [[1, 2, 3], [10, 0, 0], [5, 0, 0], [0, -4, 0], [0, -1, 0], [-7, 0, 2.5], [0, 1, 0]],
    )
    assert sk.n_channels == 6 + 6 + 2 + 1 + 3 == 18
    np.testing.assert_array_equal(bvh.motion, [np.arange(1, 19), -np.arange(1, 19)])
    assert bvh.frame_time == 0.04 and bvh.rate == 25.0
    text = format_bvh(sk, bvh.motion, bvh.frame_time)
    assert "ROOT Prop\n" in text and "\tJOINT Free Arm\n" in text
    assert "\t\tCHANNELS 6 Xrotation Xposition Yrotation Yposition Zrotation Zposition\n" in text
    assert "\t\tCHANNELS 2 Zrotation Xrotation\n" in text and "\t\tCHANNELS 0\n" in text
    again = parse_bvh(text)
    assert_same_skeleton(again.skeleton, sk)
    np.testing.assert_array_equal(again.motion, bvh.motion)
    assert format_bvh(again.skeleton, again.motion, again.frame_time) == text


def test_crlf_bom_tabs_blank_lines_braces_on_name_lines_any_case():
    messy = (
        "\ufeffhierarchy\r\n\r\n"
        "root\tHips {\r\n"
        "\toffset\t0 0 0\r\n"
        "\tchannels 6 XPOSITION yposition Zposition zrotation Yrotation xrotation\r\n"
        "\tjoint   Left  Up Leg  {\r"  # a lone CR, too; inner spaces of the name are kept
        "\t\tOFFSET 1 -2 0 CHANNELS 3 Zrotation Xrotation Yrotation\n"
        "\t\tEND SITE { OFFSET 0 -3 0 } } }\r\n"
        "\r\n"
        "Motion\r\n"
        "FRAMES: 1\r\n"
        "frame time: 0.01\r\n"
        "\t1\t2\t3\t4\t5\t6\t7\t8\t9\r\n"
        "\r\n"
    )
    bvh = parse_bvh(messy)
    sk = bvh.skeleton
    assert sk.names == ("Hips", "Left  Up Leg", "Left  Up Leg End")
    assert sk.channels[0] == ("Xposition", "Yposition", "Zposition") + ZYX
    assert sk.channels[1] == ("Zrotation", "Xrotation", "Yrotation")
    np.testing.assert_array_equal(sk.offsets, [[0, 0, 0], [1, -2, 0], [0, -3, 0]])
    np.testing.assert_array_equal(bvh.motion, [np.arange(1, 10)])
    assert bvh.frame_time == 0.01


def test_crlf_and_bom_file_reads_like_the_plain_one(tmp_path):
    plain = tmp_path / "plain.bvh"
    plain.write_text(MIXED, encoding="utf-8", newline="\n")
    dos = tmp_path / "dos.bvh"
    dos.write_bytes(b"\xef\xbb\xbf" + MIXED.replace("\n", "\r\n").encode())
    a, b = read_bvh(plain), read_bvh(dos)
    assert_same_skeleton(a.skeleton, b.skeleton)
    np.testing.assert_array_equal(a.motion, b.motion)


def test_numbers_with_exponents_signs_and_run_together():
    bvh = parse_bvh(
        tiny("MOTION\nFrames: 3\nFrame Time: 1e-2\n1e-5 -2.5E+1 .5 +3.\n2.5e-3-1-2.0+4\n0 -0 5 6\n")
    )
    np.testing.assert_array_equal(
        bvh.motion, [[1e-5, -25.0, 0.5, 3.0], [2.5e-3, -1.0, -2.0, 4.0], [0, 0, 5, 6]]
    )
    assert bvh.frame_time == 0.01


def test_zero_frames_only_when_the_header_says_so():
    bvh = parse_bvh(tiny("MOTION\nFrames: 0\nFrame Time: 0.01\n"))
    assert bvh.motion.shape == (0, 4) and bvh.n_frames == 0
    assert format_bvh(bvh.skeleton, bvh.motion, bvh.frame_time).endswith(
        "MOTION\nFrames: 0\nFrame Time: 0.01\n"
    )
    raises_at(tiny("MOTION\nFrames: 1\nFrame Time: 0.01\n"), 14, "Frames: 1 but 0 rows")


@pytest.mark.parametrize("declared", [2, 4])
def test_frames_off_by_one_warns_and_uses_the_rows(declared):
    text = tiny(f"MOTION\nFrames: {declared}\nFrame Time: 0.01\n1 2 3 4\n5 6 7 8\n9 10 11 12\n")
    with pytest.warns(IkfitWarning, match=f"Frames: {declared} but 3 rows"):
        bvh = parse_bvh(text, source="x.bvh")
    np.testing.assert_array_equal(bvh.motion, np.arange(1, 13).reshape(3, 4))


def test_frames_in_agreement_do_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parse_bvh(tiny("MOTION\nFrames: 1\nFrame Time: 0.01\n1 2 3 4\n"))


@pytest.mark.parametrize("declared", [1, 5])
def test_frames_off_by_two_is_an_error(declared):
    text = tiny(f"MOTION\nFrames: {declared}\nFrame Time: 0.01\n1 2 3 4\n5 6 7 8\n9 10 11 12\n")
    raises_at(text, 17, f"Frames: {declared} but 3 rows", f"expected {declared} rows")


def test_truncated_row_is_an_error():
    raises_at(
        tiny("MOTION\nFrames: 2\nFrame Time: 0.01\n1 2 3 4\n5 6 7\n"),
        16,
        "truncated motion",
        "3 of 4 channel values",
    )


@pytest.mark.parametrize(
    ("row", "fragment"),
    [
        ("1 2 abc 4", "got 'abc'"),
        ("1 2 3,5 4", "got '3,5'"),
        ("1 2 1.2.3 4", "got '1.2.3'"),
        ("1 2 3 1_0", "got '1_0'"),
        ("1 2 nan 4", "expected finite numbers"),
        ("1 -inf 3 4", "expected finite numbers"),
        ("1 2 3 1e999", "out of range"),
    ],
)
def test_bad_motion_tokens_name_the_line(row, fragment):
    raises_at(tiny(f"MOTION\nFrames: 2\nFrame Time: 0.01\n1 2 3 4\n{row}\n"), 16, fragment)


@pytest.mark.parametrize(
    ("block", "line", "fragment"),
    [
        ("", 12, "missing MOTION"),
        ("MOTION\n", 13, "missing 'Frames: <count>'"),
        ("MOTION\nFrame Time: 0.01\n", 13, "expected 'Frames: <count>'"),
        ("MOTION\nFrames: many\nFrame Time: 0.01\n", 13, "expected 'Frames: <count>'"),
        ("MOTION\nFrames: -3\nFrame Time: 0.01\n", 13, "expected 'Frames: <count>'"),
        ("MOTION\nFrames: 1\n", 14, "missing 'Frame Time: <seconds>'"),
        ("MOTION\nFrames: 1\n1 2 3 4\n", 14, "expected 'Frame Time: <seconds>'"),
        ("MOTION\nFrames: 1\nFrame Time: 0\n1 2 3 4\n", 14, "must be positive"),
        ("MOTION\nFrames: 1\nFrame Time: -0.01\n1 2 3 4\n", 14, "must be positive"),
        ("MOTION\nFrames: 1\nFrame Time: fast\n1 2 3 4\n", 14, "expected 'Frame Time"),
        ("MOTION extra\nFrames: 1\nFrame Time: 0.1\n1 2 3 4\n", 12, "nothing after MOTION"),
    ],
)
def test_bad_motion_header_names_the_line(block, line, fragment):
    raises_at(tiny(block), line, fragment)


HEAD = "HIERARCHY\nROOT A\n{\n  OFFSET 0 0 0\n"
TAIL = "MOTION\nFrames: 0\nFrame Time: 0.01\n"


@pytest.mark.parametrize(
    ("text", "line", "fragment"),
    [
        (HEAD + "  CHANNELS 3 Xrotation Yrotation\n}\n" + TAIL, 5, "CHANNELS 3 lists 2"),
        (HEAD + "  CHANNELS 2 Xrotation Yrotation Zrotation\n}\n" + TAIL, 5, "CHANNELS 2 lists 3"),
        (HEAD + "  CHANNELS 1 Wrotation\n}\n" + TAIL, 5, "unknown channel 'Wrotation'; expected"),
        (HEAD + "  CHANNELS 2 Xrotation Xrotation\n}\n" + TAIL, 5, "listed twice"),
        (HEAD + "  CHANNELS three Xrotation\n}\n" + TAIL, 5, "expected CHANNELS and a count"),
        (HEAD + "  CHANNELS 0\n}\n}\n" + TAIL, 7, "unbalanced braces: '}' closes nothing"),
        (HEAD + "  CHANNELS 0\n" + TAIL, 6, "'A' opened at line 2 is not closed"),
        (HEAD + "  CHANNELS 0\n  JOINT B\n  {\n    OFFSET 0 1 0\n" + TAIL, 9, "'B' opened"),
        (HEAD + "  CHANNELS 0\n  JOINT B\n  OFFSET 0 1 0\n  }\n}\n" + TAIL, 7, "expected '{'"),
        (HEAD + "  CHANNELS 0\n  JOINT\n  {\n  }\n}\n" + TAIL, 6, "expected a joint name"),
        ("HIERARCHY\nROOT A\n{\n  CHANNELS 0\n}\n" + TAIL, 5, "'A' has no OFFSET"),
        (HEAD + "  OFFSET 1 1 1\n}\n" + TAIL, 5, "a second OFFSET"),
        (HEAD.replace("0 0 0", "0 zero 0") + "}\n" + TAIL, 4, "expected OFFSET and three"),
        (HEAD.replace("0 0 0", "0 0") + "}\n" + TAIL, 4, "got the end of the line"),
        (HEAD + "  WIGGLE 3\n}\n" + TAIL, 5, "expected JOINT, End Site, OFFSET, CHANNELS or '}'"),
        (HEAD + "  End Site\n  {\n    OFFSET 0 1 0\n    CHANNELS 0\n  }\n}\n" + TAIL, 8, "End"),
        (HEAD + "  End Site\n  {\n    OFFSET 0 1 0\n    JOINT C\n", 8, "End Site cannot have"),
        (HEAD + "  End Sight\n", 5, "expected 'End Site'"),
        (HEAD + "  JOINT A\n  {\n", 5, "joint name 'A' already used at line 2"),
        (HEAD + "}\nJOINT B\n{\n  OFFSET 0 0 0\n}\n" + TAIL, 6, "outside any joint"),
        ("ROOT A\n{\n  OFFSET 0 0 0\n}\n" + TAIL, 1, "expected HIERARCHY, got 'ROOT'"),
        ("HIERARCHY\n" + TAIL, 2, "expected ROOT: the hierarchy has no joints"),
        ("HIERARCHY\n{\n", 2, "unexpected '{'"),
        ("", 1, "expected HIERARCHY"),
    ],
)
def test_bad_hierarchy_names_the_line(text, line, fragment):
    raises_at(text, line, fragment)


def test_read_bvh_file_errors(tmp_path):
    with pytest.raises(IkfitError, match="no such file"):
        read_bvh(tmp_path / "missing.bvh")
    bad = tmp_path / "latin1.bvh"
    bad.write_bytes(TINY_HEADER.replace("ROOT A", "ROOT \xc4").encode("latin-1") + b"MOTION\n")
    with pytest.raises(IkfitError, match=r"latin1\.bvh:2: not UTF-8"):
        read_bvh(bad)
    truncated = tmp_path / "truncated.bvh"
    truncated.write_text(tiny("MOTION\nFrames: 2\nFrame Time: 0.01\n1 2 3 4\n5 6\n"))
    with pytest.raises(IkfitError) as info:
        read_bvh(truncated)
    assert str(info.value).startswith(f"{truncated}:16: truncated motion")


# -- the writer -----------------------------------------------------------------------------------


def small_skeleton() -> Skeleton:
    return make_skeleton(
        [
            ("Root", None, (0, 0, 0), ("Xposition", "Yposition", "Zposition") + ZYX),
            ("Arm", "Root", (1, 0, 0), ("Yrotation",)),
        ],
        end_sites={"Arm": (0.25, 0, 0)},
    )


def test_writer_text_is_exactly_what_the_skeleton_declares():
    sk = small_skeleton()
    motion = np.array([[1, 2, 3, 4, 5, 6, 7], [-1e-9, 0.5, -0.0, 1 / 3, 2 / 3, -2 / 3, 90]])
    assert format_bvh(sk, motion, 1 / 60, precision=3) == (
        "HIERARCHY\n"
        "ROOT Root\n"
        "{\n"
        "\tOFFSET 0.000 0.000 0.000\n"
        "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n"
        "\tJOINT Arm\n"
        "\t{\n"
        "\t\tOFFSET 1.000 0.000 0.000\n"
        "\t\tCHANNELS 1 Yrotation\n"
        "\t\tEnd Site\n"
        "\t\t{\n"
        "\t\t\tOFFSET 0.250 0.000 0.000\n"
        "\t\t}\n"
        "\t}\n"
        "}\n"
        "MOTION\n"
        "Frames: 2\n"
        "Frame Time: 0.016666666666666666\n"
        "1.000 2.000 3.000 4.000 5.000 6.000 7.000\n"
        "0.000 0.500 0.000 0.333 0.667 -0.667 90.000\n"
    )
    assert parse_bvh(format_bvh(sk, motion, 1 / 60)).frame_time == 1 / 60


def test_write_bvh_writes_the_formatted_text_and_protects_inputs(tmp_path):
    sk = small_skeleton()
    motion = np.zeros((3, sk.n_channels))
    out = tmp_path / "out.bvh"
    write_bvh(out, sk, motion, 0.01, precision=4)
    assert out.read_text() == format_bvh(sk, motion, 0.01, precision=4)
    with pytest.raises(IkfitError, match="is the input file"):
        write_bvh(out, sk, motion + 1, 0.01, protect=(out,))
    assert out.read_text() == format_bvh(sk, motion, 0.01, precision=4)  # left as it was
    with pytest.raises(IkfitError, match="motion contains NaN"):
        write_bvh(out, sk, np.full((3, sk.n_channels), np.nan), 0.01)
    assert out.read_text() == format_bvh(sk, motion, 0.01, precision=4)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bvh"]  # no temporary left


@pytest.mark.parametrize(
    ("motion", "frame_time", "precision", "fragment"),
    [
        (np.zeros((2, 6)), 0.01, 6, "motion must be (frames, 7 channels)"),
        (np.zeros(7), 0.01, 6, "motion must be (frames, 7 channels)"),
        (np.array([[np.inf] * 7]), 0.01, 6, "NaN or Inf"),
        (np.zeros((1, 7)), 0.0, 6, "frame time must be positive"),
        (np.zeros((1, 7)), np.nan, 6, "frame time must be positive"),
        (np.zeros((1, 7)), 0.01, -1, "precision must be"),
        (np.zeros((1, 7)), 0.01, 2.5, "precision must be"),
    ],
)
def test_writer_rejects_what_bvh_cannot_hold(motion, frame_time, precision, fragment):
    with pytest.raises(IkfitError) as info:
        format_bvh(small_skeleton(), motion, frame_time, precision=precision)
    assert fragment in str(info.value)


def test_writer_rejects_skeletons_bvh_cannot_spell():
    sk = small_skeleton()
    # Node order that is not a depth-first pre-order: motion columns would be permuted.
    shuffled = Skeleton(
        ("R1", "R2", "C1"), (-1, -1, 0), (("Xrotation",), ("Yrotation",), ("Zrotation",)),
        (False, False, False), np.zeros((3, 3)),
    )  # fmt: skip
    with pytest.raises(IkfitError, match="depth-first pre-order"):
        format_bvh(shuffled, np.zeros((1, 3)), 0.01)
    for bad in ("Arm {", " Arm", "Arm\nX", ""):
        renamed = Skeleton((sk.names[0], bad, sk.names[2]), sk.parents, sk.channels,
                           sk.end_site, sk.offsets)  # fmt: skip
        with pytest.raises(IkfitError, match="cannot be written to BVH"):
            format_bvh(renamed, np.zeros((1, 7)), 0.01)


def test_bvh_object_checks_its_shape():
    with pytest.raises(IkfitError, match="motion must be"):
        Bvh(small_skeleton(), np.zeros((2, 3)), 0.01)
    with pytest.raises(IkfitError, match="frame time must be positive"):
        Bvh(small_skeleton(), np.zeros((2, 7)), -1.0)


# -- the property: random skeletons and motion round-trip ---------------------------------------

_NAME = st.text(alphabet="ABCXYZabcxyz019_- ", min_size=1, max_size=12).map(str.strip)


@st.composite
def skeletons_and_motion(draw):
    """A random forest in depth-first pre-order: random depths, End Sites on some nodes,
    random channel subsets in random order, random offsets and motion."""
    n = draw(st.integers(1, 9))
    depths, ends = [0], [False]
    parents, last_at, has_end = [-1], {0: 0}, set()
    for i in range(1, n):
        # No node goes below an End Site, so End Sites stay leaves.
        depth = draw(st.integers(0, depths[-1] + (0 if ends[-1] else 1)))
        parent = last_at[depth - 1] if depth > 0 else -1
        # An End Site: not a root, and one a joint at most (BVH names it after its parent).
        end = parent >= 0 and parent not in has_end and draw(st.booleans())
        if end:
            has_end.add(parent)
        depths.append(depth)
        ends.append(end)
        parents.append(parent)
        last_at[depth] = i
    # The alphabet has no "E", "n" or "d", so "<name> End" never collides with a joint name.
    base = draw(st.lists(_NAME.filter(bool), min_size=n, max_size=n, unique=True))
    names = [base[p] + END_SUFFIX if ends[i] else base[i] for i, p in enumerate(parents)]
    chans = []
    for i in range(n):
        if ends[i]:
            chans.append(())
        else:
            chans.append(tuple(draw(st.permutations(CHANNEL_NAMES))[: draw(st.integers(0, 6))]))
    coord = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)
    offsets = np.array(draw(st.lists(coord, min_size=3 * n, max_size=3 * n))).reshape(n, 3)
    sk = Skeleton(tuple(names), tuple(parents), tuple(chans), tuple(ends), offsets, unit="mm")
    frames = draw(st.integers(0, 4))
    values = draw(st.lists(coord, min_size=frames * sk.n_channels, max_size=frames * sk.n_channels))
    motion = np.array(values, dtype=float).reshape(frames, sk.n_channels)
    if sk.n_channels == 0:
        motion = np.zeros((frames, 0))
    frame_time = draw(st.floats(1e-4, 1.0))
    return sk, motion, frame_time


@settings(max_examples=150, deadline=None)
@given(skeletons_and_motion(), st.integers(0, 8))
def test_random_skeletons_round_trip(case, precision):
    sk, motion, frame_time = case
    text = format_bvh(sk, motion, frame_time, precision=precision)
    assert format_bvh(sk, motion, frame_time, precision=precision) == text  # deterministic
    bvh = parse_bvh(text, unit="mm")
    assert bvh.skeleton.names == sk.names
    assert bvh.skeleton.parents == sk.parents
    assert bvh.skeleton.channels == sk.channels
    assert bvh.skeleton.end_site == sk.end_site
    assert bvh.frame_time == frame_time
    half = 0.5 * 10.0**-precision
    tol = half + 4e-12  # the printed decimal, plus the distance to the double nearest it
    assert bvh.motion.shape == motion.shape
    assert np.all(np.abs(bvh.motion - motion) <= tol)
    assert np.all(np.abs(bvh.skeleton.offsets - sk.offsets) <= tol)
    # Printed again at the same precision, it is the same text.
    assert format_bvh(bvh.skeleton, bvh.motion, bvh.frame_time, precision=precision) == text


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from([MIXED, FIGURE_2 + FIGURE_4]),
    st.lists(
        st.tuples(st.floats(0, 1), st.sampled_from(["", *"{} \n\r\t-+.eE09Ax:"])),
        min_size=1,
        max_size=4,
    ),
)
def test_damaged_files_parse_or_raise_one_line_ikfit_error(text, edits):
    # Replace, insert or delete characters anywhere: the reader returns a Bvh or raises
    # IkfitError (one line, with the source and a line number), never anything else.
    chars = list(text)
    for where, char in edits:
        k = int(where * (len(chars) - 1))
        chars[k : k + 1] = [char] if char else []
    damaged = "".join(chars)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", IkfitWarning)
        try:
            bvh = parse_bvh(damaged, source="damaged.bvh")
        except IkfitError as e:
            assert re.match(r"damaged\.bvh:\d+: \S", str(e)) and "\n" not in str(e), str(e)
        else:
            assert bvh.motion.shape[1] == bvh.skeleton.n_channels
