"""Promises about the shape of the code base: import boundaries and margins kept in one relation."""

import subprocess
import sys


def test_qpmpc_is_embeddable():
    """Importing the whole qpmpc library pulls in neither safety, sim, MuJoCo nor FCL."""
    code = ("import sys, qpmpc, qpmpc.mpc, qpmpc.flyby, qpmpc.health, qpmpc.path, qpmpc.solvers, qpmpc.reference; "
            "bad = sorted({m.split('.')[0] for m in sys.modules} & {'safety', 'sim', 'mujoco', 'fcl'}); "
            "print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"qpmpc imports {out.stdout.strip()}"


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
