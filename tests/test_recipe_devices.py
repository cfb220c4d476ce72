"""`tarp experiment run --device/--gpus-per-job`: every run of a recipe on one device, each Ray task asking
for the GPU share its run uses."""

import pytest

from helpers import run_tarp, walker_recipe
from tarp_core.errors import BadInput
from tarp_core.executors.ray_cluster import task_resources
from tarp_core.recipes import load_recipe, plan, run_recipe
from tarp_core.store import Store


def test_a_missing_gpu_or_a_misplaced_share_is_refused_before_anything_runs(tmp_path):
    import torch

    path = tmp_path / "r.toml"
    path.write_text(walker_recipe(["tarp-bc"], ["pretrained"]))
    store = Store(f"sqlite:///{tmp_path}/runs.db")
    recipe = load_recipe(str(path))
    with pytest.raises(BadInput, match="--gpus-per-job is for --executor ray"):
        run_recipe(recipe, "tiny", store, root=tmp_path, gpus_per_job=0.5)
    with pytest.raises(BadInput, match="unknown device 'tpu'"):
        run_recipe(recipe, "tiny", store, root=tmp_path, device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(BadInput, match="CUDA is not available"):
            run_recipe(recipe, "tiny", store, root=tmp_path, device="cuda")
        out = run_tarp(tmp_path, "--db", f"sqlite:///{tmp_path}/runs.db", "experiment", "run", str(path),
                       "--scale", "tiny", "--device", "cuda", "--root", str(tmp_path))
        assert out.returncode == 2 and "CUDA is not available" in out.stderr and "Traceback" not in out.stderr
    assert store.list_runs() == []  # nothing started


def test_ray_tasks_ask_for_the_gpu_share_of_runs_that_use_it():
    jobs = plan(load_recipe("walker-study"), "tiny")
    context = {"threads": 2, "gpus_per_job": 0.25}
    by_stage = {job.stage: job for job in jobs}
    assert task_resources([by_stage["transfer"]], context) == {"num_cpus": 2, "num_gpus": 0.25}
    assert task_resources([by_stage["probe"]], context)["num_gpus"] == 0.25
    assert task_resources([by_stage["collect"]], context) == {"num_cpus": 2, "num_gpus": 0.0}
    assert task_resources([by_stage["transfer"]], {"threads": 1})["num_gpus"] == 0.0
