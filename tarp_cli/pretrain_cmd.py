"""`tarp pretrain`: train an image encoder on offline multi-task data with one objective."""

import json
from pathlib import Path
from typing import Dict, List, Optional

import typer
from rich.console import Console
from rich.markup import escape

from tarp_cli.context import get_store
from tarp_cli.progress import rich_progress
from tarp_core.errors import BadInput

console = Console()  # the summary goes to stdout; progress bars draw on stderr
DATASETS_ROOT = Path("datasets")
DEFAULT_SUITE = "dmc"


def register(app: typer.Typer) -> None:
    app.command("pretrain")(pretrain_command)


def suites_with_data(root: Path = DATASETS_ROOT) -> List[str]:
    """Names of the datasets/<suite>/ folders that hold dataset files."""
    if not root.is_dir():
        return []
    return sorted(d.name for d in root.iterdir() if d.is_dir() and any(d.glob("*.h5")))


def default_suite(root: Path = DATASETS_ROOT) -> str:
    """The suite whose datasets are found under `root`; dmc when there is none."""
    found = suites_with_data(root)
    if len(found) > 1:
        raise BadInput(f"datasets of several suites found in {root}/ ({', '.join(found)}); choose one with --env")
    return found[0] if found else DEFAULT_SUITE


def default_datasets(suite, root: Path = DATASETS_ROOT) -> List[str]:
    """Each pretrain task's `<task>-expert.h5` in datasets/<suite>/, else every `<task>-*.h5` there."""
    folder = root / suite.name
    files, missing = [], []
    for task in suite.pretrain_tasks:
        found = sorted(folder.glob(f"{task}-*.h5"))
        expert = [p for p in found if p.name == f"{task}-expert.h5"]
        chosen = expert or found
        if not chosen:
            missing.append(task)
        files += [str(p) for p in chosen]
    if missing:
        have = f" (found data for {', '.join(t for t in suite.pretrain_tasks if t not in missing)})" if files else ""
        raise BadInput(f"no {suite.name} datasets for pretrain task{'s' if len(missing) > 1 else ''} "
                       f"{', '.join(missing)} in {folder}/{have}; run `tarp collect --env {suite.name} --tasks "
                       f"{','.join(suite.pretrain_tasks)}` first, or name the files with --data")
    return files


def pretrain_command(
    method: str = typer.Option(..., "--method", help="Pretraining objective: atc or tarp-bc."),
    env: Optional[str] = typer.Option(
        None, "--env", help="Task suite, e.g. dmc (default: the suite of the datasets found in datasets/, "
                            "dmc when there is none)."),
    data: Optional[List[str]] = typer.Option(
        None, "--data", help="Dataset files or folders of them (repeatable; default: the suite's pretrain-task "
                             "datasets datasets/<suite>/<task>-expert.h5)."),
    steps: Optional[int] = typer.Option(None, "--steps", min=1, help="Gradient steps (default: the preset's)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed of initialisation, sampling and augmentation."),
    overrides: Optional[List[str]] = typer.Option(
        None, "--set", help="Override a hyperparameter, key=value (repeatable), e.g. --set lr=3e-4."),
    out: Optional[Path] = typer.Option(
        None, "--out", help="Checkpoint folder (default checkpoints/pretrain-<run id>/). A folder holding a "
                            "training checkpoint is resumed from it."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
):
    """Pretrain an image encoder on offline data and record it as a pretrain run.

    Batches come from the datasets in memory; metrics go to the store (--db) every log_every steps, the full training state to the checkpoint folder every checkpoint_every steps, and the encoder to <folder>/encoder.pt at the end. Transfer it with: tarp transfer --encoder <run id>.
    """
    from tarp_core.config import parse_overrides, pretrain_config
    from tarp_core.data.hdf5 import validate_dataset
    from tarp_core.data.offline import OfflineData, find_datasets, register_datasets
    from tarp_core.encoders import default_checkpoint_dir
    from tarp_core.envs import get_suite
    from tarp_core.objectives import check_method, make_objective
    from tarp_core.objectives.trainer import train

    check_method(method)
    if env is not None:
        get_suite(env)  # an unknown env is refused before anything is read
    if data:
        files = find_datasets(data)
        suite = get_suite(env or validate_dataset(files[0])["suite"])
    else:
        suite = get_suite(env or default_suite())
        files = default_datasets(suite)
    values: Dict = parse_overrides(overrides or [])
    if steps is not None:
        values["steps"] = steps
    if seed is not None:
        values["seed"] = seed

    with rich_progress("steps") as progress:
        dataset = OfflineData.load(files, frame_stack=suite.frame_stack, progress=progress)
        info = dataset.info
        if info.suite != suite.name:
            raise BadInput(f"--env {suite.name} but the datasets are from suite {info.suite}: {', '.join(files)}")
        config = pretrain_config(method, suite.name, values)
        objective = make_objective(method, config, info)  # refuses data the method cannot use

        store = get_store()
        dataset_ids = register_datasets(store, files)
        with store.run(kind="pretrain", method=method, suite=suite.name, seed=int(config["seed"]),
                       config=config) as run:
            for dataset_id in dataset_ids:
                run.use_dataset(dataset_id)
            folder = out if out is not None else default_checkpoint_dir(run.id)
            try:
                result = train(objective, dataset, config, run=run, checkpoint_dir=folder, progress=progress)
            except KeyboardInterrupt:
                console.print(f"run {run.id} interrupted; to continue from its last checkpoint, run the same "
                              f"command again with --out {escape(str(folder))}", highlight=False)
                raise

    summary = {"run_id": run.id, "method": method, "suite": suite.name, "tasks": list(info.tasks),
               "datasets": [str(Path(f)) for f in files], "steps": result["steps"], "metrics": result["metrics"],
               "samples_per_s": result["samples_per_s"], "checkpoint": result["checkpoint"]}
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
        return
    console.print(f"pretrain run {run.id}: {method} on {suite.name} ({', '.join(info.tasks)}), "
                  f"{result['steps']} steps, {info.steps} dataset steps from {len(files)} files", highlight=False)
    shown = {k: v for k, v in result["metrics"].items() if k != "samples_per_s"}
    console.print("  " + "  ".join(f"{k} {v:.4g}" for k, v in shown.items()), highlight=False)
    console.print(f"encoder checkpoint: {escape(result['checkpoint'])}", highlight=False)
    console.print(f"next: tarp transfer --env {suite.name} --task {suite.target_tasks[0]} --encoder {run.id}",
                  highlight=False)
