"""Reading a study file: its bytes, its text and its TOML, within the limits of a study file.

A study file is a regular file (a FIFO or device is refused without being read) of at most
:data:`MAX_STUDY_BYTES` bytes, UTF-8 text (a UTF-8 byte-order mark, which some editors write, is
skipped; one of UTF-16 or UTF-32 is named), TOML, whose arrays and tables nest at most
:data:`MAX_NESTING` deep and whose keys have at most :data:`MAX_KEY_PARTS` dotted parts. The
TOML is read by :mod:`tomllib`; the nesting and key limits are checked on what it returns
(:func:`check_limits`).

Two guards come before the parser, because it is what they protect (:func:`guard_parser`): tomllib
recurses once or more per level of nesting (a file of 10^5 nested arrays would end in a
RecursionError) and takes time and memory quadratic in the parts of one key (a key of 40000 parts:
25 s and 6 GB). They are cheap scans of the text for runs of brackets and dotted names, which do
not tell a string from a key and so are set well above the limits; the limits themselves are the
checks of the parsed data.
"""

from __future__ import annotations

import codecs
import os
import re
import stat
import tomllib
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from .values import StudyError

__all__ = ["read_study_text", "parse_toml", "check_limits", "guard_parser", "MAX_STUDY_BYTES", "MAX_NESTING",
           "MAX_KEY_PARTS"]

#: Largest study file read [bytes] (the shipped studies are about 2 kB).
MAX_STUDY_BYTES = 1 << 20
#: Deepest nesting of arrays and tables in a study file (the top-level table not counted).
MAX_NESTING = 16
#: Most dotted parts of one key (``a.b.c`` has three), counted from the top of the file: the
#: tables it is in, by name, and its own (``[a.b]`` then ``c = 1`` is ``a.b.c``).
MAX_KEY_PARTS = 16

#: Deepest run of brackets and braces the parser is given: tomllib takes about three frames a
#: level, so 64 stays far from the recursion limit whatever the caller's stack (a guard, above
#: :data:`MAX_NESTING`: it counts brackets in strings and comments too).
PARSER_NESTING = 64
#: Most dots between words on one line of the text the parser is given (a guard, above
#: :data:`MAX_KEY_PARTS`: a key is on one line, but so may be dotted words in a string).
PARSER_KEY_PARTS = 64

_NESTED = f"arrays or tables nested more than {MAX_NESTING} deep, the limit for a study file"
_LONG_KEY = f"a key with more than {MAX_KEY_PARTS} dotted parts, the limit for a study file"
#: Byte-order marks of the encodings a study file is not in (UTF-32's first: it begins as UTF-16's).
_BYTE_ORDER_MARKS = ((codecs.BOM_UTF32_LE, "UTF-32"), (codecs.BOM_UTF32_BE, "UTF-32"),
                     (codecs.BOM_UTF16_LE, "UTF-16"), (codecs.BOM_UTF16_BE, "UTF-16"))
_BRACKETS = re.compile(r"[\[\]{}]")
#: Dots that are not between the parts of a key: a number's decimal point, and dots with nothing
#: but blanks between them.
_OTHER_DOTS = re.compile(r"(?<![\w.])[+-]?\d[\d_]*\.\d[\d_]*(?:[eE][+-]?\d[\d_]*)?(?![\w.])|\.(?:[ \t]*\.)+")


def read_study_text(path: Path | Traversable) -> str:
    """The text of a study file (a path, or a shipped study's resource), within the size limit."""
    data = _read_bytes(path)
    if data.startswith(codecs.BOM_UTF8):     # some editors start UTF-8 with one; TOML has no place for it
        data = data[len(codecs.BOM_UTF8):]
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        bom = next((name for mark, name in _BYTE_ORDER_MARKS if data.startswith(mark)), None)
        why = f"it starts with the byte-order mark of {bom}; save it as UTF-8" if bom else \
            f"undecodable byte at offset {exc.start}"
        raise StudyError(f"{path}: not a text (UTF-8) study file: {why}") from None


def _read_bytes(path: Path | Traversable) -> bytes:
    """The file's bytes: a regular file of at most MAX_STUDY_BYTES, opened without blocking."""
    too_big = f"{path}: the study file is larger than {MAX_STUDY_BYTES} bytes, the limit for a study"
    if not isinstance(path, Path):                     # a shipped study inside a package
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise StudyError(f"{path}: cannot read study file: {exc.strerror or exc}") from None
        if len(data) > MAX_STUDY_BYTES:
            raise StudyError(too_big)
        return data
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise StudyError(f"{path}: cannot read study file: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = "a folder" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode) else \
                "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a regular file"
            raise StudyError(f"{path}: cannot read study file: it is {kind}, not a file")
        if st.st_size > MAX_STUDY_BYTES:
            raise StudyError(too_big)
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(MAX_STUDY_BYTES + 1)
    except OSError as exc:
        raise StudyError(f"{path}: cannot read study file: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if len(data) > MAX_STUDY_BYTES:
        raise StudyError(too_big)
    return data


def parse_toml(text: str, source: str) -> dict[str, Any]:
    """The TOML of a study file's text, within the nesting and key limits (:func:`check_limits`)."""
    guard_parser(text, source)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{source}: not valid TOML: {exc}") from None
    except RecursionError:              # brackets the guard did not see as nested (strings between)
        raise StudyError(f"{source}: {_NESTED}") from None
    check_limits(raw, source)
    return raw


def guard_parser(text: str, source: str) -> None:
    """Refuse a text the parser would recurse too deeply on or take quadratic time over: brackets
    and braces nested more than :data:`PARSER_NESTING` deep, a line with more than
    :data:`PARSER_KEY_PARTS` dots between words (a key of as many parts). A count of characters in
    the raw text, not a reading of its structure (module notes): strings and comments count too, a
    closing bracket in a string hides an opening one (the parser's RecursionError is then caught)."""
    depth = 0
    for m in _BRACKETS.finditer(text):
        depth = depth + 1 if m.group() in "[{" else max(depth - 1, 0)
        if depth > PARSER_NESTING:
            raise StudyError(f"{source}: {_NESTED}")
    for line in text.split("\n"):          # a key is on one line (TOML's newline), its parts joined by dots
        if line.count(".") > PARSER_KEY_PARTS and _OTHER_DOTS.sub("", line).count(".") > PARSER_KEY_PARTS:
            raise StudyError(f"{source}: {_LONG_KEY}")


def check_limits(raw: dict[str, Any], source: str) -> None:
    """Refuse parsed TOML whose arrays and tables nest more than :data:`MAX_NESTING` deep (the
    top-level table not counted) or with a key of more than :data:`MAX_KEY_PARTS` parts (a dotted
    key is tables in tables: ``a.b.c = 1`` is ``{"a": {"b": {"c": 1}}}``). Without recursion."""
    stack: list[tuple[Any, int, int]] = [(raw, 0, 0)]        # (a table or array, its depth, its key's parts)
    while stack:
        node, depth, parts = stack.pop()
        table = isinstance(node, dict)
        if table and node and parts + 1 > MAX_KEY_PARTS:     # a table's keys: a dotted key's, first
            raise StudyError(f"{source}: {_LONG_KEY}")
        for value in node.values() if table else node:
            if isinstance(value, (dict, list)):
                if depth + 1 > MAX_NESTING:
                    raise StudyError(f"{source}: {_NESTED}")
                stack.append((value, depth + 1, parts + table))
