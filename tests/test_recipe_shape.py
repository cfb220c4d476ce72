"""Every level of a recipe is checked (issue 35, item 8): a misspelt key is refused with the closest known
one, a wrong type with what was expected, a [data] table where [[data]] belongs in one line."""

import pytest

from tarp_core.errors import BadInput
from tarp_core.recipes import load_recipe

from helpers import run_tarp, walker_recipe


def write(tmp_path, text, name="r"):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("old, new, says", [
    ('policy = "expert"', 'polcy = "expert"', "[[data]] has no entry 'polcy'; did you mean 'policy'?"),
    ('policy = "expert"', 'policy = "expert"\nepisods = 3', "[[data]] has no entry 'episods'; did you mean 'episodes'?"),
    ('policy = "expert"', 'policy = "expert"\nepisodes = "many"', "[[data]] episodes must be a whole number, got 'many'"),
    ('tasks = "target"', 'tasks = "target"\nfinetun = [true]', "[transfer] has no entry 'finetun'; did you mean 'finetune'?"),
    ('tasks = "target"', 'tasks = "target"\nfinetune = true', "[transfer] finetune must be a list, got True"),
    ('data = "expert"\n', 'data = "expert"\nset = 3\n', "[[pretrain]] set must be a table, got 3"),
])
def test_a_misspelt_or_mistyped_entry_is_refused(tmp_path, old, new, says):
    text = walker_recipe(["tarp-bc"], ["pretrained"]).replace(old, new, 1)
    with pytest.raises(BadInput) as refused:
        load_recipe(write(tmp_path, text))
    assert says in str(refused.value) and "\n" not in str(refused.value)


def test_a_table_where_a_list_of_tables_belongs(tmp_path):
    text = walker_recipe(["tarp-bc"], ["pretrained"]).replace("[[data]]", "[data]", 1)
    with pytest.raises(BadInput, match=r"data must be a list of tables, written \[\[data\]\]"):
        load_recipe(write(tmp_path, text))


def test_the_cli_says_it_in_one_line(tmp_path):
    path = write(tmp_path, walker_recipe(["tarp-bc"], ["pretrained"]).replace('policy = "expert"', 'polcy = "expert"', 1))
    shown = run_tarp(tmp_path, "experiment", "show", path, timeout=120)
    assert shown.returncode == 2 and "did you mean 'policy'" in shown.stderr and "Traceback" not in shown.stderr
