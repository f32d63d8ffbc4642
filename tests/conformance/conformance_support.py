"""Who the conformance suites run against, and the contract every role shares.

A provider is ``provider(role) -> context manager yielding Subject``. Every suite runs once per entry of
``PROVIDERS``. To add the simulated backend, append ONE line::

    pytest.param(rig_file_provider(ROOT / "sessions" / "rigs" / "sim.toml"), id="sim"),

(optionally ``rig_file_provider(path, drive_level_V=...)`` with a callable reading the simulated world's
amplifier-input voltage, which turns on the 0 V assertions).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))  # tests/ is not a package; the fakes live there

from fakes.bench import FakeBench  # noqa: E402
from labstand.hal import ROLE_PROTOCOLS  # noqa: E402
from labstand.rig import Rig  # noqa: E402


@dataclass
class Subject:
    """The instrument under test and, if the provider can see it, the voltage now at the amplifier input."""

    instrument: Any
    drive_level_V: Callable[[], float] | None = None


def rig_file_provider(path: Path, *, backends: Mapping[str, Any] | None = None,
                      drive_level_V: Callable[[], float] | None = None) -> Callable[[str], Any]:
    """A provider opening one role of a rig file (backends from entry points unless given)."""

    @contextmanager
    def provide(role: str) -> Iterator[Subject]:
        with Rig.open(path, roles=[role], backends=backends) as rig:
            yield Subject(rig.get(role), drive_level_V)

    return provide


def fake_bench_provider(path: Path) -> Callable[[str], Any]:
    """The real drivers of a rig file, each on a responsive fake (a fresh bench per test)."""

    @contextmanager
    def provide(role: str) -> Iterator[Subject]:
        bench = FakeBench()
        with rig_file_provider(path, backends=bench.backends(), drive_level_V=bench.drive_level_V)(role) as s:
            yield s

    return provide


PROVIDERS = [
    pytest.param(fake_bench_provider(ROOT / "sessions" / "rigs" / "lab.toml"), id="lab-drivers-on-fakes"),
    pytest.param(fake_bench_provider(ROOT / "tests" / "conformance" / "alt_rig.toml"), id="alt-drivers-on-fakes"),
    pytest.param(rig_file_provider(ROOT / "sessions" / "rigs" / "sim.toml"), id="sim"),
]


def check_common(role: str, instrument: Any) -> None:
    """What every role promises: its protocol, an identity, a JSON-able state, an idempotent safe state."""
    assert isinstance(instrument, ROLE_PROTOCOLS[role])
    ident = instrument.identify()
    assert isinstance(ident, str) and ident.strip()
    state = instrument.read_state()
    assert isinstance(state, dict)
    json.dumps(state)
    instrument.safe_state()
    instrument.safe_state()
