"""Input saliency of a frozen encoder (paper section 5, figure 6).

The saliency of a pixel is, as the paper defines it (section 5.2, "the average gradient magnitude
for each input pixel with respect to the output"), the mean over the latent dimensions j of
|d z_j / d pixel|, from the encoder's full Jacobian (torch.func.jacrev, frame by frame),
averaged over the channels of the frame stack; `mean_map` averages it over the batch of frames.
The older reductions take the gradient of one number instead, the latent's L2 norm ("l2") or
the sum of its entries ("sum"): there the signs of different dimensions cancel and a pixel that
turns z without lengthening it scores zero, so they are kept only as options (`reduce`). Frames are drawn with a seeded
generator from the frames of the datasets (those at least frame_stack - 1 steps into their
episode, so each stack holds distinct frames), so every encoder analysed on the same datasets
with the same seed sees the SAME frames, and a report can lay methods side by side.

Each analysis is a store run of kind "probe" with config target "saliency"; its PNG (frames with
the saliency drawn over them) is an artifact of kind "saliency", its raw maps (.npz) one of kind
"saliency-maps". The run layer (tarp_core.runs.saliency) opens that run and passes it in.
"""

import os
from pathlib import Path
from typing import Dict, Tuple

import numpy as np
import torch

from tarp_core.analysis.inputs import AnalysisInput, frame_starts
from tarp_core.paths import safe_name
from tarp_core.data.offline import OfflineData
from tarp_core.devices import resolve_device
from tarp_core.errors import BadInput, unknown
from tarp_core.progress import ProgressFn, no_progress

SALIENCY_TARGET = "saliency"
REDUCTIONS = ("jacobian", "l2", "sum")   # jacobian: the paper's; l2 and sum: earlier tarp's
DEFAULT_FRAMES = 8
PNG_KIND, MAPS_KIND = "saliency", "saliency-maps"
MEAN_KEY = "saliency/mean_abs_grad"
OVERLAY_ALPHA = 0.55
TITLES = {"jacobian": "mean_j |d z_j / d pixel|", "l2": "|d ||z|| / d pixel|", "sum": "|d sum(z) / d pixel|"}


def choose_frames(data: OfflineData, count: int, seed: int = 0) -> np.ndarray:
    """`count` global frame indices (sorted), drawn without replacement by a seeded generator."""
    if count < 1:
        raise BadInput(f"--frames must be at least 1, got {count}")
    frames = np.arange(len(data.frames))
    into_episode = frames - frame_starts(data, frames)
    candidates = frames[into_episode >= data.frame_stack - 1]
    if len(candidates) < count:
        candidates = frames
    if len(candidates) < count:
        raise BadInput(f"--frames {count} is more than the {len(candidates)} frames of the datasets")
    return np.sort(np.random.default_rng(int(seed)).choice(candidates, size=count, replace=False))


def saliency_maps(encoder: torch.nn.Module, stacks: torch.Tensor, reduce: str = "jacobian") -> np.ndarray:
    """(B, H, W) float32 saliency of each stack's pixels: mean over latent dimensions of |d z_j / d pixel|
    ("jacobian"), or |d ||z|| / d pixel| ("l2") or |d sum(z) / d pixel| ("sum"); averaged over channels."""
    if reduce not in REDUCTIONS:
        raise unknown("saliency reduction", reduce, REDUCTIONS)
    x = stacks.float()                            # pixel values 0..255, as the encoder scales them
    if reduce == "jacobian":
        return _jacobian_maps(encoder, x)
    x = x.requires_grad_(True)
    z = encoder(x)
    size = z.norm(dim=1) if reduce == "l2" else z.sum(dim=1)
    # Samples do not interact in the encoder, so one backward pass gives every sample's gradient.
    (grad,) = torch.autograd.grad(size.sum(), x)
    return grad.abs().mean(dim=1).cpu().numpy().astype(np.float32)


def _jacobian_maps(encoder: torch.nn.Module, x: torch.Tensor) -> np.ndarray:
    """mean_j mean_c |d z_j / d x_c(h, w)| per stack, from each frame's Jacobian (torch.func.jacrev, which
    vmaps the backward pass over the latent dimensions), one frame at a time so memory holds one Jacobian
    (latent x C x H x W floats: 38 MB for the paper's encoder at 64x64)."""
    from torch.func import functional_call, jacrev

    from tarp_core.external_encoders import ExternalEncoder

    weights = {**{k: v.detach() for k, v in encoder.named_parameters()},
               **{k: v.detach() for k, v in encoder.named_buffers()}}

    def latent(frame: torch.Tensor) -> torch.Tensor:           # (C, H, W) -> (latent,)
        return functional_call(encoder, weights, (frame.unsqueeze(0),)).squeeze(0)

    def one_pass_per_dimension(frame: torch.Tensor) -> torch.Tensor:
        return torch.autograd.functional.jacobian(lambda f: encoder(f.unsqueeze(0)).squeeze(0), frame)

    # TorchScript (or foreign) modules take no functorch transform: a backward pass per latent dimension
    jacobian = one_pass_per_dimension if isinstance(encoder, ExternalEncoder) else jacrev(latent)
    maps = [jacobian(frame).abs().mean(dim=(0, 1)) for frame in x]  # each (H, W)
    return (torch.stack(maps) if maps else x.new_zeros((0, *x.shape[2:]))).cpu().numpy().astype(np.float32)


def display_scale(maps: np.ndarray) -> float:
    """The value drawn at full heat: the 99th percentile of an encoder's maps (robust to a few hot pixels)."""
    scale = float(np.percentile(maps, 99)) if maps.size else 0.0
    return scale if scale > 0 else float(maps.max()) or 1.0


def draw_frame(ax, frame: np.ndarray) -> None:
    """An (H, W, C) uint8 frame without axes (one channel drawn in grey)."""
    if frame.shape[-1] == 1:
        ax.imshow(frame[..., 0], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    else:
        ax.imshow(frame, interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])


def draw_overlay(ax, frame: np.ndarray, heat: np.ndarray, scale: float) -> None:
    """The frame with the saliency (0..scale) drawn over it as a heat map."""
    draw_frame(ax, frame)
    ax.imshow(np.clip(heat / scale, 0.0, 1.0), cmap="jet", alpha=OVERLAY_ALPHA, vmin=0.0, vmax=1.0,
              interpolation="bilinear")


def save_png(fig, path: Path) -> Path:
    """Write the figure to `path` through a temporary name, so a failure leaves no partial PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    fig.savefig(tmp, format="png")
    os.replace(tmp, path)
    return path


def write_saliency_png(frames: np.ndarray, maps: np.ndarray, path, title: str) -> Path:
    """Two rows: the frames (newest frame of each stack), then the saliency drawn over them."""
    from matplotlib.figure import Figure

    n = len(frames)
    fig = Figure(figsize=(1.6 * n, 3.6), dpi=100)
    scale = display_scale(maps)
    for i in range(n):
        top, bottom = fig.add_subplot(2, n, i + 1), fig.add_subplot(2, n, n + i + 1)
        draw_frame(top, frames[i])
        draw_overlay(bottom, frames[i], maps[i], scale)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save_png(fig, Path(path))


def saliency_frames(inp: AnalysisInput, frames: int = DEFAULT_FRAMES, seed: int = 0) -> Tuple[np.ndarray, np.ndarray]:
    """(global frame indices, their episodes' first frames) a saliency analysis draws (choose_frames);
    BadInput, before any run starts, for a count the datasets cannot give."""
    index = choose_frames(inp.data, frames, seed)
    return index, frame_starts(inp.data, index)


def saliency_config(inp: AnalysisInput, frames: int, seed: int, reduce: str) -> Dict:
    """The config a saliency run records (a probe run with target "saliency")."""
    return {**_config(inp.source, inp.files, frames, seed, reduce), **inp.identity, "encoder_checkpoint": inp.checkpoint}


def saliency(inp: AnalysisInput, run, chosen: Tuple[np.ndarray, np.ndarray], *, reduce: str = "jacobian",
             seed: int = 0, out_dir, threads: int = 1, progress: ProgressFn = no_progress,
             device: str = "cpu") -> Dict:
    """Saliency maps of the encoder of `inp` (load_analysis_input) on the frames `chosen`
    (saliency_frames), recorded on `run`, an open store run (anything with .id, .log, .add_artifact).

    Writes <out_dir>/saliency-<run id>-<method>.png and .npz (tarp saliency's default:
    <workspace>/reports/saliency/), artifacts of the run; `saliency_summary` reads them back. Returns
    {"png", "maps", "mean_abs_grad"}. The run layer (tarp_core.runs.saliency) opens the run.
    """
    if reduce not in REDUCTIONS:
        raise unknown("saliency reduction", reduce, REDUCTIONS)
    loaded = inp.data
    index, first = chosen
    out = Path(out_dir)
    previous = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        stacks = loaded.stack(torch.from_numpy(index), torch.from_numpy(first))
        torch_device = resolve_device(device)
        maps = saliency_maps(inp.encoder.to(torch_device), stacks.to(torch_device), reduce)
        progress("saliency", len(index), len(index))
        channels = loaded.info.channels
        shown = stacks[:, -channels:].permute(0, 2, 3, 1).numpy()   # newest frame of each stack, HWC
        episode = np.searchsorted(loaded.episode_frames[:, 0], index, side="right") - 1
        stem = f"saliency-{run.id}-{safe_name(inp.method)}"  # the method comes from the checkpoint file
        maps_path = out / f"{stem}.npz"
        out.mkdir(parents=True, exist_ok=True)
        tmp = out / f"{stem}.partial.npz"
        np.savez_compressed(tmp, frames=shown, maps=maps, mean_map=maps.mean(0), frame_index=index,
                            episode=episode, step=index - first, files=np.asarray(inp.files),
                            method=inp.method, encoder=inp.source, run_id=run.id, reduce=reduce, seed=seed)
        os.replace(tmp, maps_path)
        png = write_saliency_png(shown, maps, out / f"{stem}.png",
                                 f"{inp.method} (encoder {inp.source}): {TITLES[reduce]}")
        run.add_artifact(PNG_KIND, png)
        run.add_artifact(MAPS_KIND, maps_path)
        mean = float(maps.mean())
        run.log(0, {MEAN_KEY: mean, "saliency/frames": len(index)})
    finally:
        torch.set_num_threads(previous)
    return {"png": str(png), "maps": str(maps_path), "mean_abs_grad": mean}


def _config(encoder, files, frames, seed, reduce) -> Dict:
    from tarp_core.analysis.probe import resolved

    return {"target": SALIENCY_TARGET, "frames": int(frames), "seed": int(seed), "reduce": reduce,
            "encoder": str(encoder), "datasets": resolved(files)}


def saliency_summary(store, run_id: int) -> Dict:
    """{"run_id", "method", "encoder", "parent_run", "suite", "datasets", "frames" (global frame indices),
    "png", "maps", "mean_abs_grad"} of a saliency run."""
    run = store.get_run(run_id)
    if run.kind != "probe" or run.config.get("target") != SALIENCY_TARGET:
        raise BadInput(f"run {run_id} is not a saliency run (tarp saliency makes them)")
    paths = {a.kind: a.path for a in store.artifacts(run_id)}
    if MAPS_KIND not in paths or PNG_KIND not in paths:
        raise BadInput(f"saliency run {run_id} ({run.status}) has no maps recorded")
    with np.load(paths[MAPS_KIND]) as maps:
        index = [int(i) for i in maps["frame_index"]]
    last = store.last_metrics(run_id)
    return {"run_id": run.id, "method": run.method, "encoder": run.config.get("encoder"),
            "parent_run": run.parent_id, "suite": run.suite, "datasets": run.config.get("datasets", []),
            "frames": index, "png": paths[PNG_KIND], "maps": paths[MAPS_KIND],
            "mean_abs_grad": last[MEAN_KEY].value if MEAN_KEY in last else None}
