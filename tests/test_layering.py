"""The layering rules of docs (DESIGN.md, "Dependencies point one way"), checked on the source.

Every import in tarp_core (module level and inside functions, `import x` and `from x import y`,
relative ones resolved) is read with `ast`; a module breaking a rule is named with the line.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "tarp_core"

# (layer, the packages its modules must not import)
RULES = {
    "tarp_core.envs": ("tarp_core.policies", "tarp_core.rl", "tarp_core.objectives", "tarp_core.data",
                       "tarp_core.store"),
    "tarp_core.data": ("tarp_core.envs", "tarp_core.policies", "tarp_core.rl", "tarp_core.objectives"),
    "tarp_core.store": ("torch",),
    # The learners and analyses take what the run layer (tarp_core.runs) resolved: no env registry; the
    # learners and objectives take envs, data and a metrics sink (a run), and never see a store.
    "tarp_core.rl": ("tarp_core.envs", "tarp_core.store", "tarp_core.runs", "tarp_core.recipes",
                     "tarp_core.executors"),
    "tarp_core.objectives": ("tarp_core.envs", "tarp_core.store", "tarp_core.runs", "tarp_core.recipes",
                             "tarp_core.executors"),
    "tarp_core.analysis": ("tarp_core.envs",),
}
# Layers that are handed their store runs by the run layer and never open one themselves.
RUN_OPENERS = ("start_run", "resume_run")
HANDED_RUNS = ("tarp_core.data", "tarp_core.objectives", "tarp_core.rl", "tarp_core.analysis")

# Known breaks still to remove, each a (file, imported module): a new one fails, and so does a fixed
# one left listed here. None today.
KNOWN = set()


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path, name: str = None):
    """(imported module, line) for every import statement in the file at `path` (module `name`)."""
    name = name or module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            yield base, node.lineno
            if base == "tarp_core":  # `from tarp_core import policies` imports tarp_core.policies
                for alias in node.names:
                    yield f"{base}.{alias.name}", node.lineno


def within(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def violations(layer: str, forbidden):
    """{(file, forbidden package): [lines]} of the modules of `layer`."""
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        if not within(module_name(path), layer):
            continue
        for imported, line in imports(path):
            for bad in forbidden:
                if within(imported, bad):
                    found.setdefault((str(path.relative_to(PACKAGE.parent)), bad), []).append(line)
    return found


@pytest.mark.parametrize("layer", sorted(RULES))
def test_layer_imports_nothing_above_it(layer):
    found = violations(layer, RULES[layer])
    new = [f"{file}:{','.join(map(str, lines))} imports {bad}" for (file, bad), lines in sorted(found.items())
           if (file, bad) not in KNOWN]
    assert not new, "\n".join(new)
    fixed = [k for k in KNOWN if within(k[0].replace("/", ".")[:-3], layer) and k not in found]
    assert not fixed, f"no longer broken, remove from KNOWN: {fixed}"


def test_the_checker_sees_imports_inside_functions_and_relative_ones(tmp_path):
    source = tmp_path / "m.py"
    source.write_text("import torch\n\ndef f():\n    from ..policies.expert import load_expert\n"
                      "    from tarp_core import rl\n")
    found = set(imports(source, "tarp_core.envs.m"))
    assert {("torch", 1), ("tarp_core.policies.expert", 4), ("tarp_core.rl", 5)} <= found


def opened_runs(path: Path):
    """(call, line) of every store-run opening in the file: `x.start_run(...)`, `x.resume_run(...)`,
    `store.run(...)`."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            attr, owner = node.func.attr, node.func.value
            if attr in RUN_OPENERS or (attr == "run" and isinstance(owner, ast.Name) and owner.id == "store"):
                yield attr, node.lineno


def found_in(layer: str, finder) -> str:
    """`file:line what` of every finding of `finder(path)` ((what, line) pairs) in the modules of `layer`."""
    return "\n".join(f"{path.relative_to(PACKAGE.parent)}:{line} {what}"
                     for path in sorted(PACKAGE.rglob("*.py")) if within(module_name(path), layer)
                     for what, line in finder(path))


def test_the_run_checker_sees_each_way_of_opening_a_run(tmp_path):
    source = tmp_path / "m.py"
    source.write_text("def f(store, s):\n    s.start_run('x')\n    store.resume_run(3)\n"
                      "    with store.run(kind='probe'):\n        pass\n    runs.run(spec, store)\n")
    assert sorted(opened_runs(source)) == [("resume_run", 3), ("run", 4), ("start_run", 2)]


STORE_FREE = ("tarp_core.rl", "tarp_core.objectives")  # handed a run to log to, never the store behind it


def store_uses(path: Path):
    """(what, line) of each way the file reaches a store: a parameter named `store`, a name `store` read,
    an attribute `.store` (a run's store: tarp_core.checkpoint_identity.run_identity reads it for them)."""
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            arguments = node.args.posonlyargs + node.args.args + node.args.kwonlyargs
            for arg in arguments:
                if arg.arg == "store":
                    yield "a parameter store", node.lineno
        elif isinstance(node, ast.Name) and node.id == "store":
            yield "the name store", node.lineno
        elif isinstance(node, ast.Attribute) and node.attr == "store":
            yield "an attribute store", node.lineno
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "getattr"
              and len(node.args) > 1 and isinstance(node.args[1], ast.Constant) and node.args[1].value == "store"):
            yield "getattr store", node.lineno


STORE_RULES = ([(layer, opened_runs) for layer in HANDED_RUNS]  # only the run layer opens store runs
               + [(layer, store_uses) for layer in STORE_FREE])  # the learners and objectives never see a store


@pytest.mark.parametrize("layer, finder", STORE_RULES, ids=[f"{f.__name__}-{layer}" for layer, f in STORE_RULES])
def test_the_run_layer_owns_the_store(layer, finder):
    found = found_in(layer, finder)
    assert not found, found


def test_the_store_checker_sees_parameters_and_names(tmp_path):
    source = tmp_path / "m.py"
    source.write_text("def f(x, *, store=None):\n    return x\n\ndef g(run):\n    return store.get_run(run)\n"
                      "\ndef h(run):\n    return run.store\n\ndef k(run):\n    return getattr(run, 'store', None)\n")
    assert sorted(store_uses(source)) == [("a parameter store", 1), ("an attribute store", 8), ("getattr store", 11),
                                          ("the name store", 5)]


# ---- no import circle between files ------------------------------------------------------------------

def import_graph(packages=("tarp_core", "tarp_cli")):
    """{module: the modules of `packages` it imports}, lazy imports included (an import names the deepest
    module of the packages it reaches: `from tarp_core.envs import suite` the module tarp_core.envs.suite)."""
    root = PACKAGE.parent
    files = {module_name(p): p for package in packages for p in sorted((root / package).rglob("*.py"))}

    def resolve(name):
        while name and name not in files:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for name, path in files.items():
        reached = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom):
                package = name if path.name == "__init__.py" else name.rpartition(".")[0]
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(anchor + ([base] if base else []))
                reached.update(resolve(f"{base}.{alias.name}") for alias in node.names)
            elif isinstance(node, ast.Import):
                reached.update(resolve(alias.name) for alias in node.names)
        graph[name] = {m for m in reached if m and m != name}
    return graph


def circles(graph):
    """The strongly connected groups of more than one module (Tarjan's algorithm, iteratively)."""
    index, low, on_stack, stack, found, counter = {}, {}, set(), [], [], [0]
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter[0]
        counter[0] += 1
        stack.append(start), on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter[0]
                    counter[0] += 1
                    stack.append(child), on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                group = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    group.append(member)
                    if member == node:
                        break
                if len(group) > 1:
                    found.append(sorted(group))
    return found


def test_no_two_files_import_each_other_even_lazily():
    found = circles(import_graph())
    assert not found, "import circles:\n" + "\n".join(" <-> ".join(group) for group in found)


def test_the_circle_finder_finds_a_circle_through_three_modules():
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []
