"""Every hyperparameter has a range; a value outside it is refused in one line before any run is recorded
(issue 35, item 6: steps=-5 and sac.batch_size=0 completed runs, eval_every=0 divided by zero)."""

import pytest

from tarp_core import config as presets
from tarp_core.config import expert_config, ppo_config, sac_config, sqil_config
from tarp_core.hyperparameters import Hyperparameter, declared, defaults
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
        tables = [({**presets.SAC, **presets.SAC_TRANSFER, **presets.TRANSFER}, sac_config(suite)),
                  ({**presets.PPO, **presets.TRANSFER}, ppo_config(suite)),
                  ({**presets.SAC, **presets.EXPERT}, expert_config())]
        tables += [({**OBJECTIVES[m].defaults, **presets.PRETRAIN}, pretrain_config(m, suite)) for m in OBJECTIVES]
        for table, config in tables:
            for key, value in config.items():
                if key not in ("size", "method", "suite"):  # recorded beside the hyperparameters
                    assert declared(key, table[key]).check(key, value) == value


@pytest.mark.parametrize("make, key, value, says", [
    (sac_config, "episode_steps", "abc", "expects a whole number >= 1, or None, got 'abc'"),
    (sac_config, "checkpoint_every", -1, "must be >= 0, got -1"),
    (sac_config, "sac.augment", "crop", "unknown sac.augment 'crop'"),
    (sac_config, "sac.hidden", "wide", "expects a whole number >= 1, got 'wide'"),
    (sac_config, "sac.lr", None, "expects a number > 0, got None"),
    (sqil_config, "sqil.demo_fraction", 1.0, "must be > 0 and < 1, got 1.0"),
    (expert_config, "stop_at_return", "high", "expects a number, or None"),
    (ppo_config, "ppo.normalize_advantage", 1, "expects true/false"),
    (sac_config, "size", "paper", "unknown hyperparameter 'size'"),  # --size chooses the preset
    (pretrain_config, "method", "vae", "unknown hyperparameter 'method'"),  # --method chooses the objective
    (pretrain_config, "bc.loss", 3, "expects one of mse, gaussian, got 3"),
    # an objective's choices and ranges are its Args' declarations: refused before any run, not when it builds
    (pretrain_config, "bc.loss", "huber", "unknown bc.loss 'huber'"),
    (pretrain_config, "pred.rollout", "closed", "unknown pred.rollout 'closed'"),
    (pretrain_config, "cql.critic_encoder", "none", "unknown cql.critic_encoder 'none'"),
    (pretrain_config, "bisim.head_norm", 1, "expects true/false"),
    (pretrain_config, "atc.shift_probability", 1.5, "must be >= 0 and <= 1, got 1.5"),
])
def test_each_key_is_typed_by_its_declaration(make, key, value, says):
    with pytest.raises(BadInput, match=f"(hyperparameter {key} )?.*{says}"):
        if make is expert_config:
            make({key: value})
        elif make is pretrain_config:
            method = {"pred": "pred-o", "cql": "tarp-cql", "bisim": "tarp-bisim", "atc": "atc"}.get(key.split(".")[0],
                                                                                                 "tarp-bc")
            make(method, "dmc", {key: value})
        else:
            make("dmc", "small", {key: value})
    assert sac_config("dmc", "small", {"episode_steps": 50})["episode_steps"] == 50
    assert sac_config("dmc", "small", {"episode_steps": None})["episode_steps"] is None
    assert expert_config({"stop_at_return": 900})["stop_at_return"] == 900.0


def test_every_preset_value_fits_its_declaration(monkeypatch):
    """A preset is code: a value of the wrong type in one is refused as --set's would be."""
    for name, presets_of in (("SAC_SUITE", presets.SAC_SUITE), ("SAC_SIZE", presets.SAC_SIZE)):
        for preset in presets_of.values():
            for key, value in preset.items():
                assert presets.SAC[key].check(key, value) == value, (name, key)
    monkeypatch.setitem(presets.SAC_SIZE, "small", {"sac.hidden": 256.5})
    with pytest.raises(BadInput, match="hyperparameter sac.hidden expects a whole number, got 256.5"):
        sac_config("dmc", "small")


def test_a_plain_default_is_typed_by_its_value_and_ranged_by_its_name():
    assert declared("atc.target_tau", 0.01) == Hyperparameter(0.01, float, low=0, high=1, low_open=True)
    assert declared("bc.loss", "mse").type is str and declared("x.flag", True).type is bool
    assert declared("x.anything", 3).check("x.anything", -7) == -7  # no range known for that name
    with pytest.raises(TypeError, match="a default of None needs a Hyperparameter"):
        declared("x.cap", None)


def test_the_cli_refuses_before_any_run_is_recorded(tmp_path):
    done = run_tarp(tmp_path, "transfer", "--encoder", "oracle", "--set", "eval_every=0", timeout=120)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == ["error: hyperparameter eval_every must be >= 1, got 0"]
    listed = run_tarp(tmp_path, "runs", "list", "--json", timeout=120)
    assert listed.returncode == 0 and listed.stdout.strip() in ("[]", "")


def test_each_component_reads_its_config_typed_and_declares_each_field_once():
    import typing
    from dataclasses import fields

    from tarp_core.analysis.probe import ProbeArgs

    objectives = [cls.Args for name, cls in sorted(OBJECTIVES.items())]
    assert all(objectives), "every built-in objective declares its hyperparameters typed"
    components = (presets.PretrainArgs, presets.SACArgs, presets.SACTransferArgs, presets.TransferArgs,
                  presets.SQILArgs, presets.PPOArgs, presets.ExpertArgs, ProbeArgs, *objectives)
    for args in components:
        hints = typing.get_type_hints(args)
        for f in fields(args):
            declaration, hint = f.metadata["declaration"], hints[f.name]
            optional = typing.get_origin(hint) is typing.Union and type(None) in typing.get_args(hint)
            kind = next(t for t in typing.get_args(hint) if t is not type(None)) if optional else hint
            assert kind is declaration.type and optional == declaration.optional, (args.__name__, f.name)
            assert f.default == declaration.default
    sac = presets.SACArgs.of(sac_config("driving", "paper", {"sac.lr": 1}))
    assert (sac.batch_size, sac.update_every, sac.lr) == (128, 2, 1.0) and isinstance(sac.lr, float)
    assert presets.PretrainArgs.of({"steps": 5}).augment_shift == 4  # what a config leaves out: the default
    assert presets.TransferArgs.of(sac_config("dmc")).checkpoint_every is None
    with pytest.raises(BadInput, match="hyperparameter sac.batch_size must be >= 1, got 0"):
        presets.SACArgs.of({"sac.batch_size": 0})
    assert presets.PRETRAIN["augment.shift"] is presets.PretrainArgs.table()["augment.shift"]
    for name, cls in OBJECTIVES.items():  # an objective's defaults are its Args', and what its runs record
        assert cls.defaults == defaults(cls.Args.table()) and set(cls.defaults) <= set(pretrain_config(name, "dmc"))


def test_a_plugin_objective_with_plain_defaults_is_typed_by_value_and_its_suite_values_are_checked():
    from tarp_core.objectives.base import Objective

    class Plain(Objective):  # a plug-in's way: plain defaults, no Args; it reads self.config
        name = "plain"
        defaults = {"plain.steps_ahead": 3, "plain.mode": "a", "augment.shift": 2}
        suite_defaults = {"driving": {"plain.steps_ahead": 5}}

    table = Plain.hyperparameter_table()
    assert table["plain.steps_ahead"].type is int and table["plain.mode"].type is str
    assert Plain.hyperparameters("driving")["plain.steps_ahead"] == 5
    with pytest.raises(TypeError, match=r"Bad.suite_defaults\['doom'\]: plain.nope is not a hyperparameter"):
        class Bad(Plain):
            suite_defaults = {"doom": {"plain.nope": 1}}
    with pytest.raises(BadInput, match="hyperparameter tau must be > 0 and <= 1, got 2"):
        class Worse(Objective):
            defaults = {"tau": 0.5}
            suite_defaults = {"doom": {"tau": 2}}
