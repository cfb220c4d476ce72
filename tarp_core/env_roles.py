"""The two envs of a lockstep member, by name. The learners (tarp_core.rl) ask for them and the envs
that serve the members (tarp_core.envs.members) answer to them; neither layer imports the other, so
the names live here."""

TRAIN, EVAL = "train", "eval"  # the env a member learns in, and the one it is evaluated in
