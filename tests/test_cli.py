"""sim/cli.py: dispatch, argparse errors in the contract's error line, closed pipes, interrupts."""

from __future__ import annotations

import subprocess
import sys

import pytest

from conftest import REFERENCE_MISSION, REPO
from sim import cli


def _qpmpc(*args, **kw):
    return subprocess.run([sys.executable, "-m", "sim.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=120, **kw)


@pytest.mark.parametrize("argv, field", [
    (["run", str(REFERENCE_MISSION), "--mode", "nonsense"], "--mode"),
    (["run", str(REFERENCE_MISSION), "--seed", "abc"], "--seed"),
    (["run", str(REFERENCE_MISSION), "--bogus"], "--bogus"),
    (["nonsense"], "command"),
    ([], "(arguments)"),
])
def test_argparse_errors_are_one_contract_line_and_exit_2(argv, field, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"error: (command line): {field}: "), err[0]
    assert "Traceback" not in err[0] and "usage:" not in err[0]


def test_only_the_named_command_is_imported():
    code = ("import sys; from sim import cli; cli.build_parser(['check', 'x']);"
            "print(' '.join(m for m in ('sim.flight', 'sim.bench', 'sim.campaign', 'mujoco') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""


def test_every_registered_command_has_its_module_interface():
    import importlib

    for name, (module, help_) in cli.COMMANDS.items():
        mod = importlib.import_module(module)
        assert callable(mod.add_arguments) and callable(mod.main), name
        assert help_


def test_a_closed_pipe_is_not_an_internal_error():
    # the reader leaves at once (`qpmpc check FILE | head -0`): no traceback, no "internal error"
    p = subprocess.Popen([sys.executable, "-m", "sim.cli", "check", str(REFERENCE_MISSION)], cwd=REPO,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()
    _, err = p.communicate(timeout=60)
    err = err.decode()
    assert p.returncode == 141, (p.returncode, err)
    assert "internal error" not in err and "Traceback" not in err and "BrokenPipe" not in err


def test_keyboard_interrupt_anywhere_in_main_is_exit_130(monkeypatch, capsys):
    def interrupted(argv):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "build_parser", interrupted)
    assert cli.main(["check", "x"]) == 130
    assert capsys.readouterr().err.strip() == "interrupted"
