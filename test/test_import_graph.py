"""The package's import graph has no circles (issue 17: ``models.py`` ↔ ``puma/dynamics.py``
was one; ``closed_loop`` ↔ ``analysis``, through a lazy import, another), and the offline
core imports neither the online controller nor the ROS side.

Drawn from the source, as a newcomer would draw it: every ``import`` and ``from … import`` of
each module of ``cell_tables``, ``cell_controller`` and ``sim_plant``, lazy ones inside
functions included (a lazy import hides a
circle from the interpreter, not from a reader). A module importing its own parent package
is not an edge (Python runs the parent first in any case).
"""

import ast

from conftest import REPO

PACKAGES = ("cell_tables", "cell_controller", "sim_plant")


def _modules():
    modules = {}
    for path in (p for package in PACKAGES for p in (REPO / package).rglob("*.py")):
        parts = path.relative_to(REPO).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        modules[name] = path
    return modules


def _imported(module, path, node, modules):
    """The modules of the package that ``node`` (an import statement of ``module``) names."""
    if isinstance(node, ast.Import):
        names = [alias.name for alias in node.names]
    else:
        base = module.split(".")
        if node.level:
            keep = len(base) - node.level + (path.name == "__init__.py")
            base = base[:keep]
            prefix = ".".join(base + ([node.module] if node.module else []))
        else:
            prefix = node.module
        names = [prefix] + [f"{prefix}.{alias.name}" for alias in node.names]
    found = set()
    for name in names:
        while name not in modules and "." in name:
            name = name.rsplit(".", 1)[0]
        if name in modules and name != module and not module.startswith(name + "."):
            found.add(name)
    return found


def import_graph():
    """module → the package's modules it imports."""
    modules = _modules()
    graph = {}
    for module, path in modules.items():
        graph[module] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                graph[module] |= _imported(module, path, node, modules)
    return graph


def circles(graph):
    """The strongly connected components of more than one module (Tarjan, iteratively)."""
    index, low, on_stack, stack, found = {}, {}, set(), [], []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, edges = work[-1]
            for nxt in edges:
                if nxt not in index:
                    index[nxt] = low[nxt] = len(index)
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph[nxt]))))
                    break
                if nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        found.append(sorted(component))
    return found


def test_the_circle_finder_finds_a_circle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert circles(graph) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []


def test_the_package_has_no_import_circles():
    graph = import_graph()
    assert "cell_tables.serial_arm" in graph["cell_tables.models"]     # the graph is read
    assert "cell_controller.offline.closed_loop" in graph["cell_controller.offline.analysis"]
    assert circles(graph) == []


def test_the_offline_core_imports_no_controller_and_no_node():
    graph = import_graph()
    outward = {module: sorted(m for m in imported if not m.startswith("cell_tables"))
               for module, imported in graph.items() if module.startswith("cell_tables")}
    assert {m: out for m, out in outward.items() if out} == {}
