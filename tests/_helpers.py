"""Helpers shared by the file-format tests (plain functions; fixtures live in conftest.py)."""

from __future__ import annotations

from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]


def shared_reference(name: str) -> Path:
    """A file of ``shared/reference/``: beside the checkout (as CI lays it out), else /work/shared."""
    for root in (REPO.parent / "shared", Path("/work/shared")):
        p = root / "reference" / name
        if p.exists():
            return p
    return REPO.parent / "shared" / "reference" / name


class _NoAliases(yaml.SafeDumper):
    def ignore_aliases(self, data):
        return True


def write_yaml(tmp_path: Path, doc, name: str) -> Path:
    """Write ``doc`` (a YAML string, or data dumped without anchors) to ``tmp_path / name``."""
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else yaml.dump(doc, Dumper=_NoAliases, sort_keys=False))
    return p


class RaisingSolve:
    """Stands in for OSQP's extension object (``OSQP._solver``): everything forwarded, except
    that ``solve()`` raises ``RuntimeError(message)``."""

    def __init__(self, raw, message: str):
        self._raw, self._message = raw, message

    def solve(self, *a, **k):
        raise RuntimeError(self._message)

    def __getattr__(self, name):
        return getattr(self._raw, name)
