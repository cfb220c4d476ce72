"""A crafted checkpoint cannot run code: every file tarp reads is loaded weights only."""

import os

import pytest
import torch

from tarp_core.errors import BadInput


class _RunsCode:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _loaders():
    from tarp_core.encoders import load_checkpoint
    from tarp_core.policies.expert import load_expert_file
    from tarp_core.rl.resume_state import load_resume_state

    return {"encoder": load_checkpoint, "expert": load_expert_file, "resume state": load_resume_state}  # of transfers and experts alike


@pytest.mark.parametrize("kind", sorted(_loaders()))
def test_a_pickled_object_is_refused_in_one_line_before_it_runs(kind, tmp_path):
    marker = tmp_path / "ran"
    crafted = tmp_path / "crafted.pt"
    torch.save({"actor": _RunsCode(marker), "encoder": {}, "spec": _RunsCode(marker), "format": 1,
                "sac": _RunsCode(marker)}, crafted)
    with pytest.raises(BadInput) as err:
        _loaders()[kind](crafted)
    assert str(crafted) in str(err.value) and "\n" not in str(err.value)
    assert not marker.exists()
