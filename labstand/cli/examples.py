"""``labstand init DIR``: write the example sessions and rig files into a new lab folder.

The examples are the repository's ``sessions/`` folder, installed as ``labstand.examples`` (so a wheel
carries them): ``sessions/dry_run.toml`` and the other session files, ``sessions/rigs/sim.toml`` and
``lab.toml``, and the scripted sweep ``tension_sweep.py``. Nothing existing is overwritten.
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

from labstand.cli.common import add_command, checked_path, emit_json

EXAMPLES_PACKAGE = "labstand.examples"
#: What is copied, relative to the examples folder.
EXAMPLE_PATTERNS: tuple[str, ...] = ("*.toml", "*.py", "rigs/*.toml")


def examples_folder() -> Path:
    """The installed examples (the repository's sessions/ in an editable install)."""
    from labstand.errors import DataFormatError

    spec = importlib.util.find_spec(EXAMPLES_PACKAGE)
    locations = list(spec.submodule_search_locations or []) if spec is not None else []
    if not locations or not Path(locations[0]).is_dir():
        raise DataFormatError(f"the example sessions ({EXAMPLES_PACKAGE}) are not installed; reinstall labstand")
    return Path(locations[0])


def example_files() -> list[Path]:
    """Every example file, relative to :func:`examples_folder`, sorted."""
    root = examples_folder()
    return sorted({p.relative_to(root) for pattern in EXAMPLE_PATTERNS for p in root.glob(pattern)
                   if p.is_file() and p.name != "__init__.py"})


def write_examples(directory: Path) -> list[Path]:
    """Copy the examples into ``directory/sessions/``; ConfigError (nothing written) if any file exists."""
    from labstand.errors import ConfigError

    root = examples_folder()
    files = example_files()
    targets = [directory / "sessions" / rel for rel in files]
    existing = [t for t in targets if t.exists()]
    if existing:
        raise ConfigError(f"would overwrite {len(existing)} file(s), e.g. {existing[0]}; nothing was written",
                          key="DIR", value=str(directory), allowed="a new or empty folder")
    for rel, target in zip(files, targets):
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes((root / rel).read_bytes())
    return targets


def _init(args: argparse.Namespace) -> int:
    directory = checked_path(args.directory, key="DIR", must_exist=False, kind="dir")
    directory.mkdir(exist_ok=True)
    written = write_examples(directory)
    if args.json:
        emit_json(args, {"directory": str(directory), "files": [str(p) for p in written]})
        return 0
    for path in written:
        print(path)
    print(f"next: cd {directory} && labstand run sessions/dry_run.toml   (the simulated rig)")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(subparsers, "init", help="write the example sessions and rig files into a lab folder",
                    description="Create DIR (its parent must exist) with sessions/: the dry run on the simulated "
                                "rig, the real-rig session, the tension sweep (TOML and Python) and the rig files "
                                "rigs/sim.toml and rigs/lab.toml. Existing files are never overwritten.")
    p.add_argument("directory", metavar="DIR", help="the lab folder to create or fill")
    p.set_defaults(func=_init)
