"""Imports go down the layers, and no module imports itself back through others.

Every .py file of the packages is parsed (not imported) and every import in it taken: at the top,
inside functions (lazy imports count: they still tie the two modules together) and under
`if TYPE_CHECKING`, relative ones resolved, and `importlib.import_module("...")` with a literal
name. Each module belongs to the layer whose name is the longest prefix of its own (`LAYERS`); an
import from one layer into another must be an edge the table allows, and the graph of modules must
have no cycle. docs/architecture.md draws the same table.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("intersect", "recordings", "analysis", "cli")

DOMAIN = ("intersect", "intersect.planner", "intersect.policies", "intersect.episode", "intersect.env")
# Each layer and the layers it may import besides itself, bottom first.
LAYERS: dict[str, tuple[str, ...]] = {
    # the domain: config, state, geometry, world, sensor, belief, seeds, measures, limits, network
    "intersect": (),
    "intersect.planner": ("intersect",),  # the compiled planners
    "intersect.policies": ("intersect", "intersect.planner"),  # the policies, the planners' among them
    "intersect.episode": ("intersect", "intersect.planner", "intersect.policies"),  # the one episode loop
    "intersect.env": ("intersect", "intersect.planner", "intersect.policies", "intersect.episode"),  # Gymnasium
    "recordings": (),  # the package itself holds nothing
    "recordings.format": DOMAIN,  # what a recording is: schema, codec, history, files, run directories
    "recordings.rerun": (*DOMAIN, "recordings.format"),  # the .rrd writer and the viewer stack
    "recordings.runner": (*DOMAIN, "recordings.format", "recordings.rerun"),  # runs episodes into run dirs
    "analysis": (*DOMAIN, "recordings.format"),  # polars jobs over histories
    "cli": (*DOMAIN, "recordings.format", "recordings.rerun", "recordings.runner", "analysis"),
}


@dataclass(frozen=True)
class Import:
    source: str  # the importing module
    target: str  # the imported module (the deepest one the name reaches)
    line: int


def modules(root: Path, packages: Iterable[str]) -> dict[str, Path]:
    """Dotted module name -> file, for every .py file under the packages (a package by its __init__)."""
    found = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def _deepest(name: str, known: Mapping[str, Path]) -> str | None:
    """The module a dotted name reaches: itself, else the nearest package or module above it."""
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def _names(node: ast.AST, module: str, is_package: bool) -> list[str]:
    """The dotted names an import statement (or import_module call) asks for."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if isinstance(node, ast.ImportFrom):
        base = node.module or ""
        if node.level:
            package = module if is_package else module.rpartition(".")[0]
            for _ in range(node.level - 1):
                package = package.rpartition(".")[0]
            base = f"{package}.{base}" if base else package
        return [base, *(f"{base}.{alias.name}" for alias in node.names)]
    if isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
            and isinstance(node.args[0].value, str):
        func = node.func
        called = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""
        if called == "import_module":
            return [node.args[0].value]
    return []


def imports(known: Mapping[str, Path]) -> list[Import]:
    """Every import from one of the known modules into another, wherever in the file it stands."""
    found = []
    for module, path in known.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = _names(node, module, path.name == "__init__.py")
            # `from a.b import c` imports a.b.c when c is a module, else a name of a.b: the deepest
            targets = {_deepest(name, known) for name in (names[1:] or names)} if isinstance(node, ast.ImportFrom) \
                else {_deepest(name, known) for name in names}
            found += [Import(module, t, node.lineno) for t in sorted(targets - {None, module}) if t is not None]
    return found


def layer_of(module: str, layers: Mapping[str, object]) -> str | None:
    """The layer whose name is the longest prefix of the module's (by whole dotted parts)."""
    matches = [layer for layer in layers if module == layer or module.startswith(layer + ".")]
    return max(matches, key=len, default=None)


def upward(found: Iterable[Import], layers: Mapping[str, tuple[str, ...]], known: Mapping[str, Path],
           root: Path) -> list[str]:
    """Each import the table does not allow, and each module in no layer, as a line naming it."""
    lines = [f"{module}: in no layer of the table" for module in known if layer_of(module, layers) is None]
    for edge in found:
        source, target = layer_of(edge.source, layers), layer_of(edge.target, layers)
        if source is not None and target is not None and source != target and target not in layers[source]:
            lines.append(f"{known[edge.source].relative_to(root)}:{edge.line}: {edge.source} imports "
                         f"{edge.target} ({source} -> {target} is not an allowed edge)")
    return lines


def cycles(found: Iterable[Import]) -> list[list[str]]:
    """The import graph's cycles: each strongly connected set of two or more modules (Tarjan's
    algorithm), as one cycle through it, sorted."""
    graph: dict[str, set[str]] = {}
    for edge in found:
        graph.setdefault(edge.source, set()).add(edge.target)
        graph.setdefault(edge.target, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in sorted(graph[node]):
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = set()
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.add(member)
                if member == node:
                    break
            if len(component) > 1:
                components.append(component)

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(_cycle_through(component, graph) for component in components)


def _cycle_through(component: set[str], graph: Mapping[str, set[str]]) -> list[str]:
    """A shortest cycle from the component's first module back to it, inside the component."""
    start = min(component)
    paths = {start: [start]}
    frontier = [start]
    while frontier:
        after = []
        for node in frontier:
            for succ in sorted(graph[node] & component):
                if succ == start:
                    return [*paths[node], start]
                if succ not in paths:
                    paths[succ] = [*paths[node], succ]
                    after.append(succ)
        frontier = after
    raise AssertionError(f"{sorted(component)} is strongly connected but has no cycle through {start}")


def problems(root: Path, packages: Iterable[str], layers: Mapping[str, tuple[str, ...]]) -> list[str]:
    """Every upward import and every cycle of the tree at `root`, one line each."""
    known = modules(root, packages)
    found = imports(known)
    return upward(found, layers, known, root) + [f"import cycle: {' -> '.join(c)}" for c in cycles(found)]


def test_every_import_goes_down_the_layers_and_none_closes_a_cycle() -> None:
    known = modules(ROOT, PACKAGES)
    assert len(known) > 80 and all(layer in [layer_of(m, LAYERS) for m in known] for layer in LAYERS)
    assert problems(ROOT, PACKAGES, LAYERS) == []


def test_every_layer_imports_only_layers_below_it() -> None:
    order = list(LAYERS)
    for layer, allowed in LAYERS.items():
        assert all(order.index(below) < order.index(layer) for below in allowed), layer


def test_the_format_imports_neither_the_viewer_stack_nor_the_runner() -> None:
    assert not {"recordings.rerun", "recordings.runner"} & set(LAYERS["recordings.format"])
    assert "recordings.runner" not in LAYERS["recordings.rerun"]
    assert not {"recordings.runner", "recordings.rerun"} & set(LAYERS["analysis"])


def _tree(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


PLANTED_LAYERS = {"low": (), "low.sub": ("low",), "high": ("low", "low.sub")}
CLEAN = {
    "low/__init__.py": "",
    "low/base.py": "import math\n\nVALUE = math.pi\n",
    "low/sub/__init__.py": "",
    "low/sub/part.py": "from low.base import VALUE\nfrom .. import base\n",
    "high/__init__.py": "",
    "high/leaf.py": "NAME = 'leaf'\n",
    "high/top.py": "from low.sub import part\nimport low.base as b\n\n\ndef f():\n    from low.sub.part import VALUE\n",
}


def test_the_checker_passes_a_clean_tree(tmp_path: Path) -> None:
    root = _tree(tmp_path, CLEAN)
    assert problems(root, ("low", "high"), PLANTED_LAYERS) == []
    edges = {(e.source, e.target) for e in imports(modules(root, ("low", "high")))}
    assert {("low.sub.part", "low.base"), ("high.top", "low.sub.part"), ("high.top", "low.base")} <= edges


def test_the_checker_fails_on_a_planted_upward_import(tmp_path: Path) -> None:
    root = _tree(tmp_path, {**CLEAN, "low/base.py": "VALUE = 1.0\n\n\ndef lazy():\n    from high import leaf\n"})
    assert problems(root, ("low", "high"), PLANTED_LAYERS) == [
        "low/base.py:5: low.base imports high.leaf (low -> high is not an allowed edge)"]


def test_the_checker_fails_on_an_upward_import_between_sub_layers(tmp_path: Path) -> None:
    planted = "import importlib\n\nm = importlib.import_module('low.sub.part')\n"
    root = _tree(tmp_path, {**CLEAN, "low/base.py": planted})
    found = problems(root, ("low", "high"), PLANTED_LAYERS)
    assert found[0] == "low/base.py:3: low.base imports low.sub.part (low -> low.sub is not an allowed edge)"
    assert found[1:] == ["import cycle: low.base -> low.sub.part -> low.base"]


def test_the_checker_fails_on_a_planted_cycle_closed_by_a_lazy_import(tmp_path: Path) -> None:
    root = _tree(tmp_path, {**CLEAN, "low/other.py": "from low import base\n",
                            "low/base.py": "VALUE = 1.0\n\n\ndef lazy():\n    from . import other\n"})
    assert problems(root, ("low", "high"), PLANTED_LAYERS) == ["import cycle: low.base -> low.other -> low.base"]


def test_the_checker_names_a_module_in_no_layer(tmp_path: Path) -> None:
    root = _tree(tmp_path, {**CLEAN, "stray/__init__.py": "", "stray/thing.py": "from low import base\n"})
    assert problems(root, ("low", "high", "stray"), PLANTED_LAYERS) == [
        "stray: in no layer of the table", "stray.thing: in no layer of the table"]


def test_the_install_finds_every_sub_package() -> None:
    import tomllib

    from setuptools import find_packages

    include = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]["include"]
    on_disk = {".".join(p.parent.relative_to(ROOT).parts) for package in PACKAGES
               for p in (ROOT / package).rglob("__init__.py")}
    assert {"recordings.format", "recordings.rerun", "recordings.runner"} <= on_disk
    assert on_disk <= set(find_packages(str(ROOT), include=include))


MAX_LINES = 500  # a package file longer than this holds more than one concern: split it


def long_files(root: Path, packages: Iterable[str], limit: int) -> dict[str, int]:
    """Each .py file of the packages longer than `limit` lines, with its length."""
    lengths = {path.relative_to(root).as_posix(): len(path.read_text().splitlines())
               for path in modules(root, packages).values()}
    return {name: n for name, n in lengths.items() if n > limit}


def test_no_package_file_is_over_five_hundred_lines() -> None:
    assert long_files(ROOT, PACKAGES, MAX_LINES) == {}


def test_the_length_check_finds_a_planted_long_file(tmp_path: Path) -> None:
    root = _tree(tmp_path, {**CLEAN, "low/long.py": "VALUE = 1\n" * (MAX_LINES + 1),
                            "high/edge.py": "VALUE = 1\n" * MAX_LINES})
    assert long_files(root, ("low", "high"), MAX_LINES) == {"low/long.py": MAX_LINES + 1}
