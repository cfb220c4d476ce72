"""Saliency maps of frozen encoders (tarp saliency) and the side-by-side report, on tiny real data."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from PIL import Image

from helpers import SMALL
from tarp_core.runs.saliency import SaliencySpec
from tarp_core.runs.saliency import key as saliency_key
from tarp_core.runs.saliency import run as saliency_run
from tarp_core.analysis import choose_frames, load_analysis_input, saliency_maps, saliency_summary
from tarp_core.analysis.inputs import frame_starts
from tarp_core.errors import BadInput
from tarp_core.report.analysis import plot_saliency
from test_probe import cli, pretrained_encoder

torch.set_num_threads(1)


def saliency(encoder, store, files=(), *, out_dir, **options):
    """One saliency run through the run layer (tarp_core.runs.saliency); its run id."""
    spec = SaliencySpec(str(encoder), data=tuple(map(str, files)), out=str(out_dir), **options)
    return saliency_run(spec, store).run_id


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    return pretrained_encoder(tmp_path_factory.mktemp("saliency"), steps=100)


def test_maps_are_non_negative_on_the_same_frames_for_every_encoder(trained, tmp_path):
    store, encoder_run, files = trained
    bc = saliency_summary(store, saliency(encoder_run, store, frames=4, out_dir=tmp_path))
    scratch = saliency_summary(store, saliency("scratch", store, files=files, frames=4, out_dir=tmp_path))
    assert bc["frames"] == scratch["frames"]          # same datasets and seed: the same frames

    maps = np.load(bc["maps"])
    assert maps["maps"].shape == (4, SMALL, SMALL) and maps["frames"].shape == (4, SMALL, SMALL, 3)
    assert (maps["maps"] >= 0).all() and np.isfinite(maps["maps"]).all() and maps["maps"].max() > 0
    assert maps["mean_map"].shape == (SMALL, SMALL) and str(maps["method"]) == "tarp-bc"
    assert (maps["step"] >= 2).all()                  # every stack holds three distinct frames
    with Image.open(bc["png"]) as image:
        assert image.format == "PNG" and image.size[0] > 4 * 50

    # The square (the state tarp-bc learnt to act on) draws more saliency than the noise around it,
    # and more than it does for a random encoder (measured, mean over latent dimensions of |dz_j/dx|:
    # 1.13 vs 0.80; the gradient of ||z|| gave 1.93 vs 0.99).
    def on_square(found):
        m = np.load(found["maps"])
        square = m["frames"].min(-1) > 200
        return m["maps"][square].mean() / m["maps"][~square].mean()

    assert on_square(bc) > 1.05 and on_square(bc) > 1.3 * on_square(scratch)

    run = store.get_run(bc["run_id"])
    assert (run.kind, run.method, run.parent_id, run.config["target"]) == ("probe", "tarp-bc", encoder_run,
                                                                          "saliency")
    assert [a.kind for a in store.artifacts(run.id)] == ["saliency", "saliency-maps"]
    assert store.last_metrics(run.id)["saliency/mean_abs_grad"].value == pytest.approx(bc["mean_abs_grad"])

    figure = plot_saliency(store, None, tmp_path / "side-by-side.png")  # the latest run of each method
    with Image.open(figure) as image:
        assert image.format == "PNG" and image.size[0] > 3 * 150 and image.size[1] > 4 * 150

    spec = SaliencySpec(str(encoder_run), data=tuple(files), frames=4)
    assert store.find_by_key(saliency_key(spec, store)).id == bc["run_id"]
    assert store.find_by_key(saliency_key(replace(spec, seed=1), store)) is None
    other = saliency(encoder_run, store, frames=4, seed=1, out_dir=tmp_path)
    with pytest.raises(BadInput, match="different frames"):
        plot_saliency(store, [bc["run_id"], other], tmp_path / "mixed.png")
    with pytest.raises(BadInput, match="not a saliency run"):
        plot_saliency(store, [encoder_run], tmp_path / "wrong.png")
    summed = saliency(encoder_run, store, frames=4, reduce="sum", out_dir=tmp_path)
    with pytest.raises(BadInput, match="use different reductions \\(jacobian, sum\\)"):
        plot_saliency(store, [bc["run_id"], summed], tmp_path / "mixed-reductions.png")


def test_maps_are_the_mean_over_latent_dimensions_of_the_absolute_gradient(trained):
    store, encoder_run, _ = trained
    inp = load_analysis_input(store, encoder_run)
    index = choose_frames(inp.data, 2, seed=3)
    np.testing.assert_array_equal(index, choose_frames(inp.data, 2, seed=3))  # seeded: the same frames
    stacks = inp.data.stack(torch.from_numpy(index), torch.from_numpy(frame_starts(inp.data, index)))
    maps = saliency_maps(inp.encoder, stacks)
    enc, x = inp.encoder.double(), stacks[:1].double()
    y, xx, eps = 7, 9, 1e-4
    slopes = []
    for c in range(x.shape[1]):  # finite differences of every z_j per channel of the pixel
        bumped = x.clone()
        bumped[0, c, y, xx] += eps
        slopes.append(((enc(bumped) - enc(x)) / eps).abs().mean().item())
    assert maps[0, y, xx] == pytest.approx(np.mean(slopes), rel=1e-2)


class Linear(torch.nn.Module):
    """z = W x on the flattened stack: its saliency is known in closed form, mean_j mean_c |W[j, c, h, w]|."""

    def __init__(self, weight):
        super().__init__()
        self.weight = torch.nn.Parameter(weight)

    def forward(self, obs):
        return obs.float().flatten(1) @ self.weight.flatten(1).T


def test_saliency_of_a_linear_encoder_is_the_mean_absolute_weight():
    weight = torch.randn(5, 3, 4, 6, generator=torch.Generator().manual_seed(0))   # (latent, C, H, W)
    stacks = torch.randint(0, 255, (3, 3, 4, 6), dtype=torch.uint8)
    maps = saliency_maps(Linear(weight), stacks)
    expected = weight.abs().mean(dim=(0, 1)).numpy()
    for m in maps:  # the same on every frame: a linear map's gradient does not depend on the input
        np.testing.assert_allclose(m, expected, rtol=1e-6)


def test_dimensions_that_cancel_or_turn_z_still_count():
    """Where the gradient of one number misses a pixel: z_1 = x_p and z_2 = -x_p cancel in sum(z); a pixel
    that turns z (z_2 = x_q at x_q = 0, beside z_1 = x_r) does not lengthen it, so d||z||/dx_q = 0."""
    weight = torch.zeros(3, 1, 1, 4)
    weight[0, 0, 0, 0], weight[1, 0, 0, 0] = 1.0, -1.0     # pixel 0: in z_1 and, negated, in z_2
    weight[2, 0, 0, 1] = 1.0                               # pixel 1: all of z_3
    weight[0, 0, 0, 2] = 2.0                               # pixel 2: lengthens z_1
    stacks = torch.tensor([[[[0, 0, 50, 0]]]], dtype=torch.uint8)  # pixel 1 is 0, so z_3 = 0
    encoder = Linear(weight)
    jacobian = saliency_maps(encoder, stacks)[0, 0]
    np.testing.assert_allclose(jacobian, [2 / 3, 1 / 3, 2 / 3, 0.0], rtol=1e-6)
    assert saliency_maps(encoder, stacks, reduce="sum")[0, 0, 0] == 0.0      # the signs cancel
    assert saliency_maps(encoder, stacks, reduce="l2")[0, 0, 1] == 0.0       # turns z without lengthening it


def test_cli_saliency_and_its_bad_input(trained, tmp_path, monkeypatch, capsys):
    store, encoder_run, _ = trained
    monkeypatch.chdir(tmp_path)
    db = store.url.replace("sqlite:///", "")
    code, out, err = cli(db, monkeypatch, capsys, "saliency", "--encoder", str(encoder_run), "--frames", "2",
                         "--threads", "1", "--out", str(tmp_path / "maps"), "--json")
    assert code == 0, err
    result = json.loads(out)
    assert (tmp_path / "maps" / f"saliency-{result['run_id']}-tarp-bc.png").exists()
    code, out, err = cli(db, monkeypatch, capsys, "saliency", "--encoder", str(encoder_run), "--frames", "2",
                         "--threads", "1", "--reduce", "sum")
    assert code == 0, err
    assert "on 2 frames" in out and (tmp_path / "reports" / "saliency").is_dir()

    code, _, err = cli(tmp_path / "runs.db", monkeypatch, capsys, "saliency", "--encoder", "nope.pt")
    assert code == 2 and "encoder checkpoint not found: nope.pt" in err
    code, _, err = cli(tmp_path / "runs.db", monkeypatch, capsys, "saliency", "--encoder", "1", "--reduce", "max")
    assert code == 2 and err.strip() == "error: unknown saliency reduction 'max'; accepted: jacobian, l2, sum"
    code, _, err = cli(db, monkeypatch, capsys, "saliency", "--encoder", str(encoder_run), "--frames", "100000")
    assert code == 2 and "more than the" in err
