"""`qpmpc check` and the safe YAML reader: file-level rejections, hostile YAML, the error format.

Every rejection asserts exit status 2, that every stderr line has the contract's form
``error: <file>: <field path>: <what is wrong>``, the field path, and that there is no traceback.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from sim import files
from sim.cli import main
from sim.files import (
    InputError,
    Problem,
    StrictLoader,
    load_mission,
    load_station,
    load_vehicle,
    read_yaml,
)

REPO = Path(__file__).resolve().parents[1]
MISSION = REPO / "missions" / "gateway.yaml"
LINE = re.compile(r"^error: .+: .+: .+$")


def check(capsys, path) -> tuple[int, str, list[str]]:
    rc = main(["check", str(path)])
    out, err = capsys.readouterr()
    return rc, out, err.splitlines()


def assert_rejected(capsys, path, field: str, fragment: str = "") -> list[str]:
    """Exit 2, only well-formed error lines, one of them for ``field`` containing ``fragment``."""
    rc, out, lines = check(capsys, path)
    text = "\n".join(lines)
    assert rc == 2, (rc, out, text)
    assert out == ""
    assert lines, "no error line"
    assert "Traceback" not in text
    for line in lines:
        assert LINE.match(line), line
    wanted = [ln for ln in lines if f": {field}: " in ln and fragment.lower() in ln.lower()]
    assert wanted, f"no line for field {field!r} with {fragment!r} in:\n{text}"
    return lines


def write(tmp_path: Path, name: str, text) -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return p


VEHICLE_TEXT = (REPO / "sim" / "data" / "default.yaml").read_text()


# --------------------------------------------------------------------------------------------
# valid files and built-ins
# --------------------------------------------------------------------------------------------

def test_reference_mission_checks_ok(capsys):
    rc, out, err = check(capsys, MISSION)
    assert rc == 0, err
    assert err == []
    assert "valid mission 'gateway-inspection'" in out
    assert "mode linger, 7 inspection points, route length 41.31 m" in out
    assert "v_max 0.3 m/s, w_max 0.15 rad/s" in out


def test_builtin_station_and_vehicle_check_ok(capsys):
    rc, out, err = check(capsys, REPO / "sim" / "data" / "gateway.yaml")
    assert rc == 0, err
    assert "26 bodies (6 cylinders, 20 boxes)" in out
    assert "radius 0.3 m of the built-in vehicle 'default'" in out  # the grow used is said
    rc, out, err = check(capsys, REPO / "sim" / "data" / "default.yaml")
    assert rc == 0, err
    assert "valid vehicle 'ref_inspector_10kg'" in out and "12 thrusters" in out


def test_builtin_names_resolve_through_package_resources():
    src = files._builtin(files.BUILTIN_STATIONS, "gateway")
    assert src.is_file()
    assert Path(str(src)).resolve() == (REPO / "sim" / "data" / "gateway.yaml").resolve()
    assert load_station("gateway").name == "approximate_lunar_gateway_v1"
    assert load_vehicle("default").n_thrusters == 12


def test_check_accepts_builtin_names_when_no_such_file(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, out, _ = check(capsys, "gateway")
    assert rc == 0 and "builtin:gateway: valid station" in out
    rc, out, _ = check(capsys, "default")
    assert rc == 0 and "builtin:default: valid vehicle" in out


def test_installed_console_script(tmp_path):
    exe = shutil.which("qpmpc") or str(Path(sys.executable).parent / "qpmpc")
    assert os.path.exists(exe), exe
    r = subprocess.run([exe, "check", str(MISSION)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "valid mission 'gateway-inspection'" in r.stdout
    bad = write(tmp_path, "bad.yaml", "a: &x 1\nb: *x\n")
    r = subprocess.run([exe, "check", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip() and all(LINE.match(ln) for ln in r.stderr.splitlines())
    assert "Traceback" not in r.stderr


# --------------------------------------------------------------------------------------------
# the file itself
# --------------------------------------------------------------------------------------------

def test_missing_file(capsys, tmp_path):
    lines = assert_rejected(capsys, tmp_path / "nope.yaml", "(file)", "no such file")
    assert lines[0].startswith(f"error: {tmp_path / 'nope.yaml'}: (file): ")


def test_directory(capsys, tmp_path):
    assert_rejected(capsys, tmp_path, "(file)", "directory")


def test_unreadable_path(capsys, tmp_path):
    p = write(tmp_path, "plain.yaml", VEHICLE_TEXT)
    assert_rejected(capsys, p / "inside.yaml", "(file)", "cannot read the file")  # a file is not a directory


def test_not_utf8(capsys, tmp_path):
    p = write(tmp_path, "latin1.yaml", "name: caf\xe9\n".encode("latin-1"))
    assert_rejected(capsys, p, "(file)", "not valid UTF-8")


def test_empty_and_comment_only_files(capsys, tmp_path):
    assert_rejected(capsys, write(tmp_path, "empty.yaml", ""), "(file)", "empty")
    assert_rejected(capsys, write(tmp_path, "comments.yaml", "# nothing\n\n# here\n"), "(file)", "empty")


@pytest.mark.parametrize("text, kind", [("- 1\n- 2\n", "a list"), ("42\n", "a number"), ("hello\n", "a string")])
def test_top_level_not_a_mapping(capsys, tmp_path, text, kind):
    assert_rejected(capsys, write(tmp_path, "top.yaml", text), "(top level)", f"got {kind}")


def test_unknown_kind(capsys, tmp_path):
    assert_rejected(capsys, write(tmp_path, "what.yaml", "name: x\nmass: 1\n"), "(top level)", "cannot tell the kind")


def test_oversized_file_is_refused_before_parsing(capsys, tmp_path):
    p = tmp_path / "big.yaml"
    p.write_text("# " + "x" * (files.MAX_FILE_BYTES + 10) + "\n")
    t0 = time.perf_counter()
    assert_rejected(capsys, p, "(file)", "larger than 1048576 bytes")
    assert time.perf_counter() - t0 < 2.0


def test_file_of_exactly_the_cap_is_read(tmp_path):
    body = VEHICLE_TEXT
    pad = files.MAX_FILE_BYTES - len(body.encode()) - 1
    p = write(tmp_path, "padded.yaml", body + "#" + "x" * (pad - 1) + "\n")
    assert p.stat().st_size == files.MAX_FILE_BYTES
    assert load_vehicle(str(p)).n_thrusters == 12


def test_a_1_mib_dense_file_is_rejected_for_little_more_than_reading_it(capsys, tmp_path):
    """10 000 points in 1 MiB: the count is refused without validating them one by one. Judged
    against the time reading the same file takes in this run (a ratio, not a wall-clock limit: a
    loaded CI machine made a 5 s limit fail)."""
    head = "name: m\nstation: gateway\nvehicle: default\nmode: flyby\ninspection_points:\n"
    row = "  - {r: [1.0, 30.0, 0.5], q: [0, 0, 0, 1], r_in: 1.0}\n"
    p = write(tmp_path, "dense.yaml", head + row * ((files.MAX_FILE_BYTES - len(head)) // len(row)))
    t0 = time.perf_counter()
    assert len(files.read_yaml(p)["inspection_points"]) > 10 * files.MAX_POINTS
    t_read = time.perf_counter() - t0
    t0 = time.perf_counter()
    assert_rejected(capsys, p, "inspection_points", "at most 500")
    assert time.perf_counter() - t0 < 3.0 * t_read + 0.5


def test_syntax_error(capsys, tmp_path):
    assert_rejected(capsys, write(tmp_path, "syn.yaml", "name: [1, 2\n"), "(file)", "not valid YAML")


def test_control_characters(capsys, tmp_path):
    assert_rejected(capsys, write(tmp_path, "nul.yaml", "name: a\x00b\n"), "(file)", "not allowed")


def test_more_than_one_document(capsys, tmp_path):
    assert_rejected(capsys, write(tmp_path, "two.yaml", "a: 1\n---\nb: 2\n"), "(file)", "more than one YAML document")


# --------------------------------------------------------------------------------------------
# hostile YAML
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("tagged", [
    "name: !!python/object/apply:os.system ['touch PWNED']\nthrusters: []\n",
    "name: !custom x\nthrusters: []\n",
    "name: !!str x\nthrusters: []\n",
    "name: ! x\nthrusters: []\n",
    "name: x\nthrusters: !!seq []\n",
    "name: x\nlimits: !!map {v_max: 1}\nthrusters: []\n",
    "name: !!binary aGVsbG8=\nthrusters: []\n",
])
def test_explicit_tags_are_rejected(capsys, tmp_path, monkeypatch, tagged):
    monkeypatch.chdir(tmp_path)
    p = write(tmp_path, "tag.yaml", tagged)
    field = "limits" if "!!map" in tagged else ("thrusters" if "!!seq" in tagged else "name")
    assert_rejected(capsys, p, field, "explicit YAML tags")
    assert not (tmp_path / "PWNED").exists()


def test_billion_laughs_is_rejected_fast(capsys, tmp_path):
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, 10):
        prev, cur = chr(ord("a") + i - 1), chr(ord("a") + i)
        lines.append(f"{cur}: &{cur} [" + ",".join([f"*{prev}"] * 9) + "]")
    lines.append("thrusters: *j")
    p = write(tmp_path, "lol.yaml", "\n".join(lines) + "\n")
    t0 = time.perf_counter()
    # 1 + 9 * 10 nodes for a, ~9x more per level: g (9^7 ~ 4.8 M nodes) is the first past 1 M
    lines = assert_rejected(capsys, p, "g[0]", f"expands (through its aliases) to more than {files.MAX_NODES} nodes")
    assert "(line 7," in lines[0]
    assert time.perf_counter() - t0 < 2.0


def test_aliases_are_expanded(tmp_path):
    p = write(tmp_path, "alias.yaml", "base: &b {f_max: 1}\nthrusters: [*b, *b]\nv: &v [1, 2]\nw: *v\n")
    d = read_yaml(p)
    assert d["thrusters"] == [{"f_max": 1}, {"f_max": 1}] and d["w"] == [1, 2]


def test_alias_node_limit_is_exact(tmp_path, monkeypatch):
    monkeypatch.setattr(files._yaml, "MAX_NODES", 10)
    # root mapping 1, key a 1, list 1 + 2 items, key b 1, alias 3 nodes: 9 nodes
    assert read_yaml(write(tmp_path, "ok.yaml", "a: &x [1, 2]\nb: *x\n")) == {"a": [1, 2], "b": [1, 2]}
    with pytest.raises(InputError) as ei:
        read_yaml(write(tmp_path, "over.yaml", "a: &x [1, 2]\nb: *x\nc: *x\n"))  # 13 nodes
    assert ei.value.problems[0].field == "c" and "more than 10 nodes" in ei.value.problems[0].message


def test_recursive_and_undefined_aliases(capsys, tmp_path):
    assert_rejected(capsys, write(tmp_path, "rec.yaml", "thrusters: &a [1, *a]\n"), "thrusters[1]", "contains it")
    assert_rejected(capsys, write(tmp_path, "undef.yaml", "thrusters: *nope\n"), "thrusters", "no anchor")


def test_alias_cannot_smuggle_depth(capsys, tmp_path):
    deep = "[" * 15 + "]" * 15
    p = write(tmp_path, "deep_alias.yaml", f"a: &d {deep}\nthrusters: [[[[[[[*d]]]]]]]\n")
    assert_rejected(capsys, p, "thrusters[0][0][0][0][0][0][0]", "nested more than")


def test_pyyaml_dump_with_shared_lists_is_accepted(tmp_path):
    station = yaml.safe_load((REPO / "sim" / "data" / "gateway.yaml").read_text())
    shared = [0.0, 0.0, 0.0, 1.0]
    for b in station["bodies"]:
        b["q"] = shared if b["shape"] == "box" and b["q"] == shared else b["q"]
    text = yaml.safe_dump(station, sort_keys=False)
    assert "&id001" in text and "*id001" in text
    p = write(tmp_path, "dumped.yaml", text)
    assert len(load_station(str(p)).bodies) == 26


def test_duplicate_keys(capsys, tmp_path):
    assert_rejected(capsys, write(tmp_path, "d1.yaml", "name: a\nname: b\nthrusters: []\n"), "name", "duplicate key at line 2")
    text = VEHICLE_TEXT.replace("f_max: 0.5}   # T1", "f_max: 0.5, f_max: 0.4}   # T1")
    assert text != VEHICLE_TEXT
    assert_rejected(capsys, write(tmp_path, "d2.yaml", text), "thrusters[1].f_max", "duplicate key")


def test_merge_key_is_not_special(capsys, tmp_path):
    # `<<` would merge mappings in YAML 1.1 (and bypass the duplicate check); here it is a plain key
    text = VEHICLE_TEXT.replace("limits: {v_max: 0.3, w_max: 0.15}", "limits: {<<: {v_max: 0.3}, w_max: 0.15}")
    assert_rejected(capsys, write(tmp_path, "merge.yaml", text), "limits.<<", "unknown key")


def test_non_string_keys(capsys, tmp_path):
    assert_rejected(capsys, write(tmp_path, "k.yaml", "thrusters: []\n1: x\n"), "(top level)", "keys must be strings")
    assert_rejected(capsys, write(tmp_path, "k2.yaml", "thrusters: []\nlimits: {? [a, b] : 1}\n"), "limits",
                    "keys must be strings")


def test_deep_nesting_does_not_recurse(capsys, tmp_path):
    p = write(tmp_path, "deep.yaml", "thrusters: " + "[" * 30 + "]" * 30 + "\n")
    assert_rejected(capsys, p, "thrusters" + "[0]" * (files.MAX_DEPTH - 1), "nested more than")
    p = write(tmp_path, "deeper.yaml", "thrusters: " + "[" * 50000 + "]" * 50000 + "\n")
    assert_rejected(capsys, p, "(file)", "nesting depth")  # libyaml's own limit comes first


def test_huge_integer(capsys, tmp_path):
    text = VEHICLE_TEXT.replace("mass: 10.0", "mass: " + "9" * 5000)
    assert_rejected(capsys, write(tmp_path, "int.yaml", text), "mass", "cannot read the int")
    text = VEHICLE_TEXT.replace("mass: 10.0", "mass: " + "9" * 400)
    assert_rejected(capsys, write(tmp_path, "int2.yaml", text), "mass", "more than 300 digits")
    text = VEHICLE_TEXT.replace("mass: 10.0", "mass: 2e308")
    assert_rejected(capsys, write(tmp_path, "float.yaml", text), "mass", "must be finite")


def test_newlines_in_keys_stay_on_one_line(capsys, tmp_path):
    lines = assert_rejected(capsys, write(tmp_path, "nl.yaml", 'thrusters: []\n"bad\\nkey\\r": 1\n'), "bad\\nkey\\r",
                            "unknown key")
    assert len(lines) == len([ln for ln in lines if ln.startswith("error: ")])


def test_check_writes_nothing(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    bad = write(tmp_path, "bad.yaml", "name: x\nstation: gateway\nvehicle: default\nmode: flyby\ninspection_points: []\n")
    before = sorted(p.name for p in tmp_path.rglob("*"))
    assert_rejected(capsys, bad, "inspection_points", "at least two")
    rc, _, _ = check(capsys, MISSION)
    assert rc == 0
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


# --------------------------------------------------------------------------------------------
# the reader and the loader class
# --------------------------------------------------------------------------------------------

def test_scalars_resolve_as_documented(tmp_path):
    p = write(tmp_path, "s.yaml", "a: 1e-3\nb: 2E5\nc: 2001-01-01\nd: '1.5'\ne: .inf\nf: yes\ng: ~\nh: 0.5\ni: 12\nj: =\n"
                                  "k: true\nl: off\nm: '0x10'\nn: -0\no: +.5\n")
    d = read_yaml(p)
    # YAML 1.2 core: yes/off are strings, quoted numbers are strings
    assert d == {"a": 1e-3, "b": 2e5, "c": "2001-01-01", "d": "1.5", "e": float("inf"), "f": "yes", "g": None,
                 "h": 0.5, "i": 12, "j": "=", "k": True, "l": "off", "m": "0x10", "n": 0, "o": 0.5}
    assert type(d["i"]) is int and type(d["a"]) is float


def test_strict_loader_with_yaml_load():
    assert yaml.load("a: [1, 2.5, x]\n", Loader=StrictLoader) == {"a": [1, 2.5, "x"]}
    assert yaml.load("a: &x [1]\nb: *x\n", Loader=StrictLoader) == {"a": [1], "b": [1]}
    for text in ("a: !!str 1\n", "a: 1\na: 2\n", "1: 2\n", "a: 0x10\n"):
        with pytest.raises(yaml.YAMLError):
            yaml.load(text, Loader=StrictLoader)


def test_pure_python_parser_fallback_gives_the_same(monkeypatch, capsys, tmp_path):
    fast = read_yaml(MISSION)
    monkeypatch.setattr(files._yaml, "_CParser", None)
    assert read_yaml(MISSION) == fast
    assert load_mission(MISSION).route_length == pytest.approx(41.305, abs=0.01)
    assert_rejected(capsys, write(tmp_path, "a.yaml", "a: !x 1\n"), "a", "explicit YAML tags")
    assert_rejected(capsys, write(tmp_path, "d.yaml", "a: 1\na: 2\n"), "a", "duplicate key")
    assert read_yaml(write(tmp_path, "al.yaml", "a: &x [1]\nb: *x\n")) == {"a": [1], "b": [1]}


def test_input_error_format():
    e = InputError([Problem("m.yaml", "thrusters[2].f_max", "must be > 0, got 0.0"), Problem("m.yaml", "(file)", "x")])
    assert e.format() == "error: m.yaml: thrusters[2].f_max: must be > 0, got 0.0\nerror: m.yaml: (file): x"
    assert Problem("f", "p", "a\nb").format() == "error: f: p: a\\nb"
    assert len(Problem("f", "p", "x" * 10_000).format()) < 1000


def test_loader_functions_raise_input_error(tmp_path):
    with pytest.raises(InputError) as ei:
        load_vehicle(str(tmp_path / "none.yaml"))
    assert ei.value.problems[0].field == "(file)"
    with pytest.raises(InputError):
        load_station(str(write(tmp_path, "s.yaml", "name: s\nbodies: []\n")))
    with pytest.raises(InputError):
        load_mission(str(write(tmp_path, "m.yaml", "name: m\n")))
