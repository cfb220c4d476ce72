"""A transfer's key is computed twice: from its spec before the run exists (runs.transfer.keys: what reuse,
`--dry-run` and `experiment show` look up) and from the row the run records (the store's). They must agree
for every kind of representation a transfer starts from, or reuse silently stops finding runs: a config
entry the learner records that the spec side does not know must be listed as derived (store/keys.py)."""

from dataclasses import replace

import pytest
import torch
from torch import nn

from helpers import pretrain_squares
from tarp_core.errors import BadInput
from tarp_core.runs import collect, pretrain, transfer
from tarp_core.store import Store

TINY_PRETRAIN = {"steps": 2, "batch_size": 8, "log_every": 1, "checkpoint_every": 2}
TINY_SAC = {"steps": 40, "sac.initial_steps": 10, "eval_every": 20, "eval_episodes": 1, "sac.hidden": 32,
            "sac.batch_size": 8, "eval_episode_steps": 10, "episode_steps": 20}
POLICY = {**TINY_PRETRAIN, "policy.hidden": 32, "policy.layers": 2}


class Pooled(nn.Module):
    """An encoder from outside tarp (a TorchScript file) for 64x64 frames, 3 stacked RGB."""

    image_size: int
    channels: int
    frame_stack: int

    def __init__(self):
        super().__init__()
        self.image_size, self.channels, self.frame_stack = 64, 3, 3
        self.linear = nn.Linear(9 * 8 * 8, 8)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear(nn.functional.avg_pool2d(x, 8).flatten(1))


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """Walker datasets (a few expert steps of each pretraining task), a pretrained tarp-bc encoder, a policy-bc
    run fitting TINY_SAC's actor, a TorchScript encoder file."""
    root = tmp_path_factory.mktemp("keys")
    store = Store(f"sqlite:///{root}/runs.db")
    collect.run(collect.CollectSpec("dmc", ("stand", "walk", "walk_back"), episodes=1, max_steps=12,
                                    workspace=root), store)
    encoder = pretrain.run(pretrain.PretrainSpec("tarp-bc", suite="dmc", overrides=TINY_PRETRAIN, workspace=root),
                           store).run_id
    policy = pretrain.run(pretrain.PretrainSpec("policy-bc", suite="dmc", overrides=POLICY, workspace=root),
                          store).run_id
    torch.manual_seed(0)
    torch.jit.save(torch.jit.script(Pooled()), str(root / "pooled.pt"))
    return root, store, encoder, policy


@pytest.mark.parametrize("source, extra", [
    ("scratch", {}),
    ("encoder", {}),                              # frozen, standardised features (the default)
    ("encoder", {"features": "raw"}),
    ("encoder", {"finetune": True}),
    ("policy", {}),                               # policy-transfer:<the policy-bc run>
    # file:pooled.pt (its checksum is in the key, not its path), standardised on frames named for it
    ("file", {"features_data": ("datasets/dmc/walk-expert.h5",)}),
    ("file", {"finetune": True}),
])
def test_the_spec_side_key_is_the_key_the_store_gives_the_run(workspace, source, extra):
    root, store, encoder, policy = workspace
    name = {"scratch": "scratch", "encoder": str(encoder), "policy": f"policy-transfer:{policy}",
            "file": f"file:{root / 'pooled.pt'}"}[source]
    spec = transfer.TransferSpec("dmc", name, task="run", seeds=(0, 1), overrides=TINY_SAC, distractors="none",
                                 workspace=root, **extra)
    before = transfer.keys(spec, store, register=False)  # as --dry-run computes it: nothing registered
    outcomes = transfer.run(spec, store)
    stored = {store.get_run(o.run_id).seed: store.get_run(o.run_id).key for o in outcomes}
    assert stored == before == transfer.keys(spec, store)
    assert [o.status for o in transfer.run(replace(spec, reuse=True), store)] == ["reused", "reused"]


def test_a_policy_of_another_action_size_is_refused_before_any_run(tmp_path):
    pretrain_squares(tmp_path)  # square episodes of 2-d actions; the walker acts in 6
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    policy = pretrain.run(pretrain.PretrainSpec("policy-bc", suite="dmc", overrides=POLICY, workspace=tmp_path),
                          store).run_id
    spec = transfer.TransferSpec("dmc", f"policy-transfer:{policy}", task="run", overrides=TINY_SAC,
                                 distractors="none", workspace=tmp_path)
    with pytest.raises(BadInput, match=f"the policy of run {policy} does not fit this SAC actor: .* the env's 6"):
        transfer.run(spec, store)
    assert [r.kind for r in store.list_runs()] == ["pretrain"]
