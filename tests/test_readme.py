"""The README's Python example runs as written (in a folder holding the demo's files)."""

from __future__ import annotations

import re
from pathlib import Path

from ikfit._cli import main

README = Path(__file__).resolve().parents[1] / "README.md"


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
