"""Reading a TOML file (a configuration, a plan, a rig model) within stated limits.

Like :mod:`lasersurf.loader`, a foundation the stages may import (it imports only the standard
library). Every problem is one line naming the file and what was expected; the tables then go to
the strict loader, which checks each value. The limits:

- a regular file (not a FIFO or device, which would block or never end) of at most
  :data:`MAX_TOML_BYTES`;
- UTF-8 text, as TOML requires (a UTF-8 byte-order mark is skipped; UTF-16 and UTF-32 ones are
  named, with how to fix the file);
- arrays and inline tables nested at most :data:`MAX_TOML_DEPTH` deep (Python's TOML parser
  recurses and would fail with RecursionError);
- numbers of at most :data:`MAX_TOML_NUMBER_CHARS` characters (Python refuses integers of more
  than 4300 digits with a ValueError; nothing the program reads needs more than 20).
"""

from __future__ import annotations

import os
import re
import stat
import tomllib
from pathlib import Path
from typing import Any

MAX_TOML_BYTES = 1 << 20
"""Size of a TOML file, bytes (the shipped configurations are ~1 kB, a rig model ~1 kB)."""

MAX_TOML_DEPTH = 32
"""Nesting of arrays and inline tables."""

MAX_TOML_NUMBER_CHARS = 40
"""Characters of one number (a float's repr has at most 24)."""

_BOMS = ((b"\xff\xfe\x00\x00", "UTF-32"), (b"\x00\x00\xfe\xff", "UTF-32"), (b"\xff\xfe", "UTF-16"),
         (b"\xfe\xff", "UTF-16"))
_STRINGS_AND_COMMENTS = re.compile(r'"""[\s\S]*?"""|\'\'\'[\s\S]*?\'\'\'|"(?:[^"\\\n]|\\.)*"|\'[^\'\n]*\'|#[^\n]*')
_LONG_NUMBER = re.compile(r"(?:=|,|\[)\s*([+-]?[0-9][0-9A-Za-z_.+-]{%d,})" % MAX_TOML_NUMBER_CHARS)


def read_toml(path: str | os.PathLike[str], *, error: type[Exception], what: str = "TOML file") -> dict[str, Any]:
    """The tables of a TOML file, within the limits of this module.

    Parameters
    ----------
    path : path-like
        The file.
    error : exception type
        Raised, with one line naming the file, for every problem.
    what : str
        What the file is, for messages ("configuration file", "rig model").
    """
    source = str(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError:
        raise error(f"{source}: cannot read: no such {what}") from None
    except OSError as exc:
        raise error(f"{source}: cannot read the {what}: {exc.strerror or exc}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise error(f"{source}: not a regular file (a directory, FIFO or device); expected a {what}")
        if info.st_size > MAX_TOML_BYTES:
            raise error(f"{source}: {info.st_size} bytes; the limit of a {what} is {MAX_TOML_BYTES} bytes")
        data = os.read(fd, MAX_TOML_BYTES + 1)
    finally:
        os.close(fd)
    if len(data) > MAX_TOML_BYTES:
        raise error(f"{source}: more than {MAX_TOML_BYTES} bytes; the limit of a {what} is {MAX_TOML_BYTES} bytes")
    for bom, name in _BOMS:
        if data.startswith(bom):
            raise error(f"{source}: the {what} is {name} text (it starts with a {name} byte-order mark); TOML files "
                        "are UTF-8: save it as UTF-8")
    try:
        text = data.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise error(f"{source}: line {line}: not UTF-8 text (byte {data[exc.start]:#04x}); TOML files are UTF-8") \
            from None
    return parse_toml(text, source=source, error=error)


def parse_toml(text: str, *, source: str, error: type[Exception]) -> dict[str, Any]:
    """Parse TOML text within the nesting and number limits; errors name ``source``."""
    bare = _STRINGS_AND_COMMENTS.sub('""', text)
    depth = deepest = 0
    for char in re.findall(r"[\[\]{}]", bare):
        depth += 1 if char in "[{" else -1
        deepest = max(deepest, depth)
    if deepest > MAX_TOML_DEPTH:
        raise error(f"{source}: arrays and tables nested {deepest} deep; the limit is {MAX_TOML_DEPTH}")
    long = _LONG_NUMBER.search(bare)
    if long:
        line = bare[: long.start(1)].count("\n") + 1
        raise error(f"{source}: line {line}: a number of {len(long.group(1))} characters; the limit is "
                    f"{MAX_TOML_NUMBER_CHARS}")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{source}: not valid TOML ({exc})") from None
    except (ValueError, RecursionError) as exc:  # beyond what the checks above foresee
        raise error(f"{source}: not a TOML document this program can read ({type(exc).__name__}: {exc})") from None
