"""The one boundary: the receiver (positioning/) never imports the simulator."""

from __future__ import annotations

import pkgutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_positioning_never_imports_drive_sim():
    modules = sorted(m.name for m in pkgutil.iter_modules([str(ROOT / "positioning")]))
    assert {"camera", "detect", "dlt", "rig", "tracking", "receiver", "obsfile"} <= set(modules)
    code = (
        "import importlib, sys\n"
        f"for m in {modules!r}: importlib.import_module('positioning.' + m)\n"
        "bad = sorted(k for k in sys.modules if k == 'drive_sim' or k.startswith('drive_sim.'))\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "", f"positioning imported {out.stdout.strip()}"


def import_graph(root: Path, packages: tuple[str, ...]) -> dict[str, set[str]]:
    """Module -> project modules it imports (anywhere in its source, function bodies
    included), from the AST; an import of a package's ``__init__`` by its own submodule
    is not an edge (every submodule import runs it)."""
    import ast

    mods = {}
    for pkg in packages:
        for path in (root / pkg).rglob("*.py"):
            name = ".".join(path.relative_to(root).with_suffix("").parts)
            mods[name.removesuffix(".__init__")] = path
    edges = {m: set() for m in mods}
    for m, path in mods.items():
        package = m if path.name == "__init__.py" else m.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(parts + ([base] if base else []))
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            for name in names:
                while name and name not in mods:
                    name = name.rpartition(".")[0]
                if name and name != m and not (mods[name].name == "__init__.py" and m.startswith(name + ".")):
                    edges[m].add(name)
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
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

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    edges = import_graph(ROOT, ("positioning", "drive_sim"))
    assert {"positioning.rig", "positioning.solvers", "drive_sim.cli", "drive_sim.run.loop"} <= set(edges)
    assert "drive_sim.world.road" in edges["drive_sim.run.loop"]  # the graph sees real edges
    assert cycles(edges) == [], f"import cycles: {cycles(edges)}"
    # the boundary, statically too (function-level imports included)
    crossing = sorted(m for m, e in edges.items() if m.startswith("positioning") and any(x.startswith("drive_sim") for x in e))
    assert crossing == []


def test_cycle_detector_finds_a_planted_cycle(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg import b\n")
    (pkg / "b.py").write_text("def f():\n    from pkg.c import g\n")  # a function-level import counts
    (pkg / "c.py").write_text("import pkg.a\n")
    (pkg / "d.py").write_text("from . import a\n")
    edges = import_graph(tmp_path, ("pkg",))
    assert cycles(edges) == [["pkg.a", "pkg.b", "pkg.c"]]
    assert edges["pkg.d"] == {"pkg.a"}


def test_the_drive_loop_hands_frames_to_the_receiver():
    """One frame pipeline, owned by the receiver: the drive loop renders, calls
    ``Receiver.step`` and scores; it imports no detector, demodulator or identifier."""
    edges = import_graph(ROOT, ("positioning", "drive_sim"))
    assert "positioning.receiver" in edges["drive_sim.run.loop"]
    stages = {"positioning.detect", "positioning.vlc.stripes", "positioning.vlc.frames", "positioning.vlc.identify",
              "positioning.solvers", "positioning.tracking"}
    assert edges["drive_sim.run.loop"] & stages == set()
