"""Where recipe jobs run: `local` (this process or a process pool, tarp_core.recipes.runner) or `ray`
(tasks on a Ray cluster, tarp_core.executors.ray_cluster)."""

EXECUTORS = ("local", "ray")
