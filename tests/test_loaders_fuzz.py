"""Property-based fuzzing of the four loaders (issue 11): session files, rig files, external time data and
session archives. Whatever the input, only labstand's typed errors come out, and no example runs past its
time limit. A few hundred examples here; bench/fuzz_loaders.py runs 10^4 with the same strategies."""

from __future__ import annotations

import importlib.util
import logging
import os
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings

from labstand.errors import LabstandError

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    if "fuzz_loaders" not in sys.modules:
        spec = importlib.util.spec_from_file_location("fuzz_loaders", ROOT / "bench" / "fuzz_loaders.py")
        sys.modules["fuzz_loaders"] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules["fuzz_loaders"])
    return sys.modules["fuzz_loaders"]


#: Examples per loader in the suite (300 in all).
EXAMPLES = {"session loader": 90, "rig loader": 90, "time-data readers": 70, "archive reader": 50}


@pytest.fixture(scope="module")
def workspace():
    ws = _bench().Workspace()
    yield ws
    ws.close()


@pytest.mark.skipif(os.name != "posix", reason="the time limit uses SIGALRM")
@pytest.mark.parametrize("name", list(EXAMPLES))
def test_only_typed_errors_and_no_hang(name, workspace):
    fuzz = _bench()

    @settings(max_examples=EXAMPLES[name], deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(fuzz.LOADERS[name](workspace))
    def accepted_or_refused_in_time(case):
        logging.disable(logging.WARNING)   # a damaged point is warned about, once per example
        try:
            with fuzz.time_limit(fuzz.TIME_LIMIT_S):
                case(workspace)
        except LabstandError:
            pass                           # refused with a typed error: what a bad input must get
        finally:
            logging.disable(logging.NOTSET)

    accepted_or_refused_in_time()
