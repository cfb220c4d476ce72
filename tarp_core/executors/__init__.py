"""Where recipe jobs run: `local` (this process or a process pool, tarp_core.executors.local) or `ray`
(tasks on a Ray cluster, tarp_core.executors.ray_cluster); every executor runs the one job body,
tarp_core.executors.jobs.run_jobs."""

EXECUTORS = ("local", "ray")
