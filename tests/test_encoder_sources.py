"""The one reading of a transfer's source name: which sources RL trains, which stay frozen, which record
themselves finetuned (recipes, the runner and the run layer all ask here)."""

import pytest

from tarp_core.encoder_sources import (finetunes, is_frozen, is_policy_transfer, named_policy_run,
                                       policy_transfer_of, trains_encoder)

# source, --finetune -> (trains an encoder, frozen, recorded finetune)
CASES = [("oracle", False, (False, False, False)),
         ("scratch", False, (True, False, False)),
         ("policy-transfer", False, (True, False, True)),
         ("policy-transfer:12", False, (True, False, True)),
         ("5", False, (False, True, False)),
         ("5", True, (True, False, True)),
         ("checkpoints/pretrain-5/encoder.pt", False, (False, True, False)),
         ("file:mine.pt", False, (False, True, False)),
         ("plugin:resnet", True, (True, False, True)),
         ("tarp-bc", False, (False, True, False))]  # a recipe's method name stands for its pretraining


@pytest.mark.parametrize("source, finetune, expected", CASES)
def test_what_a_source_name_means(source, finetune, expected):
    assert (trains_encoder(source, finetune), is_frozen(source, finetune), finetunes(source, finetune)) == expected


def test_policy_transfer_names_round_trip():
    assert is_policy_transfer(policy_transfer_of(7)) and named_policy_run(policy_transfer_of(7)) == "7"
    assert named_policy_run("policy-transfer") is None and not is_policy_transfer("policy-transferx")
