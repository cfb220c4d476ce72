"""Encoders from outside tarp: a TorchScript file, or a factory an installed package provides.

    --encoder my_resnet.pt            a TorchScript module (torch.jit.save), recognised by its content
    --encoder file:my_resnet.pt       the same, said explicitly (recipes: encoders = ["file:PATH"])
    --encoder plugin:NAME             the factory of entry point NAME in group "tarp.encoders"

The contract (README, "Evaluate your own encoder"): the module maps a float32 batch
`(N, frame_stack * channels, image_size, image_size)` of pixel values scaled to [0, 1] (pixel / 255),
the frames of a stack oldest first along the channels (channel f * channels + c is colour c of frame f),
to features `(N, D)`; it carries the integer attributes `image_size`, `channels` and `frame_stack`.
A plug-in's factory takes no arguments and returns a torch.nn.Module that keeps the same contract.

`ExternalEncoder` wraps either so that it looks like tarp's own ConvEncoder to everything downstream
(uint8 stacks in, features out, `latent`, `spec`, `frame_stack`, `in_channels`, `image_size`).
Loading a file runs no Python pickle: torch.jit.load reads the archive with TorchScript's own loader,
which builds tensors and TorchScript code, never a Python object. What identifies an encoder in a
run's config (and so in its key): the file's SHA-256 and name, or the plug-in's name and version.
"""

import copy
import hashlib
import io
import warnings
import zipfile
from importlib import metadata
from pathlib import Path
from typing import Dict, Optional

import torch
from torch import nn

from tarp_core.errors import BadInput
from tarp_core.plugins import PluginError, PluginRegistry

FILE_PREFIX = "file:"
PLUGIN_PREFIX = "plugin:"
ENCODERS_GROUP = "tarp.encoders"
CONTRACT = ("image_size", "channels", "frame_stack")
TORCHSCRIPT = "torchscript"   # the architecture a file's spec names
PLUGIN = "plugin"


def _accept(name, obj, origin):
    if not callable(obj):
        raise PluginError(f"{origin} gives {type(obj).__name__}, not a factory of encoders")
    return obj


ENCODER_PLUGINS = PluginRegistry(ENCODERS_GROUP, _accept)


def is_plugin(source) -> bool:
    return str(source).startswith(PLUGIN_PREFIX)


def file_path(source) -> Optional[Path]:
    """The TorchScript file `source` names (`file:PATH`, or a path to a TorchScript archive), else None."""
    text = str(source)
    if text.startswith(FILE_PREFIX):
        return Path(text[len(FILE_PREFIX):])
    path = Path(text)
    return path if path.is_file() and is_torchscript(path) else None


def is_external(source) -> bool:
    """Whether `source` names an encoder from outside tarp (a TorchScript file or a plug-in)."""
    return is_plugin(source) or file_path(source) is not None


def is_torchscript(path: Path) -> bool:
    """A TorchScript archive holds `<name>/constants.pkl` and `<name>/code/`; tarp's checkpoints
    (torch.save archives) hold neither."""
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
    except (OSError, zipfile.BadZipFile):
        return False
    return any(n.endswith("/constants.pkl") for n in names) and any("/code/" in n for n in names)


def sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def label(source) -> str:
    """The name reports give an external encoder: the file's stem, or the plug-in's name."""
    return str(source)[len(PLUGIN_PREFIX):] if is_plugin(source) else file_path(source).stem


def identity(source) -> Dict:
    """The config entries that identify an external encoder (they enter a run's key): a file's SHA-256
    and name, or a plug-in's name and its distribution's version; none for tarp's own encoders.
    BadInput for a missing file."""
    if not is_external(source):
        return {}
    if is_plugin(source):
        name = str(source)[len(PLUGIN_PREFIX):]
        return {"encoder.plugin": name, "encoder.version": _plugin_version(name)}
    path = _existing(file_path(source))
    return {"encoder.sha256": sha256(path), "encoder.file": path.name}


def _existing(path: Path) -> Path:
    if not path.is_file():
        raise BadInput(f"encoder file not found: {path}" if not path.exists() else
                       f"encoder file {path} is a folder; give a TorchScript file (torch.jit.save)")
    return path


def _plugin_version(name: str) -> str:
    ep = _plugin_entry(name)
    dist = getattr(ep, "dist", None)
    return str(dist.version) if dist is not None else "unknown"


def _plugin_entry(name: str) -> metadata.EntryPoint:
    for ep in metadata.entry_points(group=ENCODERS_GROUP):
        if ep.name == name:
            return ep
    names = sorted(ep.name for ep in metadata.entry_points(group=ENCODERS_GROUP))
    raise BadInput(f"no installed package provides encoder plug-in {name!r} (entry point group {ENCODERS_GROUP}); "
                   f"installed: {', '.join(names) or 'none'}")


class ExternalEncoder(nn.Module):
    """A contract-keeping module, seen as tarp's encoders are: uint8 (or float 0..255) stacks in, (N, D)
    features out. The module gets the stacks as float32 in [0, 1], in the layout the frames come in."""

    def __init__(self, module: nn.Module, architecture: str, latent: int, image_size: int, channels: int,
                 frame_stack: int):
        super().__init__()
        self.module = module
        self.architecture = architecture
        self.latent, self.image_size, self.frame_stack = int(latent), int(image_size), int(frame_stack)
        self.in_channels = int(channels) * self.frame_stack
        # A module that says so takes its batch channels-last (NHWC in memory, the same (N, C, H, W) tensor):
        # the layout the CPU's convolutions run fastest in; others get the default, contiguous layout.
        self.channels_last = bool(getattr(module, "channels_last", False))

    @property
    def spec(self) -> Dict:
        return {"architecture": self.architecture, "image_size": self.image_size,
                "channels": self.in_channels // self.frame_stack, "frame_stack": self.frame_stack,
                "latent": self.latent}

    def __deepcopy__(self, memo):
        """A copy with its own leaf parameters (SAC copies a trained encoder into its target): deepcopy of a
        TorchScript module gives parameters that are not leaves, so it is saved and loaded instead."""
        if isinstance(self.module, torch.jit.ScriptModule):
            buffer = io.BytesIO()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                torch.jit.save(self.module, buffer)
                buffer.seek(0)
                module = torch.jit.load(buffer, map_location="cpu")
        else:
            module = copy.deepcopy(self.module, memo)
        twin = ExternalEncoder(module, self.architecture, self.latent, self.image_size,
                               self.in_channels // self.frame_stack, self.frame_stack).train(self.training)
        for mine, theirs in zip(self.parameters(), twin.parameters()):
            theirs.requires_grad_(mine.requires_grad)
        return twin.to(next(self.parameters(), torch.empty(0)).device)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.channels_last and obs.dim() == 4:  # the layout changes on the uint8 batch, a quarter of the bytes
            obs = obs.contiguous(memory_format=torch.channels_last)
        scaled = obs.float().mul_(1.0 / 255.0) if obs.dtype == torch.uint8 else obs * (1.0 / 255.0)
        return self.module(scaled)


def load_external(source) -> ExternalEncoder:
    """The encoder `source` names (a TorchScript file or plug-in), checked against the contract: its three
    attributes, and features (N, D) of a batch of two stacks. BadInput (one line) where it falls short."""
    if is_plugin(source):
        name = str(source)[len(PLUGIN_PREFIX):]
        _plugin_entry(name)  # a BadInput naming the installed plug-ins when none has this name
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(0)  # a factory that draws weights draws the same ones every time
            module = ENCODER_PLUGINS[name]()
        who, architecture = f"plug-in {name}", f"{PLUGIN}:{name}"
        if not isinstance(module, nn.Module):
            raise PluginError(f"encoder plug-in {name} gives {type(module).__name__}, not a torch.nn.Module")
    else:
        path = _existing(file_path(source))
        who, architecture = str(path), TORCHSCRIPT
        if not is_torchscript(path):
            raise BadInput(f"{path} is not a TorchScript module (save one with torch.jit.save)")
        try:
            with warnings.catch_warnings():  # torch 2.13 marks TorchScript deprecated; it is the contract's format
                warnings.simplefilter("ignore", DeprecationWarning)
                module = torch.jit.load(str(path), map_location="cpu")
        except Exception as err:  # noqa: BLE001 - any unreadable archive is the user's bad input
            raise BadInput(f"{path} is not a readable TorchScript module ({str(err).splitlines()[0][:120]})") from None
    missing = [a for a in CONTRACT if not isinstance(getattr(module, a, None), int)]
    if missing:
        raise BadInput(f"encoder {who} lacks the integer attribute{'s' if len(missing) > 1 else ''} "
                       f"{', '.join(missing)}; set them in __init__ (self.image_size = 64): torch.jit.script keeps "
                       "the module's own attributes, not its class's")
    sizes = {a: int(getattr(module, a)) for a in CONTRACT}
    if min(sizes.values()) < 1:
        raise BadInput(f"encoder {who} has {sizes}: each must be a positive integer")
    latent = _feature_size(module, who, **sizes)
    return ExternalEncoder(module.eval(), architecture, latent, **sizes).eval()


def _feature_size(module: nn.Module, who: str, image_size: int, channels: int, frame_stack: int) -> int:
    """D of the module's (2, D) features of two grey stacks; BadInput for anything else."""
    probe = torch.full((2, channels * frame_stack, image_size, image_size), 0.5)
    try:
        with torch.no_grad():
            out = module.eval()(probe)
    except Exception as err:  # noqa: BLE001 - the module is the user's code
        raise BadInput(f"encoder {who} fails on a (2, {channels * frame_stack}, {image_size}, {image_size}) batch: "
                       f"{type(err).__name__}: {str(err).splitlines()[0][:160] if str(err) else ''}") from None
    if not isinstance(out, torch.Tensor) or out.dim() != 2 or out.shape[0] != 2 or out.shape[1] < 1:
        shape = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
        raise BadInput(f"encoder {who} gives {shape} for a batch of 2 stacks; the contract is features (N, D)")
    if not torch.isfinite(out).all():
        raise BadInput(f"encoder {who} gives features that are not finite")
    return int(out.shape[1])
