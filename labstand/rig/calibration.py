"""Writing a calibration value back into a rig file, keeping everything else of it as it was.

The file is edited with tomlkit (comments, order and layout survive), the result is validated like
any rig file before it replaces the old one, and the replacement is atomic: a failure leaves the old
file untouched.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from labstand.errors import ConfigError
from labstand.rig.loader import read_toml, tomllib, validate_rig


def set_rig_value(path: str | Path, table: tuple[str, ...], key: str, value: float, *,
                  backends: Mapping[str, Callable[..., Any]] | None = None) -> float | None:
    """Set ``[table...] key = value`` in the rig file at ``path``; return the previous value (or None).

    Raises
    ------
    ConfigError
        The file is not a valid rig file before or after the change (it is then left as it was).
    """
    import tomlkit

    p = Path(path)
    read_toml(p, "rig file")                       # readable, valid TOML: the same errors as loading it
    document = tomlkit.parse(p.read_text(encoding="utf-8"))
    node: Any = document
    for i, name in enumerate(table):
        if name not in node:
            if i == 0:
                raise ConfigError("no such table in the rig file", file=str(p), key=name)
            node[name] = tomlkit.table()
        node = node[name]
        if not isinstance(node, Mapping):
            raise ConfigError("must be a table", file=str(p), key=".".join(table[:i + 1]))
    previous = node.get(key)
    node[key] = float(value)
    text = tomlkit.dumps(document)
    validate_rig(tomllib.loads(text), path=p, backends=backends)    # read back as any rig file is
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, p.stat().st_mode & 0o7777)
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return None if previous is None else float(previous)
