"""The paper's experiments as recipes: one TOML file each (this folder), planned into runs and run with
resumption. See tarp_core/recipes/README.md for the format."""

from tarp_core.recipes.recipe import SCALES, Job, Recipe, load_recipe, plan, recipe_names
from tarp_core.recipes.runner import JobResult, RecipeResult, run_recipe

__all__ = ["SCALES", "Job", "Recipe", "load_recipe", "plan", "recipe_names", "JobResult", "RecipeResult",
           "run_recipe"]
