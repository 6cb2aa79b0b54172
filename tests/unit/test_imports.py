"""Imports inside `rrt_ray` point one way only: the module-level import graph has no cycle.

Every `.py` file under `rrt_ray/` is parsed with `ast` (nothing is imported), and EVERY import
statement counts: module level, inside functions and methods, under `if TYPE_CHECKING:`,
`import x` and `from x import y` alike, relative ones resolved against the importing module.
A lazy import inside a function is still a dependency (it is only deferred), so it counts too.

Edges, restricted to modules of `rrt_ray`:
* `import rrt_ray.a.b` and `from rrt_ray.a.b import name` -> `rrt_ray.a.b`;
* `from rrt_ray.a import name` -> `rrt_ray.a.name` if that is a module, else `rrt_ray.a`
  (the name is then an attribute of the package's `__init__`);
* importing `rrt_ray.a.b` first runs the `__init__` of every package above it, so the edge also
  goes to each of those packages, except the packages that contain the importing module itself:
  those are already being imported when it runs (`rrt_ray.explorer.actor` importing
  `rrt_ray.explorer.explorer` does not re-enter `rrt_ray/explorer/__init__.py`), and counting them
  would report every `__init__` that imports its own submodules as a cycle. The top package
  `rrt_ray` contains every module, so it is never an ancestor edge.
A package is named by its dotted path (`rrt_ray.envs`) and stands for its `__init__.py`.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2] / "rrt_ray"
TOP = "rrt_ray"

# The documented one-way order (README, "Layout"): a module imports only from its own layer or from
# layers before it. The layers follow the imports, which differ from the data path in two places:
# config validates env ids through envs.registry, and explorers run the learner's Q network.
# The package's own `__init__`/`__main__` sit outside the layers.
LAYERS = [
    ["rrt_ray.errors", "rrt_ray.types"],
    ["rrt_ray.envs"],
    ["rrt_ray.config"],
    ["rrt_ray.tree", "rrt_ray.buffer", "rrt_ray.learner"],
    ["rrt_ray.explorer"],
    ["rrt_ray.evaluation"],
    ["rrt_ray.runs", "rrt_ray.distributed"],
    ["rrt_ray.arms"],
    ["rrt_ray.tune"],
    ["rrt_ray.report"],
    ["rrt_ray.cli"],
]


def discover(root: Path = ROOT, top: str = TOP) -> dict[str, tuple[Path, bool]]:
    """Dotted module name -> (file, is_package) for every .py file under root."""
    modules = {}
    for path in sorted(root.rglob("*.py")):
        parts = (top, *path.relative_to(root).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        name = ".".join(parts[:-1] if is_pkg else parts)
        modules[name] = (path, is_pkg)
    return modules


def imported_names(source: str, module: str, is_pkg: bool) -> list[tuple[str, list[str]]]:
    """(absolute module, names imported from it) for every import statement in source."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(alias.name, []) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: the importer's package, then one package up per extra dot
                package = module.split(".") if is_pkg else module.split(".")[:-1]
                base = package[: len(package) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            out.append((target, [alias.name for alias in node.names]))
    return out


def _ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def build_graph(modules: dict[str, tuple[Path, bool]]) -> dict[str, set[str]]:
    """Importer -> the rrt_ray modules (and packages) it imports, following the rules above."""
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for module, (path, is_pkg) in modules.items():
        own = set(_ancestors(module)) | ({module} if is_pkg else set())  # packages already being imported
        for target, names in imported_names(path.read_text(), module, is_pkg):
            if target != TOP and not target.startswith(TOP + "."):
                continue
            inside = [f"{target}.{n}" for n in names if f"{target}.{n}" in modules]
            hits = inside + ([target] if len(inside) < len(names) or not names else [])
            for hit in hits:
                while hit not in modules and "." in hit:  # not a file here: its nearest enclosing module
                    hit = hit.rsplit(".", 1)[0]
                graph[module] |= {p for p in _ancestors(hit) if p in modules and p not in own}
                if hit != module and hit in modules:
                    graph[module].add(hit)  # the target itself, even a package the importer is inside
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle as [a, b, ..., a], or None. Iterative DFS with white/grey/black colouring."""
    colour = {n: 0 for n in graph}  # 0 unseen, 1 on the current path, 2 done
    for start in sorted(graph):
        if colour[start]:
            continue
        path, stack = [start], [iter(sorted(graph[start]))]
        colour[start] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                colour[path.pop()] = 2
                stack.pop()
            elif colour.get(nxt, 0) == 1:
                return path[path.index(nxt):] + [nxt]
            elif colour.get(nxt, 0) == 0:
                colour[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph.get(nxt, ()))))
    return None


def layer_of(module: str) -> int | None:
    for i, layer in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in layer):
            return i
    return None


# -- the tests ---------------------------------------------------------------------------------------
def test_no_import_cycle_in_rrt_ray():
    graph = build_graph(discover())
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_imports_follow_the_documented_layer_order():
    modules = discover()
    graph = build_graph(modules)
    unplaced = [m for m in modules if m not in (TOP, f"{TOP}.__main__") and layer_of(m) is None]
    assert not unplaced, f"modules in no layer of LAYERS (add them, and to the README's Layout): {unplaced}"
    upward = [f"{m} -> {d}" for m, deps in graph.items() for d in deps
              if layer_of(m) is not None and layer_of(d) is not None and layer_of(d) > layer_of(m)]
    assert not upward, "imports against the one-way order: " + "; ".join(sorted(upward))


def test_graph_sees_lazy_relative_and_from_package_imports(tmp_path):
    pkg = tmp_path / "rrt_ray"
    (pkg / "a").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a" / "__init__.py").write_text("from rrt_ray.a.x import f\n")
    (pkg / "a" / "x.py").write_text("def f():\n    from . import y\n    return y\n")  # lazy, relative
    (pkg / "a" / "y.py").write_text("from rrt_ray.a import x\n")  # from-package of a module
    (pkg / "b.py").write_text("import rrt_ray.a.y\n")  # runs rrt_ray/a/__init__.py first
    (pkg / "c.py").write_text("from rrt_ray.a import f\nfrom rrt_ray import b\n")  # attribute of a package
    graph = build_graph(discover(pkg))
    assert graph["rrt_ray.a"] == {"rrt_ray.a.x"}
    assert graph["rrt_ray.a.x"] == {"rrt_ray.a.y"}
    assert graph["rrt_ray.a.y"] == {"rrt_ray.a.x"}
    assert graph["rrt_ray.b"] == {"rrt_ray.a", "rrt_ray.a.y"}
    assert graph["rrt_ray.c"] == {"rrt_ray.a", "rrt_ray.b"}
    assert find_cycle(graph) == ["rrt_ray.a.x", "rrt_ray.a.y", "rrt_ray.a.x"]


@pytest.mark.parametrize("graph, expected", [
    ({"a": {"b"}, "b": {"c"}, "c": set()}, None),
    ({"a": {"b", "c"}, "b": {"c"}, "c": set()}, None),  # a diamond is not a cycle
    ({"a": {"a"}}, ["a", "a"]),
    ({"a": {"b"}, "b": {"c"}, "c": {"a"}}, ["a", "b", "c", "a"]),
    ({"x": {"a"}, "a": {"b"}, "b": {"a"}}, ["a", "b", "a"]),
])
def test_cycle_finder(graph, expected):
    assert find_cycle(graph) == expected


def test_a_process_that_only_acts_never_imports_torch():
    """An explorer actor's process (the pool's module, a collector of each kind growing a few steps) and the
    evaluator never import torch: ~2 s of CPU saved in every actor a run starts."""
    code = (
        "import sys\n"
        "import numpy as np\n"
        "import rrt_ray.distributed.ray_pool, rrt_ray.evaluation.policy, rrt_ray.evaluation.evaluate\n"
        "from rrt_ray.config import build_config\n"
        "from rrt_ray.distributed.collect import worker_factory\n"
        "rng = np.random.default_rng(0)\n"
        "w = {'net.0.weight': rng.normal(size=(8, 4)), 'net.0.bias': np.zeros(8),\n"
        "     'net.2.weight': rng.normal(size=(2, 8)), 'net.2.bias': np.zeros(2)}\n"
        "cfg = build_config({})  # the paper's forest: Q-guided (cosine of softmax Q)\n"
        "for kind in ('rrt', 'random', 'epsilon_greedy'):\n"
        "    worker = worker_factory(kind, cfg, np.random.SeedSequence(0), weights=w)()\n"
        "    assert len(worker.grow(30)) == 30, kind\n"
        "    worker.stats()\n"
        "assert 'torch' not in sys.modules, 'torch imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[2])
