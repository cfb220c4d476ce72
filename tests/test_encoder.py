"""The shared conv encoder and its checkpoint: shapes, scaling, save/load and the spec check."""

import pytest
import torch

from tarp_core.encoders import check_spec, load_encoder, save_encoder
from tarp_core.errors import BadInput
from tarp_core.nets import ConvEncoder, conv_channels, mlp


def test_paper_architecture_at_64_and_128():
    assert conv_channels(64) == (8, 16, 32, 64)
    assert conv_channels(128) == (8, 16, 32, 64, 64)
    enc = ConvEncoder(image_size=64, in_channels=9, latent=256)
    convs = [m for m in enc.convs if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == [8, 16, 32, 64]
    assert all(c.kernel_size == (3, 3) and c.stride == (2, 2) for c in convs)
    assert enc.linear.in_features == 64 * 4 * 4
    assert enc(torch.zeros(2, 9, 64, 64, dtype=torch.uint8)).shape == (2, 256)
    big = ConvEncoder(image_size=128)
    assert big(torch.zeros(1, 9, 128, 128, dtype=torch.uint8)).shape == (1, 256)
    assert enc.spec == {"architecture": enc.spec["architecture"], "image_size": 64, "channels": 3,
                        "frame_stack": 3, "latent": 256}
    with pytest.raises(ValueError):
        ConvEncoder(image_size=60)


def test_uint8_input_is_scaled_to_minus_one_one():
    enc = ConvEncoder(image_size=32, in_channels=3, frame_stack=1)
    seen = {}
    enc.convs[0].register_forward_pre_hook(lambda m, args: seen.setdefault("x", args[0]))
    frames = torch.tensor([0, 255], dtype=torch.uint8).repeat(3 * 32 * 16).view(1, 3, 32, 32)
    enc(frames)
    assert seen["x"].dtype == torch.float32
    assert seen["x"].min() == -1.0 and seen["x"].max() == 1.0
    # Float pixel values 0..255 give the same latent, and are not modified in place.
    floats = frames.float()
    assert torch.allclose(enc(floats), enc(frames))
    assert floats.max() == 255.0


def test_mlp_layers():
    net = mlp(4, 16, 2, layers=2)
    assert [m.out_features for m in net if isinstance(m, torch.nn.Linear)] == [16, 16, 2]
    assert mlp(4, 16, 2, layers=0)(torch.zeros(3, 4)).shape == (3, 2)


def test_checkpoint_round_trip(tmp_path):
    enc = ConvEncoder()
    path = save_encoder(tmp_path / "encoder.pt", enc, "atc", run_id=7)
    loaded, ckpt = load_encoder(path)
    assert ckpt["method"] == "atc" and ckpt["run_id"] == 7 and ckpt["spec"] == enc.spec
    x = torch.randint(0, 255, (2, 9, 64, 64), dtype=torch.uint8)
    assert torch.equal(loaded(x), enc(x))
    loaded_from_dir, _ = load_encoder(tmp_path)  # a checkpoint folder names its encoder.pt
    assert torch.equal(loaded_from_dir(x), enc(x))


def test_mismatched_spec_is_refused_in_one_line(tmp_path):
    path = save_encoder(tmp_path / "encoder.pt", ConvEncoder(), "tarp-bc", run_id=7)
    with pytest.raises(BadInput) as err:
        load_encoder(path, expect={"image_size": 128, "channels": 3, "frame_stack": 3}, env="dmc")
    assert str(err.value) == "encoder of run 7 expects 64x64 images with 3 stacked frames, but env dmc gives 128x128 images with 3"
    with pytest.raises(BadInput, match="with 3 stacked frames, but env dmc gives 64x64 images with 4"):
        load_encoder(path, expect={"image_size": 64, "channels": 3, "frame_stack": 4}, env="dmc")
    with pytest.raises(BadInput, match="3-channel frames"):
        check_spec(ConvEncoder().spec, {"channels": 1}, "x")


def test_bad_checkpoint_sources(tmp_path):
    with pytest.raises(BadInput, match="not found"):
        load_encoder(tmp_path / "nope.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"garbage")
    with pytest.raises(BadInput, match="is not an encoder checkpoint"):
        load_encoder(junk)
    torch.save({"objective": {}, "step": 3}, tmp_path / "train-00000003.pt")
    with pytest.raises(BadInput, match="training checkpoint"):
        load_encoder(tmp_path / "train-00000003.pt")
    with pytest.raises(BadInput, match="run id"):
        load_encoder("12")


def test_run_id_resolves_through_the_store(tmp_path):
    from tarp_core.store import Store

    store = Store(f"sqlite:///{tmp_path / 'runs.db'}")
    with store.run(kind="pretrain", method="atc", suite="dmc", seed=0, config={}) as run:
        path = save_encoder(tmp_path / "encoder.pt", ConvEncoder(), "atc", run.id)
        run.set_checkpoint(path)
    with store.run(kind="pretrain", method="atc", suite="dmc", seed=1, config={}) as empty:
        pass
    encoder, ckpt = load_encoder(str(run.id), store=store)
    assert ckpt["run_id"] == run.id and isinstance(encoder, ConvEncoder)
    with pytest.raises(BadInput, match=f"run {empty.id} .* has no encoder checkpoint"):
        load_encoder(empty.id, store=store)
    with pytest.raises(BadInput, match="no run with id 999"):
        load_encoder(999, store=store)
    (tmp_path / "encoder.pt").unlink()
    with pytest.raises(BadInput, match=f"not found: .*encoder.pt \\(recorded by run {run.id}\\)"):
        load_encoder(run.id, store=store)
