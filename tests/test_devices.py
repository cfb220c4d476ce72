"""--device: auto picks what torch sees, a missing GPU is one line and exit 2, runs record their device;
the CUDA path runs where a GPU exists."""

import pytest
import torch

from helpers import run_tarp
from tarp_core.devices import describe_device, resolve_device
from tarp_core.errors import BadInput

NO_CUDA = not torch.cuda.is_available()


def test_auto_and_cpu_resolve_and_bad_names_are_refused():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cpu" if NO_CUDA else "cuda")
    with pytest.raises(BadInput, match="unknown device 'tpu'; accepted: auto"):
        resolve_device("tpu")
    recorded = describe_device(torch.device("cpu"))
    assert recorded["device"] == "cpu" and recorded["torch_version"] == torch.__version__


@pytest.mark.skipif(not NO_CUDA, reason="this machine has CUDA")
@pytest.mark.parametrize("command", [
    ["transfer", "--encoder", "oracle", "--device", "cuda"],
    ["pretrain", "--method", "atc", "--device", "cuda:0"],
    ["probe", "--encoder", "scratch", "--target", "state", "--device", "cuda"],
    ["saliency", "--encoder", "scratch", "--device", "cuda"],
    ["expert", "train", "--env", "dmc", "--task", "walk", "--device", "cuda"],
])
def test_cuda_where_there_is_none_is_one_line_and_exit_2(tmp_path, command):
    result = run_tarp(tmp_path, *command)
    assert result.returncode == 2, result.stderr
    assert "CUDA is not available here" in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "runs.db").exists() or "transfer" not in result.stdout


@pytest.mark.skipif(NO_CUDA, reason="no CUDA device on this machine: the GPU path is checked where one exists")
def test_a_seed_batch_trains_on_the_gpu(tmp_path):
    from tarp_core.runs import transfer
    from tarp_core.store import Store

    store = Store(f"sqlite:///{tmp_path}/runs.db")
    overrides = {"steps": 300, "sac.initial_steps": 100, "eval_every": 150, "eval_episodes": 1, "sac.hidden": 32,
                 "sac.batch_size": 16, "episode_steps": 30}
    spec = transfer.TransferSpec("dmc", "scratch", task="run", seeds=(0, 1), distractors="none",
                                 overrides=overrides, device="cuda", workspace=tmp_path)
    ids = [outcome.run_id for outcome in transfer.run(spec, store)]
    for run_id in ids:
        run = store.get_run(run_id)
        assert run.status == "completed" and run.config["device"].startswith("cuda")
        assert run.config["cuda_version"] != "none"


def _analysis_runs(tmp_path, device: str):
    """A tiny pretraining, state probe and saliency run on `device`; their store records."""
    from helpers import pretrain_squares
    from tarp_core.runs import pretrain, probe, saliency
    from tarp_core.store import Store

    pretrain_squares(tmp_path)
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    tiny = {"steps": 4, "batch_size": 8, "log_every": 1, "device": device}
    made = pretrain.run(pretrain.PretrainSpec("tarp-bc", suite="dmc", overrides=tiny, workspace=tmp_path), store)
    probed = probe.run(probe.ProbeSpec(str(made.run_id), "state", overrides={"steps": 2, "log_every": 1},
                                       device=device, workspace=tmp_path), store)
    drawn = saliency.run(saliency.SaliencySpec(str(made.run_id), frames=2, device=device, workspace=tmp_path), store)
    return store, [store.get_run(o.run_id) for o in (made, probed, drawn)]


def test_every_run_records_its_device_and_versions(tmp_path):
    store, runs = _analysis_runs(tmp_path, "cpu")
    for run in runs:
        assert run.status == "completed"
        assert run.config["device"] == "cpu" and run.config["torch_version"] == torch.__version__, run.kind


@pytest.mark.skipif(NO_CUDA, reason="no CUDA device on this machine: the GPU path is checked where one exists")
def test_pretraining_probes_and_saliency_run_on_the_gpu_with_the_cpus_losses(tmp_path):
    import numpy as np

    store, runs = _analysis_runs(tmp_path / "gpu", "cuda")
    cpu_store, cpu_runs = _analysis_runs(tmp_path / "cpu", "cpu")
    for run in runs:
        assert run.status == "completed" and run.config["device"].startswith("cuda") and run.config["cuda_version"] != "none"
    gpu_loss = [m.value for m in store.metrics(runs[0].id, "loss")]
    cpu_loss = [m.value for m in cpu_store.metrics(cpu_runs[0].id, "loss")]
    assert len(gpu_loss) == 4 and np.allclose(gpu_loss, cpu_loss, rtol=1e-3)  # batches are drawn on the host
