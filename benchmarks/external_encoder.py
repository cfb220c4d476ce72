"""What an encoder from a TorchScript file costs against tarp's own, for the same weights (issue 37).

A tarp encoder exported with `tarp encoders export` gives the run's features bit for bit; this measures its
frames per second through tarp's wrapper (tarp_core.external_encoders: uint8 -> float in [0, 1] -> the
scripted module) against the native ConvEncoder, alternating over `--rounds` (medians), at the batch of an
acting step (1 stack), of the feature statistics (256) and of a finetuned update (128, forward and backward).

    python benchmarks/external_encoder.py [--seconds 3] [--rounds 3] [--threads 1]
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from tarp_core.encoder_export import export_torchscript
from tarp_core.encoders import load_encoder, save_encoder
from tarp_core.external_encoders import load_external
from tarp_core.memory import keep_freed_memory
from tarp_core.nets import ConvEncoder


def rate(fn, frames: int, seconds: float) -> float:
    fn()
    done, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        fn()
        done += frames
    return done / (time.perf_counter() - start)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    keep_freed_memory()  # as the CLI does (tarp_core/memory.py)
    torch.set_num_threads(args.threads)
    root = Path(tempfile.mkdtemp(prefix="tarp-external-"))
    torch.manual_seed(0)
    checkpoint = save_encoder(root / "atc.pt", ConvEncoder(), method="atc")
    native = load_encoder(str(checkpoint))[0]
    scripted = load_external(export_torchscript(str(checkpoint), root / "atc-ts.pt"))
    cases = {}
    for name, batch, backward in (("act (1 stack)", 1, False), ("statistics (256)", 256, False),
                                  ("finetune update (128, backward)", 128, True)):
        frames = torch.randint(0, 256, (batch, 9, 64, 64), dtype=torch.uint8)

        def step(encoder, frames=frames, backward=backward):
            if backward:
                encoder.zero_grad(set_to_none=True)
                encoder(frames).square().mean().backward()
            else:
                with torch.no_grad():
                    encoder(frames)

        rounds = [(rate(lambda: step(native), batch, args.seconds), rate(lambda: step(scripted), batch, args.seconds))
                  for _ in range(args.rounds)]
        tarp_rate, file_rate = (float(np.median([r[i] for r in rounds])) for i in (0, 1))
        cases[name] = {"native_frames_per_s": round(tarp_rate, 1), "file_frames_per_s": round(file_rate, 1),
                       "file_vs_native": round(file_rate / tarp_rate, 2)}
    print(json.dumps({"threads": args.threads, "cases": cases}))


if __name__ == "__main__":
    main()
