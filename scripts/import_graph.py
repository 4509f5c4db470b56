"""The package's import graph in figures: rooms (packages), floors (the layers of tests/test_layers.py),
arrows (imports between rooms), arrows that go up the floors, and import cycles.

    PYTHONPATH=src python scripts/import_graph.py            # figures and the lists behind them
    PYTHONPATH=src python scripts/import_graph.py --brief    # figures only

Imports are read from the source with `ast` (nothing of the package runs), with the rules of
tests/test_layers.py: relative imports resolved, `from X import name` counts as X.name when that is a
module of the package. A room is a folder of the package (`vtdexmanip.sim.objects` is one) or a module
directly below `vtdexmanip`; a room stands on the highest floor of its modules. An arrow goes up when it
points from a room to one on a higher floor, or a module imports one whose layer it may not import.
Cycles are the strongly connected components (more than one node) of the module graph, counted once
with the imports at module level only and once with every import (function-level ones included), and
of the room graph.
"""

from __future__ import annotations

import argparse
import ast
import importlib.util
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent


def load_layers():
    spec = importlib.util.spec_from_file_location("_test_layers", HERE.parent / "tests" / "test_layers.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def floor_order(allowed: dict[str, set[str]]) -> list[str]:
    """The layers lowest first: a linear extension of `allowed`, ties in its own order."""
    order, left = [], list(allowed)
    while left:
        ready = next(layer for layer in left if allowed[layer] <= set(order))
        order.append(ready)
        left.remove(ready)
    return order


def top_level_imports(source: str) -> ast.Module:
    """The module with only its module-level statements (imports under `if` / `try` kept, function and
    class bodies dropped; a class body's own imports run at import time, so they stay)."""
    tree = ast.parse(source)

    def strip(body):
        kept = []
        for node in body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            if isinstance(node, ast.If) and _is_type_checking(node.test):
                continue
            if isinstance(node, ast.ClassDef):
                node.body = strip(node.body) or [ast.Pass()]
            for field in ("body", "orelse", "finalbody", "handlers"):
                if isinstance(node, (ast.If, ast.Try, ast.With, ast.For, ast.While)) and hasattr(node, field):
                    setattr(node, field, strip(getattr(node, field)))
            if isinstance(node, ast.ExceptHandler):
                node.body = strip(node.body)
            kept.append(node)
        return kept

    tree.body = strip(tree.body)
    return tree


def _is_type_checking(test) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or \
        (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def room_of(module: str, packages: set[str]) -> str:
    """The folder a module lives in (a package is its own folder), or the module itself directly below
    the top package."""
    if module in packages:
        return module
    parent = module.rpartition(".")[0]
    return module if parent == "vtdexmanip" else parent


def sccs(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one node (Tarjan, iterative)."""
    index, low, on_stack, stack, out = {}, {}, set(), [], []
    counter = [0]
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            advanced = False
            for child in children:
                if child not in graph:
                    continue
                if child not in index:
                    index[child] = low[child] = counter[0]
                    counter[0] += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                    advanced = True
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    comp.append(member)
                    if member == node:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return sorted(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--brief", action="store_true", help="figures only")
    args = parser.parse_args(argv)

    layers = load_layers()
    floors = floor_order(layers.ALLOWED)
    modules = list(layers.all_modules())
    names = {name for name, _, _ in modules}
    packages = {name for name, is_package, _ in modules if is_package}

    every, top = defaultdict(set), defaultdict(set)
    for name, is_package, source in modules:
        every[name] = {d for d in layers.imported_modules(source, name, is_package) if d in names and d != name}
        top[name] = {d for d in layers.imported_modules(ast.unparse(top_level_imports(source)), name, is_package)
                     if d in names and d != name}

    layer = {name: layers.layer_of(name) for name in names}
    rooms = defaultdict(list)
    for name in sorted(names):
        rooms[room_of(name, packages)].append(name)
    room_floor = {room: max(floors.index(layer[m]) for m in members) for room, members in rooms.items()}

    room_graph, inside, between = defaultdict(set), 0, 0
    for name, deps in every.items():
        for dep in deps:
            a, b = room_of(name, packages), room_of(dep, packages)
            if a == b:
                inside += 1
            else:
                between += 1
                room_graph[a].add(b)
    for room in rooms:
        room_graph.setdefault(room, set())
    arrows = sorted((a, b) for a, bs in room_graph.items() for b in bs)
    up_rooms = [(a, b) for a, b in arrows if room_floor[b] > room_floor[a]]
    up_modules = layers.layer_violations(modules)
    cycles_top, cycles_all, cycles_rooms = sccs(top), sccs(every), sccs(room_graph)

    print(f"modules {len(names)}, rooms {len(rooms)}, floors {len(floors)}")
    print(f"module import edges: {inside} inside a room, {between} between rooms")
    print(f"arrows (room -> room): {len(arrows)}, up: {len(up_rooms)} room arrows, {len(up_modules)} module imports")
    print(f"cycles: {len(cycles_top)} module-level, {len(cycles_all)} with function-level imports, "
          f"{len(cycles_rooms)} between rooms")
    if args.brief:
        return 0
    print("\nfloors (lowest first):")
    for i, floor in enumerate(floors):
        here = sorted(room for room, f in room_floor.items() if f == i)
        print(f"  {i} {floor:9s} {', '.join(r.removeprefix('vtdexmanip.') or r for r in here)}")
    print("\nrooms:")
    for room, members in sorted(rooms.items()):
        short = [m.rpartition(".")[2] if m != room else ("(package)" if m in packages else "(module)")
                 for m in members]
        print(f"  {room} [{floors[room_floor[room]]}]: {', '.join(short)}")
    print("\narrows up:")
    for a, b in up_rooms:
        print(f"  {a} [{floors[room_floor[a]]}] -> {b} [{floors[room_floor[b]]}]")
    for line in up_modules:
        print(f"  {line}")
    for title, found in (("module-level cycles", cycles_top), ("cycles with function-level imports", cycles_all),
                         ("room cycles", cycles_rooms)):
        print(f"\n{title}:")
        for comp in found:
            print(f"  {' <-> '.join(comp)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
