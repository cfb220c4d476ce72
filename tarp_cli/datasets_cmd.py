"""`tarp datasets list | verify | export | import`: the collected dataset files, and Minari datasets in and out."""

import json
import sys
from pathlib import Path
from typing import List, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from tarp_cli.collect_cmd import format_size
from tarp_cli.context import existing_store, get_store, state
from tarp_cli.progress import rich_progress
from tarp_core.errors import BadInput
from tarp_core.paths import DATASETS

datasets_app = typer.Typer(help="List and verify the dataset files recorded in the store (--db); export them as "
                                "Minari datasets and import Minari datasets.", no_args_is_help=True)
console = Console()


def register(app: typer.Typer) -> None:
    app.add_typer(datasets_app, name="datasets")


@datasets_app.command("list")
def list_command(
    suite: Optional[str] = typer.Option(None, "--suite", help="Only datasets of this suite, e.g. dmc."),
    task: Optional[str] = typer.Option(None, "--task", help="Only datasets of this task."),
    as_json: bool = typer.Option(False, "--json", help="Print a JSON list of datasets (all fields)."),
):
    """List the registered datasets: id, suite, task, policy, supervision, episodes, steps, size, path."""
    store = get_store(read_only=True)
    records = store.list_datasets(suite=suite, task=task)
    if as_json:
        typer.echo(json.dumps([r.to_json() for r in records], indent=2))
        return
    if not records:
        filtered = suite is not None or task is not None
        console.print(f"no datasets{' match these filters' if filtered else ''} in {escape(store.display_url)}"
                      f" (collect some with: tarp collect)")
        return
    console.print(f"datasets in {escape(store.display_url)}")
    table = Table(box=None, padding=(0, 1, 0, 0), pad_edge=False, header_style="bold underline")
    for name in ("id", "suite", "task", "policy", "supervision", "episodes", "steps", "size", "run", "path"):
        table.add_column(name, justify="right" if name in ("id", "episodes", "steps", "size", "run") else "left",
                         no_wrap=name != "path")
    for r in records:
        missing = "" if Path(r.path).exists() else " [red](missing)[/red]"
        table.add_row(str(r.id), r.suite, r.task, escape(r.policy), r.supervision, str(r.episodes), str(r.steps),
                      format_size(r.size_bytes), "-" if r.collect_run_id is None else str(r.collect_run_id),
                      escape(_short_path(r.path)) + missing)
    console.print(table)


def _short_path(path: str) -> str:
    try:
        return str(Path(path).relative_to(Path.cwd()))
    except ValueError:
        return path


def verify_file(path: Path, store) -> dict:
    """Validate one file and compare it with the store's record; {'ok': bool, 'problem': str|None, ...}."""
    from tarp_core.data.hdf5 import dataset_checksum, open_dataset

    result = {"path": str(path), "ok": False, "problem": None, "episodes": None, "steps": None,
              "checksum": None, "registered": False}
    try:
        with open_dataset(path) as ds:
            result.update(episodes=ds.num_episodes, steps=ds.num_steps, suite=ds.attrs["suite"],
                          task=ds.attrs["task"], policy=ds.attrs["policy"])
            problem = ds.value_problem()
            if problem:
                raise BadInput(problem)
    except BadInput as err:
        result["problem"] = str(err)
        return result
    result["checksum"] = dataset_checksum(path)
    record = store.get_dataset(path) if store is not None else None
    if record is not None:
        result["registered"] = True
        result["dataset_id"] = record.id
        if record.checksum != result["checksum"]:
            result["problem"] = (f"{path}: checksum {result['checksum'][:12]}... differs from the store's record "
                                 f"{record.checksum[:12]}... (the file changed after it was collected)")
            return result
        if (record.episodes, record.steps) != (result["episodes"], result["steps"]):
            result["problem"] = (f"{path}: holds {result['episodes']} episodes / {result['steps']} steps but the "
                                 f"store records {record.episodes} / {record.steps}")
            return result
    result["ok"] = True
    return result


@datasets_app.command("verify")
def verify_command(
    files: Optional[List[Path]] = typer.Argument(
        None, help="Dataset files to check (default: every dataset registered in the store)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object per file in a list."),
):
    """Open and validate dataset files, recompute their checksums and compare with the store's records.

    Prints OK or the precise problem per file; exits with code 2 if any file is invalid.
    """
    store = existing_store(read_only=False)
    if not files:
        if store is None:
            from tarp_core.store.engine import display_url

            raise BadInput(f"no files given and no store at {display_url(state.db_url)}; name the files to verify")
        files = [Path(_short_path(r.path)) for r in store.list_datasets()]
        if not files:
            raise BadInput(f"no files given and no datasets registered in {store.display_url}")
    results = [verify_file(Path(f), store) for f in files]
    if as_json:
        typer.echo(json.dumps(results, indent=2))
    else:
        for r in results:
            if r["ok"]:
                where = " (matches the store's record)" if r["registered"] else " (not registered in the store)"
                console.print(f"[green]OK[/green] {escape(r['path'])}: {r['episodes']} episodes, {r['steps']} steps, "
                              f"sha256 {r['checksum'][:12]}...{where}", highlight=False)
            else:
                console.print(f"[red]INVALID[/red] {escape(r['problem'])}", highlight=False)
    if not all(r["ok"] for r in results):
        sys.exit(2)  # an invalid file is bad input


@datasets_app.command("export")
def export_command(
    files: List[Path] = typer.Argument(..., help="tarp dataset files; each becomes one Minari dataset."),
    minari_root: Path = typer.Option(..., "--minari", help="Minari root folder (what MINARI_DATASETS_PATH names); "
                                                           "datasets go to DIR/<id>/data/."),
    dataset_id: Optional[str] = typer.Option(
        None, "--id", help="Minari dataset id NAMESPACE/NAME-vN (one file only; default "
                           "tarp/<suite>/<task>-<policy>-v0)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object per dataset in a list."),
):
    """Write tarp dataset files as Minari datasets that `minari.load_dataset(id)` loads (with MINARI_DATASETS_PATH=DIR).

    Frames are stored raw (lossless), with actions, rewards, terminations, truncations and infos (state, background id, success); the file's attributes are kept under the metadata key "tarp". Needs pip install 'tarp[minari]'.
    """
    from tarp_core.data.minari_io import export_minari, require_minari

    require_minari()
    if dataset_id is not None and len(files) > 1:
        raise BadInput(f"--id names one Minari dataset, but {len(files)} files are given (one dataset per file); "
                       f"export them one at a time or leave out --id")
    results = []
    with rich_progress("episodes") as progress:
        for path in files:
            results.append(export_minari(path, minari_root, dataset_id, progress=progress))
    if as_json:
        typer.echo(json.dumps(results, indent=2))
        return
    for r in results:
        console.print(f"{escape(r['path'])} -> Minari dataset {escape(r['dataset_id'])}: {r['episodes']} episodes, "
                      f"{r['steps']} steps in {escape(r['folder'])}", highlight=False)
    console.print(f"load with: MINARI_DATASETS_PATH={escape(str(minari_root))} python -c \"import minari; "
                  f"minari.load_dataset('{escape(results[0]['dataset_id'])}')\"", highlight=False)


@datasets_app.command("import")
def import_command(
    source: str = typer.Argument(..., metavar="ID_OR_DIR",
                                 help="A Minari dataset id (found under MINARI_DATASETS_PATH, default "
                                      "~/.minari/datasets) or a Minari dataset folder."),
    suite: Optional[str] = typer.Option(None, "--suite", help="Suite the data is for (default: the one tarp "
                                                              "exported it from, or gym:<id> of its env)."),
    task: Optional[str] = typer.Option(None, "--task", help="Task of the suite (default: the exported one, or "
                                                            "the suite's only task)."),
    out: Path = typer.Option(Path(DATASETS), "--out",
                             help="Folder for the file (<out>/<suite>/<task>-<policy>.h5), or a file name ending "
                                  "in .h5."),
    set_: List[str] = typer.Option([], "--set", help="Expected env.image_size / env.frame_stack, key=value "
                                                     "(default: the exported file's, else the suite's)."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing file."),
    as_json: bool = typer.Option(False, "--json", help="Print the result as JSON."),
):
    """Turn a Minari dataset with image observations into a tarp dataset file that tarp pretrain reads like a collected one.

    The frames must fit the suite: (H, W, C) frames or tarp-style (frame_stack*C, H, W) stacks at the suite's image size; a dataset without images, or with frames that do not fit, is refused (exit 2). The file is recorded in the store (see tarp datasets list).
    """
    from tarp_core.hyperparameters import parse_overrides
    from tarp_core.data.hdf5 import dataset_checksum
    from tarp_core.data.minari_io import require_minari
    from tarp_core.runs.minari_import import import_minari
    from tarp_core.envs import env_options

    require_minari()
    options, other = env_options(parse_overrides(set_))
    if other or "action_repeat" in options:
        bad = sorted(other) + (["env.action_repeat"] if "action_repeat" in options else [])
        raise BadInput(f"tarp datasets import --set takes env.image_size and env.frame_stack, not {', '.join(bad)}")
    out_path = out if out.suffix == ".h5" else None
    with rich_progress("episodes") as progress:
        result = import_minari(source, out_dir=out, out_path=out_path, suite=suite, task=task, env_options=options,
                               force=force, progress=progress)
    store = get_store()
    size = result.path.stat().st_size
    dataset_id = store.register_dataset(result.path, result.suite, result.task, result.policy, result.episodes,
                                        result.steps, size, dataset_checksum(result.path),
                                        supervision=result.supervision)
    if as_json:
        typer.echo(json.dumps(dict(result.as_dict(), registered_id=dataset_id, size_bytes=size), indent=2))
        return
    console.print(f"Minari dataset {escape(result.dataset_id)} -> {escape(str(result.path))}: {result.suite} "
                  f"{escape(result.task)}, {result.episodes} episodes, {result.steps} steps, {format_size(size)} "
                  f"(dataset {dataset_id} in the store)", highlight=False)
    if not result.has_state:
        console.print("  its infos hold no state: the oracle baseline and state probes cannot use it", highlight=False)
    console.print(f"pretrain on it with: tarp pretrain --env {escape(result.suite)} --data "
                  f"{escape(str(result.path))} --method ...", highlight=False)
