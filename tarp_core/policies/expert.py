"""Shipped state-based experts: a SAC actor that reads info["state"]."""

from pathlib import Path

import numpy as np
import torch

from tarp_core.encoders import load_weights
from tarp_core.errors import BadInput
from tarp_core.nets.batched import BatchedMLP

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"


def expert_path(suite: str, task: str) -> Path:
    return WEIGHTS_DIR / f"{suite}-{task}.pt"


class StateActorPolicy:
    """Deterministic (or Gaussian-noised, clipped) actions of a state-based SAC actor."""

    def __init__(self, payload: dict, name: str):
        self.name = name
        self.net = BatchedMLP(1, payload["state_dim"], payload["hidden"], 2 * payload["action_dim"],
                              payload["layers"])
        self.net.load_state_dict(payload["actor"])
        self.net.requires_grad_(False)
        self.eval_return = payload.get("eval_return")
        # Experts trained on the off-policy loop record the bounds their [-1, 1] actions were scaled to;
        # older files have none (they acted on [-1, 1] unscaled).
        self.low = np.asarray(payload.get("action_low", -1.0), np.float32)
        self.high = np.asarray(payload.get("action_high", 1.0), np.float32)

    def reset(self, seed=None):
        pass

    def act(self, obs, info):
        state = torch.as_tensor(np.asarray(info["state"], np.float32)).view(1, 1, -1)
        mean, _ = self.net(state).chunk(2, dim=-1)
        action = torch.tanh(mean).view(-1).numpy()
        return self.low + (action + 1.0) * 0.5 * (self.high - self.low)


def load_expert_file(path) -> StateActorPolicy:
    path = Path(path)
    if not path.is_file():
        raise BadInput(f"no expert weights at {path}")
    try:
        payload = load_weights(path)
    except Exception as err:  # noqa: BLE001 - any unreadable file is the same user error
        raise BadInput(f"{path} is not an expert checkpoint ({err.__class__.__name__})") from None
    if not isinstance(payload, dict) or "actor" not in payload:
        raise BadInput(f"{path} is not an expert checkpoint (no 'actor' weights)")
    missing = [k for k in EXPERT_ENTRIES if k not in payload]
    if missing:
        raise BadInput(f"{path} is not an expert checkpoint: it has no {', '.join(map(repr, missing))}")
    try:
        return StateActorPolicy(payload, name=f"expert:{path.name}")
    except (RuntimeError, TypeError, ValueError) as err:  # weights of other shapes than its sizes say
        raise BadInput(f"{path} is not an expert checkpoint: its actor does not fit its sizes "
                       f"({str(err).splitlines()[0][:160]})") from None


EXPERT_ENTRIES = ("state_dim", "action_dim", "hidden", "layers")  # the actor's sizes, beside its weights


def load_expert(suite: str, task: str) -> StateActorPolicy:
    path = expert_path(suite, task)
    if not path.is_file():
        raise BadInput(f"no shipped expert for {suite}/{task} (expected {path}); "
                       f"train one with: tarp expert train --env {suite} --task {task}")
    return load_expert_file(path)
