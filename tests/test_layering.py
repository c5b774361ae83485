"""The package layering of the README: the workflow's library never depends on the simulator.

The simulator (top-level ``simulator/``) writes raw files in the layout ``scanflow.simulated_layout``
declares; scanflow reads only that layout. A stray import would make every real-data site load the
simulator's numba kernels and tie the library to a test harness.
"""

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
    return names


def importers_of(package: str, folders: tuple[str, ...]) -> list[str]:
    return sorted(
        f"{path.relative_to(REPO)} imports {name}"
        for folder in folders
        for path in (REPO / folder).rglob("*.py")
        for name in imported_modules(path)
        if name == package or name.startswith(package + ".")
    )


def test_scanflow_and_drivers_never_import_the_simulator():
    assert importers_of("simulator", ("scanflow", "drivers")) == []


def test_the_simulate_stage_is_the_workflow_s_only_way_into_the_simulator():
    assert importers_of("simulator", ("stages",)) == ["stages/simulate.py imports simulator.simulate"]


def test_the_check_finds_an_import_where_there_is_one():
    """The check itself finds an import where there is one (here: the simulator's own use of scanflow)."""
    assert "simulator/simulate.py imports scanflow.simulated_layout" in importers_of("scanflow", ("simulator",))
