"""The core is headless: importing it never loads the viewer, pyvista or VTK."""

import subprocess
import sys

CORE = (
    "model", "batches", "train", "transfer", "evaluate", "corpus", "schedule", "frames",
    "sequence",
)  # fmt: skip


def test_core_imports_no_viewer_pyvista_or_vtk():
    code = (
        "import sys\n"
        + "".join(f"import sst_core.{m}\n" for m in CORE)
        + "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('pyvista', 'vtk', 'vtkmodules', 'sst_viewer'))\n"
        "print(','.join(bad))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            timeout=300)  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip() == "", f"the core loaded {result.stdout.strip()}"


def _imports() -> dict:
    """``{module: set of sst_core modules it imports}``, lazy imports inside functions too."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent / "sst_core"
    graph = {}
    for path in root.rglob("*.py"):
        parts = path.relative_to(root.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        graph[name] = ast.parse(path.read_text())
    out = {}
    for name, tree in graph.items():
        found = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                for alias in node.names:  # a submodule named in the import, else the module
                    sub = f"{node.module}.{alias.name}"
                    found.add(sub if sub in graph else node.module)
            elif isinstance(node, ast.Import):
                found.update(a.name for a in node.names)
        out[name] = {d for d in found if d in graph and d != name}
    return out


def _cycle(graph: dict) -> list:
    """One import cycle of ``graph`` as a list of modules, or ``[]``."""
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == "open":
                return stack[stack.index(d):] + [d]
            if d not in state and (found := visit(d)):
                return found
        state[m] = "done"
        stack.pop()
        return []

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return []


def test_the_core_has_no_import_cycle():
    graph = {m: {d for d in deps if d != "sst_core"} for m, deps in _imports().items()
             if m != "sst_core"}  # fmt: skip
    assert _cycle(graph) == []


def test_a_cycle_is_found():  # the check above can fail
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]


def test_networks_sit_below_loading_and_transfer():
    """Network modules hold networks; checkpoints load them; transfer runs them together."""
    graph = _imports()
    above = {"sst_core.checkpoint", "sst_core.transfer", "sst_core.train", "sst_core.evaluate"}
    for network in ("sst_core.model", "sst_core.residual", "sst_core.inference",
                    "sst_core.topology", "sst_core.symmetry"):  # fmt: skip
        assert not graph[network] & above, f"{network} imports {graph[network] & above}"
    assert "sst_core.transfer" not in graph["sst_core.checkpoint"]


MODULE_LINES, TRAINER_LINES = 500, 300  # issue 32: modules a reader can hold, one job each


def test_no_core_module_outgrows_its_limit():
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent / "sst_core"
    sizes = {p.relative_to(root).as_posix(): len(p.read_text().splitlines())
             for p in root.rglob("*.py")}  # fmt: skip
    assert {p: n for p, n in sizes.items() if n > MODULE_LINES} == {}
    tree = ast.parse((root / "train.py").read_text())
    trainer = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Trainer")
    assert trainer.end_lineno - trainer.lineno + 1 <= TRAINER_LINES
