"""`qpmpc export-c`: OSQP's generated C code, built with the system compiler, solves the QPs recorded
from a Python flight to the Python solutions (<= 1e-6 relative), and the demo notices when they differ."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from sim.cli import main

REPO = Path(__file__).resolve().parents[1]
MISSION = REPO / "missions" / "gateway.yaml"
STEPS = 20


def _cc() -> str:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:  # the C export is a deliverable: no compiler is a broken test machine, not a skip
        pytest.fail("no system C compiler (cc or gcc) on PATH: the C export test needs one")
    return cc


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "c"
    assert main(["export-c", str(MISSION), "--out", str(out), "--steps", str(STEPS)]) == 0
    build = subprocess.run([str(out / "build.sh")], capture_output=True, text=True, timeout=300, env={"CC": _cc(), "PATH": "/usr/bin:/bin"})
    assert build.returncode == 0, build.stderr
    return out


def _run(out: Path, *args) -> subprocess.CompletedProcess:
    return subprocess.run([str(out / "qpmpc_qp_demo"), *args], capture_output=True, text=True, timeout=300, cwd=out)


def _last_diff(stdout: str) -> float:
    last = stdout.strip().splitlines()[-1]
    m = re.fullmatch(r"max_rel_diff=(\S+)", last)
    assert m, f"last line is {last!r}"
    return float(m.group(1))


def test_export_writes_code_data_demo_and_build_script(exported):
    for f in ("build.sh", "qpmpc_qp_demo.c", "qp_data.bin", "export.json", "osqp/workspace.c", "osqp/workspace.h",
              "osqp/inc/public/osqp.h", "osqp/osqp_configure.h"):
        assert (exported / f).is_file(), f
    assert "#define OSQP_EMBEDDED_MODE 2" in (exported / "osqp" / "osqp_configure.h").read_text()  # matrices as parameters
    info = json.loads((exported / "export.json").read_text())
    assert info["qps"] == STEPS and info["controller"] == "LingerMPC"
    # the Python replay on a solver set up as the controller's reproduces the controller's own answers
    assert info["python"]["flight_replay_vs_controller_rel_diff"] <= 1e-9
    # ...while the controller's eps = 1e-4 answers are visibly not the tight ones (the passes differ)
    assert info["python"]["controller_vs_tight_rel_diff"] > 1e-6


def test_c_solutions_agree_with_python(exported):
    r = _run(exported)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[0].startswith(f"qpmpc_qp_demo: {STEPS} QPs") and "pattern matches" in lines[0]
    assert any(line.startswith("pass 1, flight settings") for line in lines)
    assert _last_diff(r.stdout) <= 1e-6


def _record_layout(out: Path):
    raw = (out / "qp_data.bin").read_bytes()
    n, m, nnzP, nnzA, count = np.frombuffer(raw, "<i4", 5, 8)
    head = 8 + 8 * 4 + 5 * 8 + 4 * (2 * (n + 1) + nnzP + nnzA)
    per = 16 + 8 * (nnzP + nnzA + 4 * n + 3 * m)  # t, flags; Px q Ax l u xw yw z_flight z_tight
    return raw, int(n), int(head), int(per), int(count)


def test_demo_reports_a_wrong_python_answer(exported, tmp_path):
    raw, n, head, per, count = _record_layout(exported)
    assert len(raw) == head + count * per
    k = count // 2
    z_off = head + (k + 1) * per - 8 * n  # z_tight, the last vector of record k
    z = np.frombuffer(raw, "<f8", n, z_off).copy()
    j = int(np.argmax(np.abs(z)))
    z[j] *= 1.0 + 1e-3
    bad = bytearray(raw)
    bad[z_off:z_off + 8 * n] = z.astype("<f8").tobytes()
    (tmp_path / "bad.bin").write_bytes(bytes(bad))
    r = _run(exported, str(tmp_path / "bad.bin"))
    assert r.returncode == 0
    assert 0.9e-3 < _last_diff(r.stdout) < 1.1e-3


def test_demo_refuses_a_truncated_file(exported, tmp_path):
    raw = (exported / "qp_data.bin").read_bytes()
    (tmp_path / "short.bin").write_bytes(raw[:-8])
    r = _run(exported, str(tmp_path / "short.bin"))
    assert r.returncode == 2
    assert "truncated" in r.stderr


def test_export_refuses_a_folder_that_holds_files(tmp_path, capsys):
    (tmp_path / "old.txt").write_text("earlier results")
    assert main(["export-c", str(MISSION), "--out", str(tmp_path), "--steps", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: (command line): --out: ") and "not an empty folder" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.txt"]


def test_export_of_an_invalid_mission_is_an_input_error(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(MISSION.read_text().replace("mode: linger", "mode: hover"))
    out = tmp_path / "out"
    assert main(["export-c", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {bad}: mode: ")
    assert not out.exists()


def test_export_checks_its_arguments(tmp_path, capsys):
    assert main(["export-c", str(MISSION), "--out", str(tmp_path / "o"), "--steps", "0"]) == 2
    assert "--steps" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_flyby_export_agrees_too(tmp_path):
    """Flyby mode writes the values of P every step as well (the contouring cost): the same agreement."""
    out = tmp_path / "flyby"
    assert main(["export-c", str(MISSION), "--mode", "flyby", "--out", str(out), "--steps", "8"]) == 0
    assert json.loads((out / "export.json").read_text())["controller"] == "FlybyMPC"
    build = subprocess.run([str(out / "build.sh")], capture_output=True, text=True, timeout=300, env={"CC": _cc(), "PATH": "/usr/bin:/bin"})
    assert build.returncode == 0, build.stderr
    r = _run(out)
    assert r.returncode == 0, r.stdout + r.stderr
    assert _last_diff(r.stdout) <= 1e-6
