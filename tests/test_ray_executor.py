"""--executor ray: a real two-node Ray cluster on 127.0.0.1 runs a tiny recipe against a PostgreSQL store;
a Ray worker killed in the middle of a job is retried and every run ends completed, once."""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from helpers import REPO, walker_recipe
from postgres_fixtures import postgres_server, postgres_url  # noqa: F401 - fixtures
from tarp_core.store import Store

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'tarp[ray]')")
RAY = Path(sys.executable).with_name("ray")

RECIPE = walker_recipe(["tarp-bc"], ["pretrained"], """
[scales.tiny]
seeds = [0, 1]
transfer_steps = 2000
transfer_set = { "sac.initial_steps" = 24, "sac.batch_size" = 8, eval_every = 500, eval_episodes = 1, episode_steps = 30, checkpoint_every = 100 }
""")
# Short leases so that a killed worker's claim and run are taken over within seconds, not a minute.
FAST = {"TARP_CLAIM_LEASE_S": "30", "TARP_ABANDONED_AFTER_S": "12", "MUJOCO_GL": "egl", "RAY_USAGE_STATS_ENABLED": "0"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def cluster(postgres_server):  # noqa: F811
    """A Ray head and a second node on this machine, one CPU each; stopped (and its files gone) after.

    The nodes know the store's password as a cluster's nodes do (README, "Scaling out"): from their
    ~/.pgpass, not from the driver (which gives its tasks the store URL without it)."""
    temp = Path(tempfile.mkdtemp(prefix="tarp-ray-"))  # short: Ray's socket paths must stay < 108 bytes
    # HOME in the temporary folder too: a token that an earlier local Ray instance left in ~/.ray would
    # make the head ask the second node for it.
    pgpass = temp / ".pgpass"
    pgpass.write_text(f"127.0.0.1:{postgres_server.port}:*:*:{postgres_server.password}\n")
    pgpass.chmod(0o600)  # libpq ignores a password file others can read
    env = {k: v for k, v in os.environ.items() if k != "PGPASSWORD"}  # none leaked by an earlier test in-process
    env = dict(env, **FAST, HOME=str(temp), PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    port = _free_port()
    common = ["--num-cpus", "1", "--node-ip-address", "127.0.0.1", "--disable-usage-stats"]
    head = subprocess.run([str(RAY), "start", "--head", "--port", str(port), "--include-dashboard", "false",
                           "--temp-dir", str(temp), *common], env=env, capture_output=True, text=True, timeout=180)
    if head.returncode != 0:
        pytest.skip(f"could not start a Ray head: {head.stderr[-500:]}")
    address = f"127.0.0.1:{port}"
    try:
        worker = subprocess.run([str(RAY), "start", "--address", address, *common], env=env, capture_output=True,
                                text=True, timeout=180)
        assert worker.returncode == 0, worker.stderr[-2000:]
        yield address, env
    finally:
        subprocess.run([str(RAY), "stop", "--force"], env=env, capture_output=True, timeout=120)
        shutil.rmtree(temp, ignore_errors=True)


def _job_workers():
    """pids of Ray worker processes now running a tarp job (Ray names them ray::<task name>)."""
    out = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True).stdout
    return [int(line.split()[0]) for line in out.splitlines()[1:] if "ray::tarp transfer" in line]


def test_a_recipe_on_a_two_node_ray_cluster_survives_a_killed_worker(cluster, postgres_url, tmp_path):  # noqa: F811
    address, env = cluster
    recipe = tmp_path / "ray-recipe.toml"
    recipe.write_text(RECIPE)
    env = dict(env, TARP_DB=postgres_url)
    runner = subprocess.Popen([sys.executable, "-m", "tarp_cli", "experiment", "run", str(recipe), "--scale", "tiny",
                               "--executor", "ray", "--address", address, "--root", str(tmp_path), "--json"],
                              cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    store = Store(postgres_url, abandoned_after_s=float(FAST["TARP_ABANDONED_AFTER_S"]))
    deadline, killed = time.time() + 600, None
    while killed is None and runner.poll() is None and time.time() < deadline:
        transfers = [r for r in store.list_runs(kind="transfer") if r.status == "running"]
        workers = _job_workers()
        if transfers and workers and list(tmp_path.glob("checkpoints/*/resume.pt")):
            killed = workers[0]
            os.kill(killed, signal.SIGKILL)  # in the middle of the transfer job
        time.sleep(0.2)
    out, err = runner.communicate(timeout=900)
    assert killed is not None, f"the recipe ended (exit code {runner.returncode}) before a worker was killed: {err[-3000:]}"
    assert runner.returncode == 0, err[-3000:]
    assert out.lstrip().startswith("{"), out[:3000]
    jobs = json.loads(out)["jobs"]
    assert {j["status"] for j in jobs} == {"done"}
    runs = store.list_runs()
    assert all(r.status == "completed" for r in runs), [(r.id, r.kind, r.status) for r in runs]
    transfers = [r for r in runs if r.kind == "transfer"]
    assert sorted(r.seed for r in transfers) == [0, 1]  # each seed's run exists once: resumed, not redone
    assert len([r for r in runs if r.kind == "pretrain"]) == 1
