"""The README's examples work as written: the Python ones run (in a folder holding the demo's
files), the TOML ones parse and load."""

from __future__ import annotations

import re
import shutil
import tomllib
from pathlib import Path

import pytest

from ikfit._cli import main
from ikfit._config import load_config

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def test_readme_python_examples_run(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--demo"]) == 0
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert len(blocks) == 2, "README should have its two python examples"
    capsys.readouterr()
    scope: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), scope)
    out = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in out] == ["analytic", "lsq", "robust"]
    assert all(ln.rstrip().endswith("ok") for ln in out)  # every verdict: plausible
    rms = [float(ln.split()[2]) for ln in out]
    assert rms[1] <= rms[0]  # least squares fits the markers at least as well as the paper's solver
    # the research example: methods side by side on synthetic truth, a table, a CSV, a plot
    exec(compile(blocks[1], "README.md", "exec"), scope)
    table = capsys.readouterr().out.splitlines()
    assert len(table) == 2 + 2 * 4  # header, rule, 2 trials x 4 methods
    by = {(r["trial"], r["method"]): r for r in scope["rows"]}
    for t in ("walk0", "walk1"):
        assert by[(t, "robust")]["leg_intersection_frames"] == 0
        assert by[(t, "robust")]["abnormal_rotation_frames"] == 0
        assert by[(t, "robust")]["rotation_jumps"] <= by[(t, "robust")]["truth_rotation_jumps"]
        assert by[(t, "robust")]["joint_centre_error_mm"] < by[(t, "lsq")]["joint_centre_error_mm"]
    assert (tmp_path / "rows.csv").read_text().count("\n") == 9
    assert (tmp_path / "methods.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


TOML_BLOCKS = re.findall(r"```toml\n(.*?)```", README.read_text(), re.S)


def test_readme_has_its_configuration_example():
    assert len(TOML_BLOCKS) >= 1 and "[skeleton]" in TOML_BLOCKS[0]


@pytest.mark.parametrize("block", TOML_BLOCKS, ids=[f"toml-{i}" for i in range(len(TOML_BLOCKS))])
def test_readme_toml_parses_and_loads_to_what_it_says(block, tmp_path):
    """Every TOML block of the README is valid TOML (no table declared twice ...) and loads with
    ikfit's loader into a config holding each value it writes; its ``skeleton.bvh`` stands for
    the project's lower-body skeleton (whose joints the example names)."""
    doc = tomllib.loads(block)
    bvh = doc.get("skeleton", {}).get("bvh")
    if bvh is not None:
        shutil.copy(ROOT / "configs" / "lower-body.bvh", tmp_path / bvh)
    (tmp_path / "example.toml").write_text(block)
    cfg = load_config(tmp_path / "example.toml")
    sk = doc.get("skeleton", {})
    assert cfg.skeleton.unit == sk.get("unit", cfg.skeleton.unit)
    inp = doc.get("input", {})
    loaded = {"up": cfg.input_up, "unit": cfg.input_unit, "rate": cfg.input_rate,
              "clean": cfg.input_clean, "lowpass_hz": cfg.input_lowpass_hz}  # fmt: skip
    assert {k: loaded[k] for k in inp} == inp
    for name, m in doc.get("markers", {}).items():
        got = next(x for x in cfg.markers if x.name == name)
        assert got.joint == m["joint"]
        assert list(got.offset) == m.get("offset", [0.0, 0.0, 0.0])
        for key in ("weight", "stiffness", "slack_mm"):
            if key in m:
                assert getattr(got, key) == m[key]
    for key, value in doc.get("solver", {}).items():
        got = cfg.method if key == "method" else getattr(cfg.solver, key)
        if key == "hinge":  # { joint = [x, y, z] } -> ((joint, (x, y, z)), ...)
            got = {joint: list(axis) for joint, axis in got}
        assert (list(got) if isinstance(value, list) else got) == value, key
    for joint, channels in doc.get("limits", {}).items():
        assert {c: list(v) for c, v in cfg.limits[joint].items()} == channels
