"""The README's Python example runs as written (in a folder holding the demo's files)."""

from __future__ import annotations

import re
from pathlib import Path

from ikfit._cli import main

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_python_example_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--demo"]) == 0
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert blocks, "README has no python example"
    capsys.readouterr()
    exec(compile(blocks[0], "README.md", "exec"), {})
    out = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in out] == ["analytic", "lsq", "lsq"]
    rms = [float(ln.split()[2]) for ln in out]
    assert rms[1] <= rms[0]  # least squares fits the markers at least as well as the paper's solver
