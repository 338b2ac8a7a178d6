"""Ownership points down: no import circle inside the core (ros_pkgs/redlink), counting
every import, also those inside functions (a registry lives beside its base class and the
implementations register into it; a base class never imports its subclasses)."""

from __future__ import annotations

import ast
from pathlib import Path

import redlink

ROOT = Path(redlink.__file__).resolve().parent


def _modules():
    mods = {}
    for path in ROOT.rglob("*.py"):
        parts = ["redlink", *path.relative_to(ROOT).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    return mods


def _graph(mods):
    def owner(name):
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph = {m: set() for m in mods}
    for m, path in mods.items():
        package = m if path.name == "__init__.py" else m.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[:len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([node.module] if node.module else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            for t in targets:
                o = owner(t) if t.startswith("redlink") else None
                if o and o != m:
                    graph[m].add(o)
    return graph


def _cycle(graph):
    """One import circle as a list of modules, or None."""
    state = {}
    stack = []

    def visit(v):
        state[v] = 1
        stack.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                return stack[stack.index(w):] + [w]
            if w not in state:
                found = visit(w)
                if found:
                    return found
        state[v] = 2
        stack.pop()
        return None

    for v in sorted(graph):
        if v not in state:
            found = visit(v)
            if found:
                return found
    return None


def test_the_core_has_no_import_circle():
    mods = _modules()
    assert "redlink.redundancy.base" in mods and "redlink.dynamics.backends" in mods
    cycle = _cycle(_graph(mods))
    assert cycle is None, " -> ".join(cycle)


def test_the_checker_finds_a_circle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None
