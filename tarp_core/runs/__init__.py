"""The run layer: what a whole run is (its env, policy or learner, its files and its store record),
above `data`, `envs`, `policies`, `objectives` and `rl`, which know nothing of one another's runs."""
