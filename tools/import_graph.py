"""The import graph of the liqdem package, read from the sources with ``ast`` (nothing is imported).

Every ``import`` and ``from ... import`` counts, at module level or inside a function (the lazy
imports that keep ``liqdem --help`` free of numba are imports all the same). An edge A -> B says
that module A imports module B (``from .x import name`` imports ``x``; ``from . import x``
imports the submodule ``x``). Printed:

- the graph between the package's folders and top-level modules (``cli``, ``effects``,
  ``campaign``, ``calibration``, ``analysis``, ``protocols``, ``dem``, ``api``, ``config`` ...),
  each with the ones it imports;
- with ``--modules``, the same between every module;
- the circles between modules (a module that imports, directly or through others, a module that
  imports it back), and between folders;
- the private names (``_x``) that a module imports from another module, or reads as an attribute
  of one (``module._x``), and the private modules (``pkg._x``) imported from outside their package,
  but for the few in :data:`ALLOWED` (printed with the reason).

Exit status: 0 without circles (between modules or between folders) and without private names
crossing a module boundary, 1 otherwise.

    python tools/import_graph.py [--modules] [SRC_DIR]
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

PACKAGE = "liqdem"

# private names taken across a module boundary on purpose: (importer, what) -> why
ALLOWED = {
    ("liqdem.api", "liqdem.dem._jit"): "the DEM core's sources key the specimen cache (api.SPECIMEN_CODE): dem/ is "
                                       "left as it is, and api needs its sources_digest",
}


def modules(src: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` of the package (a package is its ``__init__``)."""
    out = {}
    for path in sorted((src / PACKAGE).rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _is_package(name: str, mods: dict[str, Path]) -> bool:
    return mods[name].name == "__init__.py"


def _resolve(module: str, mods: dict[str, Path], node: ast.ImportFrom) -> str:
    """The absolute name of ``from <node.module> import ...`` written in ``module``."""
    if not node.level:
        return node.module or ""
    base = module.split(".")
    if not _is_package(module, mods):
        base = base[:-1]  # a module's relative imports start from its package
    if node.level > 1:
        base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _target(name: str, mods: dict[str, Path]) -> str | None:
    """The package module that ``import name`` loads (the longest known prefix), or None."""
    parts = name.split(".")
    while parts:
        if ".".join(parts) in mods:
            return ".".join(parts)
        parts.pop()
    return None


def _private_module(target: str, module: str) -> bool:
    """Whether ``target`` is a private module (a part ``_x``) outside the package ``module`` is in."""
    parts = target.split(".")
    for k, part in enumerate(parts):
        if part.startswith("_") and not part.startswith("__"):
            owner = ".".join(parts[:k])  # the package the private part belongs to
            return not (module == owner or module.startswith(owner + "."))
    return False


def imports(module: str, mods: dict[str, Path]) -> tuple[set[str], list[tuple[str, str, str]]]:
    """(the package modules ``module`` imports, the private names it takes from other modules as
    (where, target, text))."""
    tree = ast.parse(mods[module].read_text(), filename=str(mods[module]))
    edges: set[str] = set()
    private: list[tuple[str, str, str]] = []
    aliases: dict[str, str] = {}  # a local name bound to a package module
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                t = _target(a.name, mods)
                if t:
                    edges.add(t)
                    if _private_module(t, module):
                        private.append((f"{module}:{node.lineno}", t, f"import {t}"))
                    aliases[a.asname or a.name.split(".")[0]] = t if a.asname else _target(a.name.split(".")[0], mods)
        elif isinstance(node, ast.ImportFrom):
            src = _resolve(module, mods, node)
            if not src.split(".")[0] == PACKAGE:
                continue
            for a in node.names:
                sub = f"{src}.{a.name}"
                if sub in mods:  # from package import submodule
                    edges.add(sub)
                    aliases[a.asname or a.name] = sub
                    if _private_module(sub, module):
                        private.append((f"{module}:{node.lineno}", sub, f"from {src} import {a.name}"))
                    continue
                t = _target(src, mods)
                if t:
                    edges.add(t)
                    if _private_module(t, module):
                        private.append((f"{module}:{node.lineno}", t, f"from {t} import {a.name}"))
                    elif a.name.startswith("_") and not a.name.startswith("__") and t != module:
                        private.append((f"{module}:{node.lineno}", f"{t}.{a.name}", f"from {t} import {a.name}"))
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases
                and node.attr.startswith("_") and not node.attr.startswith("__")
                and aliases[node.value.id] not in (None, module)):
            what = f"{aliases[node.value.id]}.{node.attr}"
            private.append((f"{module}:{node.lineno}", what, what))
    edges.discard(module)
    return edges, private


def folder(module: str) -> str:
    """The folder (or top-level module) a module belongs to: ``liqdem.cli.run`` -> ``cli``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "(package)"


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("src", nargs="?", default=str(Path(__file__).resolve().parents[1] / "src"),
                    help="the folder that holds the package [src next to this script's folder]")
    ap.add_argument("--modules", action="store_true", help="also print the graph between every module")
    args = ap.parse_args(argv)
    mods = modules(Path(args.src))
    graph, private = {}, []
    for m in mods:
        graph[m], p = imports(m, mods)
        private += p
    folders: dict[str, set[str]] = {}
    for m, targets in graph.items():
        f = folder(m)
        folders.setdefault(f, set())
        folders[f] |= {folder(t) for t in targets if folder(t) != f and t != PACKAGE}

    print(f"import graph of {PACKAGE} (folders and top-level modules; lazy imports included)")
    width = max(map(len, folders))
    for f in sorted(folders):
        print(f"  {f:<{width}} -> {', '.join(sorted(folders[f])) or '-'}")
    if args.modules:
        print(f"\nbetween modules ({len(mods)})")
        for m in sorted(graph):
            print(f"  {m} -> {', '.join(sorted(graph[m])) or '-'}")
    mod_circles = circles(graph)
    folder_circles = circles(folders)
    print()
    for name, found in (("modules", mod_circles), ("folders", folder_circles)):
        if found:
            print(f"circles between {name}: {len(found)}")
            for c in found:
                print("  " + " <-> ".join(c))
        else:
            print(f"circles between {name}: none")
    allowed = [(w, t, x) for w, t, x in private if (w.split(":")[0], t) in ALLOWED]
    private = [p for p in private if p not in allowed]
    if private:
        print(f"private names imported across modules: {len(private)}")
        for where, _, text in private:
            print(f"  {where}: {text}")
    else:
        print("private names imported across modules: none")
    for where, target, text in allowed:
        print(f"  allowed: {where}: {text} ({ALLOWED[(where.split(':')[0], target)]})")
    return 1 if (mod_circles or folder_circles or private) else 0


if __name__ == "__main__":
    sys.exit(main())
