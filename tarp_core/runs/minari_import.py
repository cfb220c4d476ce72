"""`tarp datasets import`: a Minari dataset becomes one tarp file of a suite's task. The file format is
tarp_core.data.minari_io's; which suite and task the frames belong to is resolved here, where the env
registry may be read."""

from __future__ import annotations

from typing import Optional

from tarp_core.data.minari_io import ImportResult, open_minari, write_import
from tarp_core.errors import BadInput
from tarp_core.progress import ProgressFn, no_progress


def import_minari(source: str, out_dir="datasets", out_path=None, suite: Optional[str] = None,
                  task: Optional[str] = None, env_options: Optional[dict] = None, force: bool = False,
                  progress: ProgressFn = no_progress) -> ImportResult:
    """Turn the Minari dataset `source` (an id under MINARI_DATASETS_PATH, or its folder) into one tarp
    file (see write_import). The suite and task are the caller's, else the ones a tarp export records,
    else the gymnasium env that recorded it (`gym:<id>`, its one task). BadInput (one line) for an
    unknown suite or task, or a dataset that names neither."""
    from tarp_core.envs import get_suite

    src = open_minari(source)
    suite = suite or src.suite_name()
    if suite is None:
        raise BadInput(f"{src.what} was not written by tarp and names no gymnasium env: give --suite and --task")
    spec = get_suite(suite)
    if task is None:
        task = src.task_for(spec.name) or (spec.tasks[0] if len(spec.tasks) == 1 else None)
        if task is None:
            raise BadInput(f"{src.what}: give --task (one of {', '.join(spec.tasks)})")
    spec.check_task(task)
    return write_import(src, spec, task, out_dir=out_dir, out_path=out_path, env_options=env_options, force=force,
                        progress=progress)
