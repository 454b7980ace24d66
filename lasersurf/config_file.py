"""Writing configuration values back to a TOML file, keeping the rest of it (comments included).

The web view's Adjust page saves its detection, crop and exposure values this way, so that
``lasersurf scan --config FILE`` scans with them. The file is edited with tomlkit (which keeps a
hand-written file's comments and layout), validated by the strict loader before it is written,
and replaced atomically.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping, MutableMapping
from pathlib import Path
from typing import Any

import tomlkit

from lasersurf.config import ConfigError, ScannerConfig, config_from_dict
from lasersurf.fitting.atomic_file import atomic_write

HEADER = "lasersurf configuration (written by lasersurf serve; lasersurf scan --config FILE reads it)"


def save_config(path: str | os.PathLike[str], changes: Mapping[str, Mapping[str, Any]]) -> ScannerConfig:
    """Set ``changes`` (``{table: {key: value}}``; None removes a key) in the TOML file at ``path``.

    A missing file is created. Tables and keys not named are kept as they are.

    Returns
    -------
    ScannerConfig
        The configuration the written file gives.

    Raises
    ------
    ConfigError
        The file is not valid TOML, or the result would not load (nothing is written then).
    """
    path = Path(path)
    if path.exists():
        try:
            doc = tomlkit.parse(path.read_text(encoding="utf-8"))
        except tomlkit.exceptions.ParseError as exc:
            raise ConfigError(f"{path}: not valid TOML ({exc}); nothing was written") from None
    else:
        doc = tomlkit.document()
        doc.add(tomlkit.comment(HEADER))
    for name, values in changes.items():
        table = doc.get(name)
        if table is None:
            table = tomlkit.table()
            doc[name] = table
        elif not isinstance(table, MutableMapping):
            raise ConfigError(f"{path}: [{name}] is not a table; nothing was written")
        for key, value in values.items():
            if value is None:
                if key in table:
                    del table[key]
            else:
                table[key] = list(value) if isinstance(value, tuple) else value
    text = tomlkit.dumps(doc)
    config = config_from_dict(tomllib.loads(text), source=str(path))
    with atomic_write(path, text=True) as fh:
        fh.write(text)
    return config
