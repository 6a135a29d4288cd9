"""The import graph of the library, the service and the SDK: no cycles, layers respected.

The graph is read from the source (every ``import`` statement, lazy ones inside functions
included), not from what happens to be imported at run time, so a cycle that only a rare
code path would close still fails here. docs/architecture.md states the layers.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"mdssb": ROOT / "mdssb", "service": ROOT / "service",
            "mdssb_client": ROOT / "clients" / "python" / "mdssb_client"}

#: What each part of the service may import of the service (besides itself). The
#: composition root (service.app, service.cli) may import everything.
ALLOWED = {
    "service.clock": set(),
    "service.settings": set(),
    "service.memory": set(),
    "service.finite": set(),
    "service.store": {"service.clock"},
    "service.ingest": set(),
    "service.jobs": {"service.store", "service.clock", "service.settings"},
    "service.live": {"service.store", "service.ingest", "service.clock", "service.settings",
                     "service.finite"},
    "service.api": {"service.store", "service.ingest", "service.jobs", "service.live",
                    "service.clock", "service.settings", "service.finite"},
    "service.tools": {"service.ingest", "service.live"},
    # The page and its files: the API's data reaches it over HTTP only.
    "service.web": {"service.settings"},
}
#: Third-party packages a part must not use: upload rules hold no web or database code.
FORBIDDEN = {"service.ingest": {"fastapi", "starlette", "sqlalchemy", "zenoh"},
             "service.store": {"fastapi", "starlette", "zenoh"},
             "service.jobs": {"fastapi", "starlette", "zenoh"},
             "service.live": {"fastapi", "starlette"}}


def _modules() -> dict[str, Path]:
    out = {}
    for name, folder in PACKAGES.items():
        for path in folder.rglob("*.py"):
            parts = [name, *path.relative_to(folder).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(module: str, path: Path) -> set[str]:
    """Every module ``module`` imports (absolute names; ``from x import y`` gives x.y when
    y is a module, else x)."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module
            for alias in node.names:
                candidate = f"{source}.{alias.name}"
                found.add(candidate if candidate in MODULES else source)
    return found


GRAPH = {module: _imports(module, path) for module, path in MODULES.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), or a self-import."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1 or v in graph.get(v, ()):
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _part(module: str) -> str:
    """The package a module belongs to: the library, the SDK, or a layer of the service
    (``service.<first part>``)."""
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "service" else parts[0]


def test_the_graph_is_read_from_every_module():
    assert {"mdssb", "service.app", "service.api.deps", "mdssb_client.live"} <= set(GRAPH)
    assert "service.store.queries" in GRAPH["service.api.routers.jobs"]
    # Lazy imports count: the cli imports its tools inside functions.
    assert any(m.startswith("service.jobs") for m in GRAPH["service.cli"])


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


@pytest.mark.parametrize("package", sorted(PACKAGES))
def test_no_import_cycle(package):
    graph = {m: {i for i in imports if i.split(".")[0] == package}
             for m, imports in GRAPH.items() if m.split(".")[0] == package}
    assert _cycles(graph) == []


def test_the_service_layers_import_only_downwards():
    wrong = []
    for module, imports in GRAPH.items():
        part = _part(module)
        if part not in ALLOWED:
            continue
        for imported in imports:
            top = imported.split(".")[0]
            if top == "service" and _part(imported) != part \
                    and _part(imported) not in ALLOWED[part]:
                wrong.append(f"{module} imports {imported}")
            if top in FORBIDDEN.get(part, ()):
                wrong.append(f"{module} imports {imported}")
    assert wrong == []


def test_the_library_and_the_sdk_stand_alone():
    wrong = [f"{m} imports {i}" for m, imports in GRAPH.items() for i in imports
             if (m.startswith("mdssb.") or m == "mdssb") and i.split(".")[0] in
             ("service", "mdssb_client")
             or m.startswith("mdssb_client") and i.split(".")[0] == "service"]
    assert wrong == []


def test_no_package_imports_another_packages_private_module_or_name():
    wrong = []
    for module, path in MODULES.items():
        package = _part(module)
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.ImportFrom) or node.level:
                continue
            source = node.module or ""
            names = [source, *(f"{source}.{a.name}" for a in node.names)]
            for name in names:
                if name.split(".")[0] not in PACKAGES or _part(name) == package:
                    continue
                if any(part.startswith("_") and not part.startswith("__")
                       for part in name.split(".")):
                    wrong.append(f"{module} imports {name}")
    assert wrong == []
