"""Bad input: one line naming the bad value and the accepted ones, exit code 2, nothing half written."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tarp_core.encoders import save_encoder
from tarp_core.nets import ConvEncoder


def tarp(args, cwd):
    env = dict(os.environ, MUJOCO_GL="egl")
    return subprocess.run([sys.executable, "-m", "tarp_cli", "--db", f"sqlite:///{cwd}/runs.db", *args],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=120)


def assert_bad_input(result, *fragments):
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def test_unknown_env_task_and_policy(tmp_path):
    assert_bad_input(tarp(["collect", "--env", "atari"], tmp_path), "'atari'", "dmc")
    assert_bad_input(tarp(["collect", "--env", "dmc", "--tasks", "jump"], tmp_path), "'jump'", "walk_back")
    assert_bad_input(tarp(["collect", "--tasks", "walk", "--policy", "greedy"], tmp_path), "'greedy'", "noisy:<std>")
    assert not (tmp_path / "datasets").exists() or not any((tmp_path / "datasets").rglob("*.h5*"))


def test_unknown_method(tmp_path):
    assert_bad_input(tarp(["pretrain", "--method", "simclr"], tmp_path), "'simclr'", "atc", "tarp-bc")


def test_missing_and_non_hdf5_dataset(tmp_path):
    assert_bad_input(tarp(["pretrain", "--method", "atc", "--data", "nope.h5"], tmp_path), "nope.h5")
    fake = tmp_path / "fake.h5"
    fake.write_text("not hdf5")
    verify = tarp(["datasets", "verify", str(fake)], tmp_path)  # a verification report: on stdout
    assert verify.returncode == 2 and "INVALID" in verify.stdout and "not an HDF5 file" in verify.stdout
    assert_bad_input(tarp(["pretrain", "--method", "atc", "--data", str(fake)], tmp_path), "not an HDF5 file")


def test_encoder_that_does_not_fit_the_env(tmp_path):
    wrong_size = save_encoder(tmp_path / "e128.pt", ConvEncoder(image_size=128), method="atc")
    assert_bad_input(tarp(["transfer", "--encoder", str(wrong_size)], tmp_path), "128x128", "64x64")
    wrong_stack = save_encoder(tmp_path / "e4.pt", ConvEncoder(in_channels=12, frame_stack=4), method="atc")
    assert_bad_input(tarp(["transfer", "--encoder", str(wrong_stack)], tmp_path), "4 stacked", "3")
    result = tarp(["runs", "list", "--json"], tmp_path)
    assert result.returncode == 0 and result.stdout.strip() == "[]"  # no run was started


def test_davis_path_without_frames(tmp_path):
    empty = tmp_path / "davis"
    empty.mkdir()
    assert_bad_input(tarp(["collect", "--tasks", "walk", "--distractors", f"davis:{empty}"], tmp_path),
                     "no distractor frames found")


def test_help_explains_and_exits_zero(tmp_path):
    result = tarp(["--help"], tmp_path)
    assert result.returncode == 0
    for command in ("collect", "pretrain", "transfer", "report", "runs", "datasets", "expert", "demo"):
        assert command in result.stdout


def test_pretrain_help_lists_the_methods_hyperparameters(tmp_path):
    result = tarp(["pretrain", "--method", "tarp-bc", "--help"], tmp_path)
    assert result.returncode == 0
    assert "Hyperparameters of tarp-bc" in result.stdout and "bc.loss = 'mse'" in result.stdout
    assert "atc.temporal_shift" not in result.stdout
    lines = {line.split()[0]: line for line in result.stdout.splitlines() if " = " in line}
    assert "one of mse, gaussian: continuous actions: MSE or Gaussian NLL" in lines["bc.loss"]  # what it accepts
    assert "a whole number >= 1" in lines["bc.sequence"] and "a number > 0" in lines["lr"]
    assert_bad_input(tarp(["pretrain", "--method", "nope", "--help"], tmp_path), "'nope'")
