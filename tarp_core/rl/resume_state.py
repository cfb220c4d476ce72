"""The resume checkpoint of a learning run, one owner for SAC and SQIL (tarp_core.rl.offpolicy, expert
training) and PPO (tarp_core.rl.onpolicy): `resume.pt` in the run's checkpoint folder, written atomically at
every `checkpoint_every` env steps and removed when the run completes.

A state is a dict: "format", the run's identity (tarp_core.checkpoint_identity), "env_steps", the learner's
own state under its name ("sac" or "ppo"), and the digest of the observation the env stood at, which a
resumed run checks after it has brought its env back (a seeded reset, then the unfinished episode's actions).
"""

import hashlib
from pathlib import Path
from typing import Dict, Mapping, Optional

import numpy as np

from tarp_core.checkpoint_identity import IDENTITY_KEY, check_identity
from tarp_core.encoders import load_weights
from tarp_core.errors import BadInput

RESUME_FILE, AGENT_FILE = "resume.pt", "agent.pt"
FORMAT = 1
LEARNERS = ("sac", "ppo")  # the key each learner's own state is under


def obs_digest(obs) -> str:
    """A short digest of an observation: equal digests, equal observations (as far as resuming cares)."""
    return hashlib.sha256(np.ascontiguousarray(obs).tobytes()).hexdigest()[:16]


def load_resume_state(path: Path) -> Dict:
    """A run's resume checkpoint, or BadInput in one line when it is unreadable, truncated or not one."""
    try:
        state = load_weights(path)
    except Exception as exc:  # noqa: BLE001 - torch raises several kinds for a damaged file
        raise BadInput(f"{path} is not a readable transfer checkpoint ({type(exc).__name__}: "
                       f"{str(exc).splitlines()[0] if str(exc) else 'truncated?'})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT or not any(k in state for k in LEARNERS):
        raise BadInput(f"{path} is not a transfer checkpoint of this tarp (format {FORMAT})")
    return state


def refuse_foreign_files(folder: Path) -> None:
    """BadInput when a run that starts afresh finds files in its checkpoint folder (another run's)."""
    if folder.exists() and any(folder.iterdir()):
        raise BadInput(f"{folder} holds another run's files; move it aside or use another folder")


def saved_state(folder: Path, identity: Mapping) -> Optional[Dict]:
    """The checkpoint a resumed run goes on from, checked to be this run's (its identity); None when the run
    was stopped before its first checkpoint (it then starts again from step 0)."""
    path = folder / RESUME_FILE
    if not path.exists():
        return None
    state = load_resume_state(path)
    check_identity(state.get(IDENTITY_KEY), identity, path)
    return state
