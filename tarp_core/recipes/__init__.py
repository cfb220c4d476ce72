"""The paper's experiments as recipes: one TOML file each (this folder), planned into runs and run with
resumption. See tarp_core/recipes/README.md for the format."""

from tarp_core.recipes.recipe import SCALES, Job, Recipe, load_recipe, plan, recipe_names

__all__ = ["SCALES", "Job", "Recipe", "load_recipe", "plan", "recipe_names", "JobResult", "RecipeResult",
           "run_recipe"]
_RUNNER = ("JobResult", "RecipeResult", "run_recipe")


def __getattr__(name):
    # The runner pulls in the run layer (torch, simulators); the CLI's --help reads only the scales.
    if name in _RUNNER:
        from tarp_core.recipes import runner

        return getattr(runner, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
