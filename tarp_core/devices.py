"""`--device auto|cpu|cuda[:N]`: the one place a device name becomes a torch.device.

`auto` is CUDA when torch sees a GPU, else the CPU. A CUDA device that this torch build or
machine does not have is refused in one line (BadInput, exit 2). Runs record what they ran on
(`describe_device`): the device, its name and the torch and CUDA versions.
"""

import platform
import re
from typing import Dict

from tarp_core.errors import BadInput

# Config entries that say where and how a run ran, not what it computes: left out when runs are
# matched for reuse and when checkpoints are matched to their run.
RUNTIME_KEYS = ("threads", "device", "device_name", "torch_version", "cuda_version", "seed_batch")
DEVICE_HELP = "auto (CUDA when torch sees a GPU, else cpu) | cpu | cuda | cuda:N"
_CUDA = re.compile(r"^cuda(:(\d+))?$")


def resolve_device(name="auto"):
    """The torch.device for `name` (a string or a torch.device); BadInput for an unknown name or a GPU
    that is not there."""
    import torch

    if isinstance(name, torch.device):
        name = str(name)
    name = (name or "auto").strip().lower()
    if name == "auto":
        return torch.device("cuda") if torch.cuda.is_available() else torch.device("cpu")
    if name == "cpu":
        return torch.device("cpu")
    match = _CUDA.match(name)
    if not match:
        raise BadInput(f"unknown device {name!r}; accepted: {DEVICE_HELP}")
    if not torch.cuda.is_available():
        raise BadInput(f"device {name!r}: CUDA is not available here (torch {torch.__version__}, "
                       f"{'a CPU-only build' if torch.version.cuda is None else 'no GPU visible'}); use --device cpu")
    index = int(match.group(2) or 0)
    if index >= torch.cuda.device_count():
        raise BadInput(f"device {name!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return torch.device("cuda", index)


def describe_device(device) -> Dict[str, str]:
    """What a run records of its device: device, device_name, torch_version, cuda_version."""
    import torch

    if device.type == "cuda":
        label = torch.cuda.get_device_name(device)
    else:
        label = platform.processor() or platform.machine() or "cpu"
    return {"device": str(device), "device_name": label, "torch_version": torch.__version__,
            "cuda_version": torch.version.cuda or "none"}
