"""The strict YAML reader: what pydantic does not do (tags, duplicate keys, size, depth, aliases).

One pass over the parser's events (libyaml's when PyYAML has it, the pure-Python parser
otherwise), iterative (no recursion), building plain dicts, lists and scalars:

* at most ``MAX_FILE_BYTES`` bytes, checked before parsing, from a regular file only (a FIFO or a
  device is refused before it is opened for reading, and again by ``fstat`` after a non-blocking
  open, so nothing ever blocks); UTF-8, one document;
* no explicit tags; no duplicate keys; string keys only; at most ``MAX_DEPTH`` nested collections;
* anchors and aliases are expanded, and the expanded document holds at most ``MAX_NODES`` nodes
  (an alias counts every node of what it stands for, so an alias bomb is refused after a few
  hundred events, not after expanding it);
* plain scalars follow the YAML 1.2 core schema: decimal integers and floats, ``true``/``false``,
  ``null``/``~``, ``.inf``/``.nan``; everything else is a string, except that a plain scalar that
  some YAML reading takes for a non-decimal number (``1:30``, ``0x10``, ``0o17``, ``0b101``,
  ``010``, ``1_000``) is refused: the readings differ, so the file is ambiguous.
"""

from __future__ import annotations

import os
import re
import stat

import yaml
from yaml.events import (
    AliasEvent,
    DocumentStartEvent,
    MappingEndEvent,
    MappingStartEvent,
    ScalarEvent,
    SequenceEndEvent,
    SequenceStartEvent,
    StreamEndEvent,
)

try:  # libyaml's parser: the same events as PyYAML's, ten times faster (1 MiB in ~0.2 s)
    from yaml._yaml import CParser as _CParser
except ImportError:  # pragma: no cover - PyYAML built without libyaml
    _CParser = None

MAX_FILE_BYTES = 1 << 20      # 1 MiB, checked before parsing
MAX_DEPTH = 20                # nesting of YAML collections
MAX_NODES = 1_000_000         # nodes of the document with every alias expanded


class YamlReject(yaml.YAMLError):
    """A rule of the strict reader broken at ``field`` (a field path, '' for the file)."""

    def __init__(self, field: str, message: str, mark=None):
        if mark is not None:
            message = f"{message} (line {mark.line + 1}, column {mark.column + 1})"
        super().__init__(message)
        self.field = field
        self.message = message


class FileProblem(Exception):
    """The file itself cannot be read (message for the ``(file)`` field)."""


# --------------------------------------------------------------------------------------------
# scalars: YAML 1.2 core schema
# --------------------------------------------------------------------------------------------

_INT = re.compile(r"[-+]?[0-9]+\Z")
_FLOAT = re.compile(r"[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?\Z")
_INF = re.compile(r"[-+]?\.(?:inf|Inf|INF)\Z")
_NAN = re.compile(r"\.(?:nan|NaN|NAN)\Z")
_NULL = {"", "~", "null", "Null", "NULL"}
_BOOL = {"true": True, "True": True, "TRUE": True, "false": False, "False": False, "FALSE": False}
# YAML 1.1 numbers that YAML 1.2 reads otherwise (as strings, or 010 as ten rather than eight)
_YAML11_NUMBER = re.compile(r"""[-+]?(?:0[0-7_]+                                   # octal
                                 |0o[0-7_]+|0x[0-9a-fA-F_]+|0b[01_]+                 # prefixed
                                 |[0-9][0-9_]*(?::[0-5]?[0-9])+(?:\.[0-9_]*)?        # sexagesimal
                                 |[0-9_.]*_[0-9_.]*(?:[eE][-+]?[0-9]+)?              # with underscores
                                 )\Z""", re.VERBOSE)
_MAX_INT_DIGITS = 300


def _plain_scalar(v: str, field: str, mark):
    """The value of a plain (unquoted) scalar under the YAML 1.2 core schema."""
    if v in _NULL:
        return None
    c = v[0]
    if c.isalpha() and c not in "tTfFnN":
        return v                                   # fast path: a word
    if v in _BOOL:
        return _BOOL[v]
    if _INT.match(v):
        if len(v.lstrip("+-")) > _MAX_INT_DIGITS:
            raise YamlReject(field, f"cannot read the int {v[:40]!r}...: more than {_MAX_INT_DIGITS} digits", mark)
        if len(v) > 1 and v.lstrip("+-").startswith("0") and len(v.lstrip("+-")) > 1:
            raise YamlReject(field, f"{v!r} has a leading zero: YAML 1.1 reads it as octal, YAML 1.2 as decimal; "
                                    f"write {int(v, 10)} (or quote it if it is text)", mark)
        return int(v)
    if _FLOAT.match(v):
        return float(v)
    if _INF.match(v):
        return float("-inf") if v[0] == "-" else float("inf")
    if _NAN.match(v):
        return float("nan")
    if _YAML11_NUMBER.match(v) and any(ch.isdigit() for ch in v):
        raise YamlReject(field, f"{v[:40]!r} is not a plain decimal number, but YAML 1.1 reads it as a number "
                                "(sexagesimal, octal, hex, binary or with '_'; YAML 1.2 too for 0x and 0o): write "
                                "it as a plain decimal number, or quote it if it is text", mark)
    return v


# --------------------------------------------------------------------------------------------
# events -> data
# --------------------------------------------------------------------------------------------

def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _here(stack) -> str:
    """Field path of the value the next event starts."""
    if not stack:
        return ""
    frame = stack[-1]
    if type(frame[0]) is list:
        return f"{frame[1]}[{len(frame[0])}]"
    return frame[1] if frame[2] is None else _join(frame[1], frame[2])


def _kind(v) -> str:
    if isinstance(v, dict):
        return "a mapping"
    if isinstance(v, list):
        return "a list"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, bool):
        return "a boolean"
    if v is None:
        return "nothing (null)"
    if isinstance(v, (int, float)):
        return "a number"
    return type(v).__name__


def _short(v, n: int = 40) -> str:
    r = repr(v)
    return r if len(r) <= n else r[: n - 3] + "..."


def parse_events(get_event):
    """The single YAML document delivered by ``get_event`` as plain data (None if there is none)."""
    root = None
    stack = []      # frames: [container, path, pending key or None, {key: line}, anchor, node count at start]
    anchors = {}    # name -> (value, expanded node count); absent while its collection is still open
    open_anchors = set()
    nodes = 0
    documents = 0
    while True:
        ev = get_event()
        t = type(ev)
        if t is ScalarEvent:
            if ev.tag is not None:
                raise YamlReject(_here(stack), f"explicit YAML tags ({ev.tag}) are not allowed", ev.start_mark)
            nodes += 1
            value = _plain_scalar(ev.value, _here(stack), ev.start_mark) if ev.implicit[0] else ev.value
            vdepth = 0
            if ev.anchor is not None:
                anchors[ev.anchor] = (value, 1, 0)
        elif t is MappingStartEvent or t is SequenceStartEvent:
            here = _here(stack)
            if ev.tag is not None:
                raise YamlReject(here, f"explicit YAML tags ({ev.tag}) are not allowed", ev.start_mark)
            if len(stack) >= MAX_DEPTH:
                raise YamlReject(here, f"collections nested more than {MAX_DEPTH} deep", ev.start_mark)
            nodes += 1
            if ev.anchor is not None:
                open_anchors.add(ev.anchor)
                anchors.pop(ev.anchor, None)
            stack.append([{} if t is MappingStartEvent else [], here, None, {}, ev.anchor, nodes, 0])
            continue
        elif t is MappingEndEvent or t is SequenceEndEvent:
            frame = stack.pop()
            value, vdepth = frame[0], frame[6] + 1
            if frame[4] is not None:
                open_anchors.discard(frame[4])
                anchors[frame[4]] = (value, nodes - frame[5] + 1, vdepth)
        elif t is AliasEvent:
            here = _here(stack)
            if ev.anchor in open_anchors:
                raise YamlReject(here, f"the alias *{ev.anchor} refers to a collection that contains it "
                                       "(a recursive document)", ev.start_mark)
            if ev.anchor not in anchors:
                raise YamlReject(here, f"the alias *{ev.anchor} has no anchor &{ev.anchor} before it", ev.start_mark)
            value, count, vdepth = anchors[ev.anchor]
            nodes += count
            if nodes > MAX_NODES:
                raise YamlReject(here, f"the document expands (through its aliases) to more than {MAX_NODES} "
                                       "nodes: refused", ev.start_mark)
            if len(stack) + vdepth > MAX_DEPTH:
                raise YamlReject(here, f"collections nested more than {MAX_DEPTH} deep (through the alias "
                                       f"*{ev.anchor})", ev.start_mark)
        elif t is DocumentStartEvent:
            documents += 1
            if documents > 1:
                raise YamlReject("", "more than one YAML document in the file", ev.start_mark)
            continue
        elif t is StreamEndEvent:
            return root
        else:
            continue  # stream start, document end
        if nodes > MAX_NODES:
            raise YamlReject(_here(stack), f"the document has more than {MAX_NODES} nodes: refused", ev.start_mark)
        # attach the finished value
        if not stack:
            root = value
            continue
        frame = stack[-1]
        container = frame[0]
        frame[6] = max(frame[6], vdepth)
        if type(container) is list:
            container.append(value)
        elif frame[2] is None:  # a key
            if type(value) is not str:
                raise YamlReject(frame[1] or "(top level)",
                                 f"mapping keys must be strings, got {_kind(value)} {_short(value)}", ev.start_mark)
            line = ev.start_mark.line
            if value in frame[3]:
                raise YamlReject(_join(frame[1], value),
                                 f"duplicate key at line {line + 1} (first at line {frame[3][value] + 1})")
            frame[3][value] = line
            frame[2] = value
        else:
            container[frame[2]] = value
            frame[2] = None


def parse_text(text: str):
    """The single YAML document in ``text`` as plain data, by the rules above."""
    get_event = _CParser(text).get_event if _CParser is not None else yaml.SafeLoader(text).get_event
    return parse_events(get_event)


class StrictLoader(yaml.SafeLoader):
    """``yaml.load(text, Loader=StrictLoader)`` with the strict reader's rules (same code path)."""

    def get_single_data(self):
        return parse_events(self.get_event)


# --------------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------------

_KINDS = ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def _not_regular(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "is a directory, not a file"
    for test, what in _KINDS:
        if test(mode):
            return f"is {what}, not a regular file: refused"
    return "is not a regular file: refused"


def read_bytes(source) -> bytes:
    """At most ``MAX_FILE_BYTES + 1`` bytes of a regular file (a path or a package resource).

    Raises:
        FileProblem: with the message for the ``(file)`` field.
    """
    if not isinstance(source, (str, os.PathLike)) and hasattr(source, "read_bytes"):
        try:  # an importlib.resources Traversable that is not a plain path
            return source.read_bytes()[: MAX_FILE_BYTES + 1]
        except OSError as exc:
            raise FileProblem(f"cannot read the file: {exc.strerror or exc}") from None
    path = os.fspath(source)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise FileProblem("no such file") from None
    except OSError as exc:
        raise FileProblem(f"cannot read the file: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise FileProblem(_not_regular(st.st_mode))
    if st.st_size > MAX_FILE_BYTES:
        raise FileProblem(f"larger than {MAX_FILE_BYTES} bytes (1 MiB): refused")
    try:  # non-blocking, and checked again on the open file (it may have been swapped meanwhile)
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except OSError as exc:
        raise FileProblem(f"cannot read the file: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise FileProblem(_not_regular(st.st_mode))
        chunks, left = [], MAX_FILE_BYTES + 1
        while left > 0:
            b = os.read(fd, min(left, 1 << 16))
            if not b:
                break
            chunks.append(b)
            left -= len(b)
        return b"".join(chunks)
    except OSError as exc:
        raise FileProblem(f"cannot read the file: {exc.strerror or exc}") from None
    finally:
        os.close(fd)


def read_document(source) -> tuple[object, str | None, str | None]:
    """``(data, field, problem)``: the parsed document, or None and the problem (field '' for the file)."""
    try:
        data = read_bytes(source)
    except FileProblem as exc:
        return None, "(file)", str(exc)
    if len(data) > MAX_FILE_BYTES:
        return None, "(file)", f"larger than {MAX_FILE_BYTES} bytes (1 MiB): refused"
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        return None, "(file)", f"not valid UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})"
    text = text.removeprefix("\ufeff")
    try:
        doc = parse_text(text)
    except YamlReject as exc:
        return None, exc.field or "(file)", exc.message
    except yaml.reader.ReaderError as exc:
        return None, "(file)", f"not YAML: character {exc.character!r} at position {exc.position} is not allowed"
    except yaml.MarkedYAMLError as exc:
        where = f" (line {exc.problem_mark.line + 1}, column {exc.problem_mark.column + 1})" if exc.problem_mark else ""
        ctx = f" {exc.context}:" if exc.context else ""
        return None, "(file)", f"not valid YAML:{ctx} {exc.problem}{where}"
    except yaml.YAMLError as exc:
        return None, "(file)", f"not valid YAML: {exc}"
    except RecursionError:  # pragma: no cover - the reader is iterative; libyaml caps its own depth
        return None, "(file)", "not valid YAML: nested too deeply"
    if doc is None:
        return None, "(file)", "the file is empty (no YAML document)"
    if not isinstance(doc, dict):
        return None, "(top level)", f"expected a mapping of keys to values, got {_kind(doc)}"
    return doc, None, None
