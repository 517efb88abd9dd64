"""The import graph of m2h_jax: no cycle among its modules, none among its packages, every
import counted (those inside functions too), every package on its floor with imports pointing
to lower floors only, report/ free of JAX, and no library importing a command line.

A "package" is a first-level part of m2h_jax: a subpackage (m2h_jax.rl) or a top-level module
(m2h_jax.config). The checker proves itself on planted cycles in a temporary package.
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest

ROOT = Path(__file__).resolve().parent.parent / "m2h_jax"
# Command lines: nothing inside m2h_jax may import these.
ENTRY_POINTS = {"m2h_jax.train", "m2h_jax.bake", "m2h_jax.eval.__main__"}
# The floors of the package graph (docs/architecture.md): every import points to a lower
# floor, so nothing on a floor imports anything on its own or a higher one.
FLOORS = {
    0: ("constants", "errors", "paths", "workers"),
    1: ("banks", "config", "dsp", "files"),
    2: ("nets", "runlog", "runs", "world"),
    3: ("global_flags", "records", "report"),
    4: ("acoustics", "published", "sounds"),
    5: ("bake", "env"),
    6: ("data", "rl"),
    7: ("agents", "distributed", "experiments"),
    8: ("training",),
    9: ("eval", "train"),
    10: ("diagnostics",),
}
JAX = {"jax", "jaxlib", "flax", "optax", "chex", "orbax"}


def module_name(root: Path, path: Path) -> str:
    parts = path.relative_to(root.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(root: Path) -> nx.DiGraph:
    """module -> modules it imports (anywhere in the file), within the package at `root`."""
    top = root.name
    paths = {module_name(root, p): p for p in root.rglob("*.py")}
    g = nx.DiGraph()
    g.add_nodes_from(paths)
    for name, path in paths.items():
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: resolve against this module's package
                    base = name.split(".")
                    base = base if is_pkg else base[:-1]
                    base = base[: len(base) - node.level + 1]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                # `from pkg import sub` imports the submodule when there is one
                targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in paths else mod
                           for a in node.names]  # fmt: skip
            else:
                continue
            for t in targets:
                while t and t not in paths and "." in t:  # a name inside a module
                    t = t.rsplit(".", 1)[0]
                if t in paths and t != name and t.split(".")[0] == top:
                    g.add_edge(name, t)
    return g


def package_of(module: str) -> str:
    return ".".join(module.split(".")[:2])


def package_graph(g: nx.DiGraph) -> nx.DiGraph:
    p = nx.DiGraph()
    for a, b in g.edges:
        if package_of(a) != package_of(b):
            p.add_edge(package_of(a), package_of(b))
    return p


def cycles(g: nx.DiGraph) -> list[list[str]]:
    return sorted((c for c in nx.simple_cycles(g)), key=len)


def test_no_module_cycles():
    found = cycles(import_graph(ROOT))
    assert not found, "import cycles among modules:\n" + "\n".join(
        " -> ".join([*c, c[0]]) for c in found[:20]
    )


def test_no_package_cycles():
    found = cycles(package_graph(import_graph(ROOT)))
    assert not found, "import cycles among packages:\n" + "\n".join(
        " -> ".join([*c, c[0]]) for c in found[:20]
    )


def test_libraries_never_import_entry_points():
    g = import_graph(ROOT)
    bad = [(a, b) for a, b in g.edges if b in ENTRY_POINTS]
    assert not bad, bad


def test_every_import_goes_down_the_floors():
    floor = {f"m2h_jax.{n}": f for f, names in FLOORS.items() for n in names}
    g = import_graph(ROOT)
    assert {package_of(m) for m in g.nodes} - {"m2h_jax"} == set(floor), "a package without a floor"
    up = sorted((a, b) for a, b in package_graph(g).edges if floor[a] <= floor[b])
    assert not up, f"imports that do not go down a floor: {up}"


def _external(path: Path) -> set[str]:
    """The top-level names of the packages outside m2h_jax that a file imports (anywhere)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            out.add(node.module.split(".")[0])
    return out - {"m2h_jax"}


def test_report_imports_no_jax():
    """report/ (tables, statistics, figures, media, the viewer) and everything it imports read
    no JAX, even inside functions: a report is rebuilt from saved results anywhere."""
    g = import_graph(ROOT)
    paths = {module_name(ROOT, p): p for p in ROOT.rglob("*.py")}
    mods = [m for m in g.nodes if package_of(m) == "m2h_jax.report"]
    reach = set(mods).union(*(nx.descendants(g, m) for m in mods))
    bad = {m: sorted(_external(paths[m]) & JAX) for m in sorted(reach) if _external(paths[m]) & JAX}
    assert not bad, bad


def _plant(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "pkg"
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return root


@pytest.mark.parametrize("inside", [False, True])
def test_checker_finds_a_planted_module_cycle(tmp_path, inside):
    """a -> b at the top, b -> a at the top or inside a function: one cycle either way."""
    back = "def f():\n    from pkg import a\n" if inside else "from pkg import a\n"
    root = _plant(tmp_path, {"__init__.py": "", "a.py": "import pkg.b\n", "b.py": back,
                             "c.py": "from pkg.a import thing\n"})  # fmt: skip
    g = import_graph(root)
    assert set(g.edges) == {("pkg.a", "pkg.b"), ("pkg.b", "pkg.a"), ("pkg.c", "pkg.a")}
    assert cycles(g) == [["pkg.a", "pkg.b"]] or cycles(g) == [["pkg.b", "pkg.a"]]


def test_checker_finds_a_planted_package_cycle(tmp_path):
    """No module cycle, but pkg.x -> pkg.y -> pkg.x as packages (relative imports too)."""
    root = _plant(tmp_path, {
        "__init__.py": "", "x/__init__.py": "", "y/__init__.py": "",
        "x/one.py": "from ..y import two\n", "y/two.py": "x = 1\n",
        "y/three.py": "def g():\n    from pkg.x.four import z\n", "x/four.py": "z = 2\n",
    })  # fmt: skip
    g = import_graph(root)
    assert not cycles(g)
    assert {tuple(sorted(c)) for c in cycles(package_graph(g))} == {("pkg.x", "pkg.y")}
