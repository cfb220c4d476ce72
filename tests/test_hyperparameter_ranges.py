"""Every hyperparameter has a range; a value outside it is refused in one line before any run is recorded
(issue 35, item 6: steps=-5 and sac.batch_size=0 completed runs, eval_every=0 divided by zero)."""

import pytest

from tarp_core.config import check_range, expert_config, ppo_config, sac_config
from tarp_core.objectives import pretrain_config
from tarp_core.errors import BadInput
from tarp_core.objectives import OBJECTIVES

from helpers import run_tarp


@pytest.mark.parametrize("make, key, value, says", [
    (sac_config, "steps", -5, ">= 1"), (sac_config, "sac.batch_size", 0, ">= 1"), (sac_config, "eval_every", 0, ">= 1"),
    (sac_config, "sac.buffer_size", -1, ">= 1"), (sac_config, "sac.lr", -1.0, "> 0"), (sac_config, "sac.gamma", 1.5, "<= 1"),
    (sac_config, "sac.tau", 0, "> 0"), (sac_config, "eval_episodes", 2.5, "whole number"),
    (ppo_config, "ppo.gae_lambda", -0.1, "> 0"), (expert_config, "sac.initial_steps", -1, ">= 0")])
def test_a_value_out_of_range_is_refused_naming_the_range(make, key, value, says):
    with pytest.raises(BadInput, match=f"hyperparameter {key} .*{says}"):
        make({key: value}) if make is expert_config else make("dmc", "small", {key: value})


def test_pretraining_ranges_and_every_default_lies_in_its_range():
    with pytest.raises(BadInput, match="hyperparameter batch_size must be >= 1, got 0"):
        pretrain_config("tarp-bc", "dmc", {"batch_size": 0})
    with pytest.raises(BadInput, match="hyperparameter lr must be > 0"):
        pretrain_config("atc", "dmc", {"lr": -1.0})
    assert sac_config("dmc", "small", {"steps": 1e5})["steps"] == 100000  # a whole float is an int
    for suite in ("dmc", "metaworld", "driving", "doom"):
        configs = [sac_config(suite), ppo_config(suite), expert_config()]
        configs += [pretrain_config(m, suite) for m in OBJECTIVES]
        for config in configs:
            for key, value in config.items():
                check_range(key, value)


def test_the_cli_refuses_before_any_run_is_recorded(tmp_path):
    done = run_tarp(tmp_path, "transfer", "--encoder", "oracle", "--set", "eval_every=0", timeout=120)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == ["error: hyperparameter eval_every must be >= 1, got 0"]
    listed = run_tarp(tmp_path, "runs", "list", "--json", timeout=120)
    assert listed.returncode == 0 and listed.stdout.strip() in ("[]", "")
