"""Turning a user's "source" (a file, several files or a directory) into an ordered file list."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from labstand.errors import DataFormatError

PathLike = str | Path


def _natural_key(path: Path) -> list[object]:
    # measurements_2 before measurements_10, as a person numbering records expects
    return [int(tok) if tok.isdigit() else tok.lower() for tok in re.split(r"(\d+)", path.name)]


def resolve_files(source: PathLike | Sequence[PathLike], suffixes: tuple[str, ...]) -> list[Path]:
    """Files to read, in record order.

    Parameters
    ----------
    source
        A file, a directory (every file in it with one of ``suffixes``, in natural order) or a
        sequence of files (kept in the given order).
    suffixes
        Accepted file name endings, lower case with the dot (e.g. ``('.npy',)``).

    Raises
    ------
    DataFormatError
        If a path does not exist, a directory holds no matching file, or a file has another suffix.
    """
    items = [source] if isinstance(source, (str, Path)) else list(source)
    if not items:
        raise DataFormatError(f"no files given: expected one or more {'/'.join(suffixes)} files or a directory")
    files: list[Path] = []
    for item in items:
        path = Path(item)
        if path.is_dir():
            found = sorted((p for p in path.iterdir() if p.is_file() and p.suffix.lower() in suffixes),
                           key=_natural_key)
            if not found:
                raise DataFormatError(f"{path}: expected {'/'.join(suffixes)} files in this directory, "
                                      "found none")
            files.extend(found)
        elif path.is_file():
            if path.suffix.lower() not in suffixes:
                raise DataFormatError(f"{path}: expected a {'/'.join(suffixes)} file, found suffix "
                                      f"'{path.suffix}'")
            files.append(path)
        else:
            raise DataFormatError(f"{path}: no such file or directory")
    return files
