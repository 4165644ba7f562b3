"""
The package's imports run down its floors only: no back-arrow, no cycle, no private name, no sys.path edit.
experiments/ and benchmarks/ sit above the package: they import any of its modules, but no private name.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "sb3_pixgoal"
# Lowest first: a module imports from its own subpackage or from a lower floor, never from a higher or a neighbour.
FLOORS = [
    ("common", "diagnostics"),  # model parts shared by the algorithm and the baselines; measures of a run
    ("envs", "her", "data"),  # the envs; the HER buffer and its reward labellers; offline datasets and their uses
    ("contrastive_td3", "baselines"),  # the algorithm; the baselines
    ("training",),  # run infrastructure, given the algorithm class
    ("zoo",),  # rl-zoo3 integration
    ("cli",),  # the command line and the analysis it alone uses
    ("__init__",),  # the package's face: its top-level modules
]
FLOOR = {part: level for level, parts in enumerate(FLOORS) for part in parts}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def subpackage(module: str) -> str:
    parts = module.split(".")
    top_level = len(parts) == 1 or (PACKAGE / f"{parts[1]}.py").exists()  # __init__, __main__
    return "__init__" if top_level else parts[1]


def imports(path: Path) -> list[tuple[str, list[str]]]:
    """:return: ``(module, names)`` of every sb3_pixgoal import in the file, at any depth (lazy ones too)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "sb3_pixgoal":
            found.append((node.module, [alias.name for alias in node.names]))
        elif isinstance(node, ast.Import):
            found += [(alias.name, []) for alias in node.names if alias.name.split(".")[0] == "sb3_pixgoal"]
    return found


MODULES = {module_name(path): path for path in PACKAGE.rglob("*.py")}


def targets(imported: str, names: list[str]) -> list[str]:
    """:return: The modules an import runs to: the submodules it names (``from pkg import module``), else its module."""
    submodules = [f"{imported}.{name}" for name in names if f"{imported}.{name}" in MODULES]
    return submodules or [imported]


GRAPH = {
    module: {target for imported, names in imports(path) for target in targets(imported, names) if target != module}
    for module, path in MODULES.items()
}


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_run_down_the_floors(module):
    source = subpackage(module)
    for target in GRAPH[module]:
        goal = subpackage(target)
        if goal == source or (target == "sb3_pixgoal" and module == "sb3_pixgoal.__main__"):
            continue
        assert FLOOR[goal] < FLOOR[source], f"{module} imports {target}: from floor {FLOOR[source]} to {FLOOR[goal]}"


def test_no_cycles():
    done: set[str] = set()

    def visit(module: str, path: list[str]) -> None:
        if module in path:
            raise AssertionError(" -> ".join([*path[path.index(module) :], module]))
        if module in done or module not in GRAPH:
            return
        for target in GRAPH[module]:
            visit(target, [*path, module])
        done.add(module)

    for module in sorted(GRAPH):
        visit(module, [])


#: The scripts outside the package, which import from it.
SCRIPTS = {
    str(path.relative_to(ROOT)): path for folder in ("experiments", "benchmarks") for path in (ROOT / folder).rglob("*.py")
}


@pytest.mark.parametrize("where", ["package", "scripts"])
def test_no_private_names_across_modules(where):
    files = {"package": MODULES, "scripts": SCRIPTS}[where]
    assert files
    private = [
        f"{module} imports {name} from {imported}"
        for module, path in files.items()
        for imported, names in imports(path)
        for name in [*names, *imported.split(".")]
        if name.startswith("_") and not name.startswith("__")
    ]
    assert not private


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_scripts_import_modules_that_exist(script):
    # An experiment that names a moved or removed module fails here, not when it is next run
    missing = [imported for imported, _ in imports(SCRIPTS[script]) if imported not in MODULES]
    assert not missing, f"{script} imports {missing}"


@pytest.mark.parametrize("folder", ["sb3_pixgoal", "benchmarks", "experiments"])
def test_no_sys_path_edits(folder):
    edits = [str(path) for path in (ROOT / folder).rglob("*.py") if "sys.path" in path.read_text()]
    assert not edits


def test_every_subpackage_has_a_floor():
    assert {subpackage(module) for module in MODULES} <= set(FLOOR)
