"""Property-based tests: any input either checks OK (exit 0) or gives exit 2 with well-formed error
lines only, never a traceback or an internal error (exit 1)."""

from __future__ import annotations

import contextlib
import copy
import io
import re
import tempfile
from pathlib import Path

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim.cli import main

REPO = Path(__file__).resolve().parents[1]
LINE = re.compile(r"^error: .+: .+: .+$")
#: what `check` may print on stderr for a valid file: warnings naming the file and the field (mission_warnings)
WARNING = re.compile(r"^warning: .+: .+: .+$")
DOCS = {
    "mission": yaml.safe_load((REPO / "missions" / "gateway.yaml").read_text()),
    "station": yaml.safe_load((REPO / "sim" / "data" / "gateway.yaml").read_text()),
    "vehicle": yaml.safe_load((REPO / "sim" / "data" / "default.yaml").read_text()),
}
TEXTS = {k: (REPO / p).read_bytes() for k, p in
         [("mission", "missions/gateway.yaml"), ("station", "sim/data/gateway.yaml"), ("vehicle", "sim/data/default.yaml")]}
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

_tmp = tempfile.TemporaryDirectory(prefix="qpmpc-fuzz-")
TMP = Path(_tmp.name)


class _NoAliases(yaml.SafeDumper):
    def ignore_aliases(self, data):
        return True


def run_check(data: bytes) -> tuple[int, str, str]:
    p = TMP / "input.yaml"
    p.write_bytes(data)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["check", str(p)])
    return rc, out.getvalue(), err.getvalue()


def assert_contract(data: bytes) -> int:
    rc, out, err = run_check(data)
    assert "Traceback" not in err and "internal error" not in err, err
    assert rc in (0, 2), (rc, err)
    if rc == 0:
        assert "valid" in out
        for line in err.splitlines():
            assert WARNING.match(line), line
    else:
        lines = err.splitlines()
        assert lines and out == ""
        for line in lines:
            assert LINE.match(line), line
    return rc


# --------------------------------------------------------------------------------------------
# strategies
# --------------------------------------------------------------------------------------------

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-10**6, max_value=10**6), st.integers(min_value=10**300, max_value=10**320),
    st.floats(allow_nan=True, allow_infinity=True), st.floats(min_value=-20, max_value=20),
    st.text(max_size=12), st.sampled_from(["gateway", "default", "flyby", "linger", "box", "sphere", "cylinder", "capsule", ""]),
)
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                     st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                      max_leaves=12)
KEYS = ["name", "station", "vehicle", "mode", "limits", "inspection_points", "bodies", "thrusters", "t", "t_l", "r",
        "q", "r_in", "shape", "center", "radius", "length", "size", "keep_out", "semi_axes", "mass", "inertia", "isp",
        "position", "direction", "f_max", "v_max", "w_max"]


def _paths(node, prefix=()):
    """Every (path, container) to a value inside a nested document."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield prefix + (i,)
            yield from _paths(v, prefix + (i,))


def _parent(doc, path):
    node = doc
    for k in path[:-1]:
        node = node[k]
    return node


@st.composite
def mutated_documents(draw, as_data: bool = False):
    kind = draw(st.sampled_from(sorted(DOCS)))
    doc = copy.deepcopy(DOCS[kind])
    for _ in range(draw(st.integers(1, 4))):
        paths = list(_paths(doc))
        op = draw(st.sampled_from(["replace", "drop", "add", "numeric"]))
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = _parent(doc, path)
        if op == "replace":
            parent[path[-1]] = draw(values)
        elif op == "numeric":
            parent[path[-1]] = draw(st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                                              st.lists(st.floats(min_value=-1e3, max_value=1e3), min_size=0, max_size=5)))
        elif op == "drop":
            if isinstance(parent, dict):
                del parent[path[-1]]
            else:
                parent.pop(path[-1])
        elif isinstance(parent, dict):
            parent[draw(st.one_of(st.sampled_from(KEYS), st.text(max_size=6)))] = draw(values)
        else:
            parent.append(draw(values))
    if as_data:
        return doc
    return yaml.dump(doc, Dumper=_NoAliases, allow_unicode=True).encode("utf-8")


YAML_TOKENS = ["\n", "  ", "- ", ": ", "[", "]", "{", "}", ",", "&a ", "*a", "!", "!!str ", "!!python/object:x ",
               "? ", "---\n", "...\n", "#", "'", '"', "|\n", ">\n", "<<: ", "~", ".nan", ".inf", "-.inf", "1e3", "0x1f",
               "010", "yes", "name", "bodies", "thrusters", "inspection_points", "r", "q", "shape: box", "%YAML 1.1\n",
               "\t", "\x00", "\ufeff", "é", "2001-01-01", "=", "1:30", "9" * 400]


@st.composite
def yamlish(draw):
    parts = draw(st.lists(st.one_of(st.sampled_from(YAML_TOKENS), st.text(max_size=5)), max_size=40))
    return "".join(parts).encode("utf-8", errors="surrogatepass") if draw(st.booleans()) else "".join(parts).encode("utf-8", "replace")


@st.composite
def byte_mutations(draw):
    data = bytearray(TEXTS[draw(st.sampled_from(sorted(TEXTS)))])
    for _ in range(draw(st.integers(1, 6))):
        i = draw(st.integers(0, max(0, len(data) - 1)))
        op = draw(st.sampled_from(["flip", "delete", "insert"]))
        if op == "flip" and data:
            data[i] = draw(st.integers(0, 255))
        elif op == "delete":
            del data[i:i + draw(st.integers(1, 40))]
        else:
            data[i:i] = draw(st.one_of(st.binary(max_size=8), st.sampled_from([t.encode() for t in YAML_TOKENS])))
    return bytes(data)


# --------------------------------------------------------------------------------------------
# properties
# --------------------------------------------------------------------------------------------

def test_unmutated_files_are_valid():
    for kind, text in TEXTS.items():
        assert assert_contract(text) == 0, kind


@FAST
@given(mutated_documents())
def test_mutated_documents(data):
    assert_contract(data)


@FAST
@given(mutated_documents(as_data=True), st.data())
def test_aliases_read_as_their_expansion(doc, data):
    """A document with shared parts, dumped by PyYAML with anchors and aliases, checks exactly as
    the same document written out in full."""
    paths = [p for p in _paths(doc) if isinstance(_parent(doc, p)[p[-1]], (list, dict))]
    if len(paths) >= 2:  # share one part of the document in a second place
        src, dst = data.draw(st.sampled_from(paths)), data.draw(st.sampled_from(paths))
        if src[: len(dst)] != dst and dst[: len(src)] != src:
            _parent(doc, dst)[dst[-1]] = _parent(doc, src)[src[-1]]
    shared = yaml.dump(doc, allow_unicode=True).encode("utf-8")
    full = yaml.dump(doc, Dumper=_NoAliases, allow_unicode=True).encode("utf-8")
    def result(data: bytes):  # line numbers differ between the two texts, nothing else may
        rc, out, err = run_check(data)
        return rc, out, re.sub(r" \(line \d+, column \d+\)", "", err)

    assert result(shared) == result(full)


@FAST
@given(yamlish())
def test_yamlish_text(data):
    assert_contract(data)


@FAST
@given(byte_mutations())
def test_byte_level_mutations_of_valid_files(data):
    assert_contract(data)


@settings(max_examples=30, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes(data):
    assert_contract(data)
