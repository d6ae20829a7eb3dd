"""Promises about the shape of the code base: import boundaries and margins kept in one relation."""

import subprocess
import sys


import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: what the core install has (pyproject's dependencies) besides the standard library
CORE = {"numpy", "scipy", "osqp"}
#: never loaded by the library: the other packages and everything only the extras install
NOT_IN_QPMPC = {"safety", "sim", "mujoco", "fcl", "yaml", "pydantic", "matplotlib", "qpsolvers", "clarabel",
                "pyarrow", "dask", "plotly", "trimesh", "coacd", "jsonschema"}


def _loaded_after(code: str) -> set[str]:
    probe = code + "; import sys; print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_qpmpc_is_embeddable():
    """Importing every qpmpc module, and flying one controller step, loads nothing outside the core
    install (no safety, sim, MuJoCo, FCL, PyYAML, pydantic, qpsolvers, ...)."""
    code = ("import importlib, pkgutil, qpmpc; [importlib.import_module(m.name) for m in pkgutil.walk_packages(qpmpc.__path__, 'qpmpc.')]; "
            "m = qpmpc.simple_mission(); c = qpmpc.LingerMPC(m, 10.0); c.step(qpmpc.initial_state(m), 0.0); "
            "qpmpc.FlybyMPC(m.with_mode('flyby'), 10.0)")
    bad = sorted(_loaded_after(code) & NOT_IN_QPMPC)
    assert bad == [], f"qpmpc loads {bad}"


def _imports(path: Path):
    """(module name, at module level?) of every absolute import in a file."""
    tree = ast.parse(path.read_text(), str(path))
    top = {id(n) for n in tree.body} | {id(c) for n in tree.body if isinstance(n, ast.If) for c in n.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name.split(".")[0], id(node) in top
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module.split(".")[0], id(node) in top


def test_qpmpc_imports_only_the_core_dependencies():
    """Statically: qpmpc/*.py import the standard library, numpy, scipy and osqp (and qpmpc); an
    optional solver (qpsolvers) only inside the function that uses it."""
    std = set(sys.stdlib_module_names) | {"__future__"}
    top_bad, inner_bad = [], []
    for f in sorted((ROOT / "qpmpc").rglob("*.py")):
        for mod, top in _imports(f):
            if mod in std or mod in CORE or mod == "qpmpc":
                continue
            if top or mod in NOT_IN_QPMPC - {"qpsolvers", "clarabel"}:
                (top_bad if top else inner_bad).append(f"{f.relative_to(ROOT)}: {mod}")
    assert top_bad == [], f"module-level imports outside the core install: {top_bad}"
    assert inner_bad == [], f"imports of other project packages or simulator dependencies: {inner_bad}"


def test_safety_does_not_reuse_the_mpc():
    """The monitor is independent of the MPC: no safety module loads the controller, its constraint
    code, its QP or OSQP, nor the simulator."""
    code = "import importlib, pkgutil, safety; [importlib.import_module(m.name) for m in pkgutil.walk_packages(safety.__path__, 'safety.')]"
    probe = code + "; import sys; print(' '.join(sorted(sys.modules)))"
    loaded = set(subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout.split())
    forbidden = {"qpmpc.mpc", "qpmpc.flyby", "qpmpc.geometry", "qpmpc.qp", "qpmpc.solvers", "qpmpc.path", "osqp", "sim", "mujoco"}
    assert sorted(loaded & forbidden) == []


def test_command_line_entry_loads_no_simulator_dependency():
    """sim.cli itself imports only the standard library, so a core install can say which extra it needs."""
    bad = sorted(_loaded_after("import sim.cli") & (NOT_IN_QPMPC | CORE | {"qpmpc"}) - {"sim"})
    assert bad == [], f"sim.cli loads {bad}"


def test_planner_margin_exceeds_monitor_trigger_margin():
    """A nominal plan keeps more distance than the monitor's plan-clearance trigger asks for."""
    from qpmpc.flyby import FlybySettings
    from qpmpc.mpc import MPCSettings
    from safety import margins

    assert MPCSettings().keepout_margin > margins.PLAN_CLEARANCE_M
    assert FlybySettings().keepout_margin > margins.PLAN_CLEARANCE_M


def test_mujoco_quaternion_order_is_converted_in_one_place():
    """Only sim/quat.py reorders quaternions for MuJoCo (no other module touches qpos[3:7] order)."""
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    offenders = []
    for f in list((root / "sim").glob("*.py")) + list((root / "safety").glob("*.py")) + list((root / "qpmpc").glob("*.py")):
        if f.name == "quat.py":
            continue
        text = f.read_text()
        if "[3, 0, 1, 2]" in text or "[1, 2, 3, 0]" in text:
            offenders.append(f.name)
    assert offenders == []
