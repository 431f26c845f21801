"""The kernels' argument convention, checked on their source (as mujoco_warp's kernel analyzer does): every
@wp.kernel argument sits under a section comment (``# Model:``, ``# Planner:``, ``# Data in:``, ``# Data in/out:``,
``# Data out:``, ``# Model out:``, optionally with a parenthesis), and the arrays a kernel writes, directly or through
a wp.func of the kernel files, are exactly those under a writing section (Data out, Data in/out, Model out)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

KERNELS = Path(__file__).resolve().parents[2] / "kernels"
WRITE_SECTIONS = ("Data out", "Data in/out", "Model out")  # Model out: a per-world model field the kernel sets
WRITE_CALLS = {"atomic_add", "atomic_sub", "atomic_min", "atomic_max", "atomic_cas", "atomic_exch", "tile_store"}


def _decorated(fn: ast.FunctionDef, name: str) -> bool:
    for d in fn.decorator_list:
        d = d.func if isinstance(d, ast.Call) else d
        if (isinstance(d, ast.Attribute) and d.attr == name) or (isinstance(d, ast.Name) and d.id == name):
            return True
    return False


def _written(fn: ast.FunctionDef, funcs: dict[str, set[int]]) -> set[str]:
    """The parameters of ``fn`` it writes: subscript/attribute assignments, atomics and tile stores, and the
    arguments it passes where a wp.func of ``funcs`` writes its parameter."""
    params = [a.arg for a in fn.args.args]
    out = set()
    for node in ast.walk(fn):
        targets = []
        if isinstance(node, ast.Assign):
            targets = node.targets
        elif isinstance(node, (ast.AugAssign, ast.AnnAssign)):
            targets = [node.target]
        for t in targets:
            for el in t.elts if isinstance(t, ast.Tuple) else [t]:
                base = el
                while isinstance(base, (ast.Subscript, ast.Attribute)):
                    base = base.value
                if base is not el and isinstance(base, ast.Name) and base.id in params:
                    out.add(base.id)
        if isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
            args = [a.id if isinstance(a, ast.Name) else None for a in node.args]
            if name in WRITE_CALLS and args and args[0] in params:
                out.add(args[0])
            out |= {args[i] for i in funcs.get(name, ()) if i < len(args) and args[i] in params}
    return out


def _sections(lines: list[str], fn: ast.FunctionDef) -> dict[str, str | None]:
    """Each argument's section: the last ``# Name:`` comment line above it in the signature."""
    at = {a.lineno: a.arg for a in fn.args.args}
    current, out = None, {}
    for n in range(fn.lineno, fn.body[0].lineno):
        m = re.match(r"\s*#\s*([A-Za-z /]+?)(\s*\(.*\))?:\s*$", lines[n - 1])
        current = m.group(1) if m else current
        if n in at:
            out[at[n]] = current
    return out


def check(sources: dict[str, str]) -> tuple[int, list[str]]:
    """(kernels seen, problems) over ``sources`` {name: Python source}."""
    trees = {name: ast.parse(src) for name, src in sources.items()}
    defs = [n for t in trees.values() for n in ast.walk(t) if isinstance(n, ast.FunctionDef)]
    funcs: dict[str, set[int]] = {}
    for _ in range(8):  # to a fixed point over wp.funcs calling wp.funcs
        for f in (f for f in defs if _decorated(f, "func")):
            params = [a.arg for a in f.args.args]
            funcs[f.name] = funcs.get(f.name, set()) | {params.index(p) for p in _written(f, funcs)}
    count, problems = 0, []
    for name, tree in trees.items():
        lines = sources[name].splitlines()
        for fn in (n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and _decorated(n, "kernel")):
            count += 1
            sections, written = _sections(lines, fn), _written(fn, funcs)
            for a in (a.arg for a in fn.args.args):
                section = sections.get(a)
                where = f"{name}:{fn.lineno} {fn.name}: {a}"
                if section is None:
                    problems.append(f"{where} under no section")
                elif a in written and section not in WRITE_SECTIONS:
                    problems.append(f"{where} written but under '{section}'")
                elif a not in written and section in WRITE_SECTIONS:
                    problems.append(f"{where} under '{section}' but never written")
    return count, problems


def test_every_kernel_argument_sits_in_its_section():
    sources = {str(p.relative_to(KERNELS)): p.read_text() for p in sorted(KERNELS.rglob("*.py"))}
    count, problems = check(sources)
    assert count >= 49, count  # every kernel file is read (nested kernel factories included)
    assert not problems, "\n".join(problems)


def test_the_check_finds_misplaced_arguments():
    src = """
import warp as wp

@wp.func
def store(a: wp.array(dtype=float), i: int, v: float):
    a[i] = v

@wp.kernel
def bad(
    n: int,
    # Model:
    scale: float,
    # Data in:
    x: wp.array(dtype=float),
    y: wp.array(dtype=float),
    # Data out (the results):
    z: wp.array(dtype=float),
    unused: wp.array(dtype=float),
):
    i = wp.tid()
    store(y, i, scale * x[i])
    wp.atomic_add(z, 0, x[i])
"""
    count, problems = check({"bad.py": src})
    assert count == 1
    assert sorted(p.split(": ", 1)[1] for p in problems) == [
        "n under no section",
        "unused under 'Data out' but never written",
        "y written but under 'Data in'",
    ]
