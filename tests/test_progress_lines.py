"""In a log file (not a terminal) long steps print plain lines: at most one per phase every
TARP_PROGRESS_EVERY_S and one at the end, with done/total, rate and ETA (issue 37, item 4)."""

import os

from tarp_cli.progress import plain_progress

from helpers import run_tarp


def test_plain_lines_are_throttled_and_end_with_the_total(capsys):
    with plain_progress("steps", every_s=3600) as report:
        for done in range(0, 101):
            report("train", done, 100, loss=0.5)
    lines = [l for l in capsys.readouterr().err.splitlines() if l.startswith("train:")]
    assert len(lines) == 2 and lines[0].startswith("train: 0/100 (0%)")
    assert lines[1].startswith("train: 100/100 (100%)") and "steps/s" in lines[1] and "loss=0.5" in lines[1]


def test_a_command_in_a_log_prints_numbers_not_bars(tmp_path):
    env_before = os.environ.get("TARP_PROGRESS_EVERY_S")
    os.environ["TARP_PROGRESS_EVERY_S"] = "3600"
    try:
        done = run_tarp(tmp_path, "collect", "--tasks", "stand", "--episodes", "2", "--max-steps", "30", timeout=300)
    finally:
        if env_before is None:
            os.environ.pop("TARP_PROGRESS_EVERY_S")
        else:
            os.environ["TARP_PROGRESS_EVERY_S"] = env_before
    assert done.returncode == 0, done.stderr
    lines = [l for l in done.stderr.splitlines() if l.startswith("collect stand:")]
    assert len(lines) == 2 and "2/2 (100%)" in lines[-1] and "episodes/s" in lines[-1]
    assert "…" not in done.stderr and "━" not in done.stderr
