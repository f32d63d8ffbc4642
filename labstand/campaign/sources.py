"""What a campaign runs over: the sources named on the command line, globs and folders expanded.

A source is what ``labstand fit``, ``reprocess`` or ``identify`` reads as one: a session archive (a folder
with ``session.json``), a UFF file (``.uff``/``.unv``), a ``.npz`` of FRFs, a ``.npy``/``.csv`` time-data
file, or a folder of ``.npy``/``.csv`` records (one measurement, as ``labstand reprocess DIR`` reads it).

Expansion, for each name given:

- a glob pattern (``*``, ``?``, ``[``; ``**`` descends) is replaced by what it matches, sorted;
- an archive, or a file, is one source;
- any other folder is searched (recursively, never inside an archive) for archives and for the files of
  :data:`FOLDER_SUFFIXES`; if it holds none of those it is one source itself (a folder of time records).

``.npy`` and ``.csv`` files inside a searched folder are not sources of their own: a folder of them is one
measurement (its records are the averages). Name such a file explicitly to use it alone. Every source is
returned as an absolute path, each once, in a stable order (so a re-run finds the same sources).
"""

from __future__ import annotations

import glob
import os
from collections.abc import Iterable
from pathlib import Path

from labstand.errors import ConfigError

ARCHIVE_MARKER = "session.json"
#: Files a searched folder contributes as sources of their own.
FOLDER_SUFFIXES: tuple[str, ...] = (".uff", ".unv", ".npz")
#: Suffixes of the files a record folder is made of (such a folder is one source).
RECORD_SUFFIXES: tuple[str, ...] = (".npy", ".csv")
_GLOB_CHARS = set("*?[")


def is_archive(path: Path) -> bool:
    return path.is_dir() and (path / ARCHIVE_MARKER).is_file()


def _search(folder: Path) -> list[Path]:
    """Archives and FOLDER_SUFFIXES files below ``folder`` (not descending into archives)."""
    found: list[Path] = []
    for root, dirs, files in os.walk(folder, followlinks=False):
        here = Path(root)
        if (here / ARCHIVE_MARKER).is_file():
            found.append(here)
            dirs[:] = []            # an archive's blocks/ are its own business
            continue
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        found += [here / f for f in sorted(files)
                  if not f.startswith(".") and Path(f).suffix.lower() in FOLDER_SUFFIXES]
    return sorted(found)


def _names(given: str) -> list[Path]:
    if _GLOB_CHARS & set(given):
        matches = sorted(glob.glob(os.path.expanduser(given), recursive=True))
        if not matches:
            raise ConfigError("the pattern matches nothing", key="SOURCES", value=given,
                              allowed="archives, FRF/time-data files, or folders holding them")
        return [Path(m) for m in matches]
    path = Path(given).expanduser()
    if not path.exists():
        raise ConfigError("no such file or folder", key="SOURCES", value=given,
                          allowed="archives, FRF/time-data files, or folders holding them")
    return [path]


def expand_sources(given: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """The sources named by ``given`` (paths, globs, folders), absolute, each once (see the module docstring).

    Raises
    ------
    ConfigError
        A name that does not exist, a pattern that matches nothing, or nothing at all to run.
    """
    out: list[Path] = []
    seen: set[Path] = set()
    for item in given:
        for path in _names(os.fspath(item)):
            path = path.resolve()
            if path.is_dir() and not is_archive(path):
                found = _search(path)
                has_records = any(p.suffix.lower() in RECORD_SUFFIXES for p in path.iterdir() if p.is_file())
                candidates = found if found or not has_records else [path]
                if not candidates:
                    raise ConfigError("the folder holds no archive and no FRF or time-data file", key="SOURCES",
                                      value=os.fspath(item), allowed="archives (folders with session.json), "
                                      f"{', '.join(FOLDER_SUFFIXES + RECORD_SUFFIXES)} files")
            else:
                candidates = [path]
            for candidate in candidates:
                if candidate not in seen:
                    seen.add(candidate)
                    out.append(candidate)
    if not out:
        raise ConfigError("no sources given", key="SOURCES", allowed="one or more archives, files or folders")
    return out
