"""The package's shape: the generic engine never names or imports a robot, ``import wpcanode`` is
light (no robot, no mujoco_warp), the public surface resolves, and the tree passes the lint."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
# The generic engine: everything but the robots' own packages (and the robots' index, which lists them).
GENERIC = [
    p
    for p in [*(ROOT / "wpcanode").rglob("*.py"), *(ROOT / "kernels").glob("*.py")]
    if "robots" not in p.relative_to(ROOT).parts or p == ROOT / "wpcanode" / "robots" / "__init__.py"
]


def robot_names() -> list[str]:
    from wpcanode.robot import robot_names

    return robot_names()


def test_generic_modules_import_no_robot():
    """No import of wpcanode.robots.<name> or kernels/<name>, no string naming a robot, in the generic engine
    (checked on the syntax tree; wpcanode/robots/__init__.py is the registry and names them by design)."""
    names = set(robot_names())
    bad = []
    for path in GENERIC:
        if path.name == "__init__.py" and path.parent.name == "robots":
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                parts = node.module.split(".")
                if (set(parts) & names) or any(
                    a.name in names for a in node.names
                ):  # the registry (wpcanode.robots) itself is fine
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno} imports {node.module}")
            elif isinstance(node, ast.Import):
                bad += [
                    f"{path.relative_to(ROOT)}:{node.lineno} imports {a.name}"
                    for a in node.names
                    if set(a.name.split(".")) & names
                ]
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value in names:
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno} names the robot {node.value!r}")
    assert len(GENERIC) > 20 and not bad, "\n".join(bad)


def test_generic_modules_load_no_robot_at_import():
    code = (
        "import sys, importlib\n"
        "mods = ['wpcanode', 'wpcanode.robot', 'wpcanode.evaluate', 'wpcanode.bench', 'wpcanode.render', "
        "'wpcanode.cli',\n"
        "        'wpcanode.learning', 'wpcanode.planning', 'wpcanode.core.config']\n"
        "for m in mods: importlib.import_module(m)\n"
        "print(sorted(m for m in sys.modules if m.startswith('wpcanode.robots.') or m.startswith('mujoco_warp')))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "[]", r.stdout


def test_import_wpcanode_is_light():
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys, wpcanode; print(sorted(m for m in ('warp', 'torch', 'mujoco_warp', 'newton') "
            "if m in sys.modules))",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


@pytest.mark.parametrize(
    "module",
    [
        "wpcanode",
        "wpcanode.robot",
        "wpcanode.learning",
        "wpcanode.planning",
        "wpcanode.evaluate",
        "wpcanode.render",
        "wpcanode.bench",
        "wpcanode.viewer",
        "wpcanode.planning.mppi",
        "wpcanode.planning.warp_dynamics",
        "wpcanode.robots.quadrotor",
    ],
)
def test_public_surface_resolves(module):
    import importlib

    m = importlib.import_module(module)
    assert m.__all__ and all(hasattr(m, name) for name in m.__all__), module


def test_lint():
    ruff = Path(sys.executable).with_name("ruff")
    if not ruff.exists():
        pytest.skip("ruff is not installed (pip install -e '.[test]')")
    r = subprocess.run([str(ruff), "check", str(ROOT)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-3000:]


def test_no_false_driver_alarm_on_a_cpu_machine():
    """Warp's native library prints 'Could not find or load the NVIDIA CUDA driver' on every start of
    a machine without one; the CLI (core.warp_init) starts Warp without that line and keeps the rest."""
    notice = "Could not find or load the NVIDIA CUDA driver"
    plain = subprocess.run(
        [sys.executable, "-c", "import warp; warp.config.log_level = warp.LOG_WARNING; warp.init()"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    ours = subprocess.run(
        [
            sys.executable,
            "-m",
            "wpcanode.cli",
            "eval",
            "--robot",
            "sphero",
            "--task",
            "goal",
            "--set",
            "task.duration=0.2",
            "--set",
            "task.starts_per_seed=1",
            "--set",
            "mppi.num_samples=8",
            "--device",
            "cpu",
            "--json",
            "/dev/null",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert ours.returncode == 0, ours.stderr[-2000:]
    assert notice not in ours.stderr and notice not in ours.stdout
    if notice not in plain.stderr + plain.stdout:
        pytest.skip("this machine has an NVIDIA driver: Warp prints no notice to drop")


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT)
    parts = list(rel.with_suffix("").parts)
    if parts[0] == "kernels":
        parts = ["wpcanode", *parts]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def import_graph() -> dict[str, set[str]]:
    """Module -> the package's own modules it imports, at module level and inside functions alike.
    ``from P import m`` of a submodule m is an edge to P.m alone (P is already imported by then)."""
    files = [*(ROOT / "wpcanode").rglob("*.py"), *(ROOT / "kernels").rglob("*.py")]
    names = {module_name(p): p for p in files}
    graph = {}
    for name, path in names.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        edges = set()
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                subs = [f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in names]
                targets = subs if len(subs) == len(node.names) else [mod, *subs]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            edges |= {t for t in targets if t in names and t != name}
        graph[name] = edges
    return graph


def test_no_import_cycles():
    """The graph of every import between the package's own modules, the ones inside functions
    included (a lazy import may not hide a loop), has no cycle."""
    graph = import_graph()
    seen, stack, cycle = set(), [], []

    def visit(n):
        if n in stack:
            cycle.extend(stack[stack.index(n) :] + [n])
            return True
        if n in seen:
            return False
        seen.add(n)
        stack.append(n)
        found = any(visit(m) for m in sorted(graph[n]))
        stack.pop()
        return found

    assert len(graph) > 40 and not any(visit(n) for n in sorted(graph)), " -> ".join(cycle)


FACETS = {"demo", "experiment", "render", "cli"}  # a robot's top-floor modules (its demo, table, pictures, commands)
TOP_FLOOR = {"wpcanode.cli", "wpcanode.evaluate", "wpcanode.render", "wpcanode.experiment", "wpcanode.bench",
             "wpcanode.viewer"}  # fmt: skip


def test_the_physics_sits_below_evaluate_and_the_cli():
    """A robot's core modules (world, scene, tasks, oracle, controllers, ...) import nothing of the top
    floor; only the command line itself imports wpcanode.cli."""
    graph = import_graph()
    core = [n for n in graph if n.startswith("wpcanode.robots.") and n.rsplit(".", 1)[-1] not in FACETS]
    assert len(core) > 20
    wrong = {n: sorted(graph[n] & TOP_FLOOR) for n in core if graph[n] & TOP_FLOOR}
    assert not wrong, wrong
    users = sorted(n for n, edges in graph.items() if "wpcanode.cli" in edges)
    assert users in ([], ["wpcanode.__main__"]), users
