"""The whole chain as a new user runs it: `tarp demo` at its smallest scale (slow: minutes)."""

import os
import subprocess
import sys

import pytest
from PIL import Image


@pytest.mark.slow
def test_demo_runs_the_chain_and_writes_a_report(tmp_path):
    env = dict(os.environ, MUJOCO_GL="egl")
    result = subprocess.run([sys.executable, "-m", "tarp_cli", "demo", "--dir", str(tmp_path / "demo"),
                             "--episodes", "2", "--max-steps", "60", "--pretrain-steps", "60",
                             "--transfer-steps", "2400"], env=env, capture_output=True, text=True, timeout=1500)
    assert result.returncode == 0, result.stderr[-3000:]
    png = tmp_path / "demo" / "reports" / "transfer-dmc-run.png"
    with Image.open(png) as image:
        assert image.size[0] > 300 and len(set(image.convert("L").getdata())) > 10  # not blank
    for method in ("tarp-bc", "atc", "scratch"):
        assert method in result.stdout
    # it ends with the walker study's answer, read from the checkout's study store
    assert "The walker study (" in result.stdout and "tarp --db sqlite:///docs/studies/walker-study.db report" \
        in result.stdout  # the command that prints the same table
