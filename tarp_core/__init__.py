"""tarp core library: environments, data, objectives, RL, store and reports.

The core never imports typer or rich; long work reports progress through a
`tarp_core.progress.ProgressFn` callback.
"""

__version__ = "0.1.0"
