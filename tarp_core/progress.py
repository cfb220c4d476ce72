"""Progress reporting without a UI dependency.

Long-running core functions take `progress: ProgressFn` and call it as
`progress(phase, done, total, **fields)`: `phase` names the work (e.g.
"collect walk"), `done` and `total` count its units (`total` may be None), and
`fields` carry extra numbers to show (e.g. `ret=512.3`). The CLI renders these
as rich progress bars; library users may pass their own function.
"""

from typing import Callable, Optional

ProgressFn = Callable[..., None]


def no_progress(phase: str, done: int, total: Optional[int] = None, **fields) -> None:
    """The default callback: report nothing."""
