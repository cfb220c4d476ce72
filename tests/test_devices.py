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
