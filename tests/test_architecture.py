"""The shape of the package: no import cycle, lower packages never import the application, pybullet only
in sim/, and the command line starts without loading torch."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "cnmp_cli"
LOWER = ("cnmp_cli.errors", "cnmp_cli.data", "cnmp_cli.model")  # what data/ and model/ may import


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, top_level_only: bool) -> set[str]:
    """The cnmp_cli modules and third-party top-level packages a file imports."""
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else list(ast.walk(tree))
    out = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            out |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out |= {f"{node.module}.{alias.name}" for alias in node.names}
    return out


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in PACKAGE.rglob("*.py")}


def _cycle(graph: dict[str, set[str]]) -> None:
    """Fails naming the first cycle of ``graph`` (node -> the nodes it imports)."""
    state: dict[str, int] = {}

    def visit(node: str, trail: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                raise AssertionError("import cycle: " + " -> ".join(trail + [node, nxt]))
            if nxt not in state:
                visit(nxt, trail + [node])
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [])


def test_no_module_imports_itself_back_through_a_cycle_counting_imports_inside_functions():
    modules = _modules()
    _cycle(
        {
            name: {m for m in _imports(path, top_level_only=False) if m in modules and m != name}
            for name, path in modules.items()
        }
    )


def test_no_two_folders_of_the_package_import_each_other():
    """Folder level: sim/ and tasks/ (and every other pair of folders) import one way only."""
    modules = _modules()

    def folder(name: str) -> str:
        return ".".join(name.split(".")[:2])

    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        here = folder(name)
        graph.setdefault(here, set())
        graph[here] |= {folder(m) for m in _imports(path, top_level_only=False) if m in modules} - {here}
    _cycle(graph)


def test_data_and_model_never_import_an_application_module():
    for name, path in _modules().items():
        if not name.startswith(("cnmp_cli.data", "cnmp_cli.model")):
            continue
        own = {m for m in _imports(path, top_level_only=False) if m.startswith("cnmp_cli")}
        upward = sorted(m for m in own if not m.startswith(LOWER))
        assert not upward, f"{name} imports {upward}"


def test_the_package_imports_nothing_from_the_labs_studies():
    for name, path in _modules().items():
        lab = sorted(m for m in _imports(path, top_level_only=False) if m.split(".")[0] == "studies")
        assert not lab, f"{name} imports {lab}"


def test_pybullet_is_called_only_inside_sim():
    for name, path in _modules().items():
        if name.startswith("cnmp_cli.sim"):
            continue
        used = {m for m in _imports(path, top_level_only=False) if m.split(".")[0] == "pybullet"}
        used |= {m for m in _imports(path, top_level_only=False) if m == "cnmp_cli.sim.pybullet"}
        assert not used, f"{name} imports {sorted(used)}"


def test_the_command_line_loads_nothing_heavy_and_a_synthetic_task_no_simulator():
    code = (
        "import sys, cnmp_cli, cnmp_cli.cli; heavy = ('torch', 'numba', 'h5py', 'pybullet'); "
        "print(sorted(m for m in heavy if m in sys.modules)); "
        "import cnmp_cli.tasks; cnmp_cli.tasks.get_task('obstacle2d'); "
        "print(sorted(m for m in ('torch', 'pybullet') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["[]", "[]"]
