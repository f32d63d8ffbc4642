"""Start-up time of the command line: ``labstand --version`` against ``python -c pass`` in the same run.

Target: ``labstand --version`` <= 0.25 s. Both are fresh interpreters, timed best-of-N wall clock; the
difference is what labstand itself costs (building the parser imports no command's room). Also times
``labstand table2 --help``, which imports the model command's module but not the model.

    .venv/bin/python bench/bench_startup.py
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from _timing import best_of

TARGET_S = 0.25
REPEATS = 15


def started(argv: list[str]) -> float:
    """Best-of wall time of a fresh process running ``argv`` [s]."""
    return best_of(lambda: subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
                   REPEATS)


def main() -> int:
    python = sys.executable
    script = Path(python).with_name("labstand")          # the console script a user runs
    labstand = [str(script)] if script.is_file() else [python, "-m", "labstand.cli"]
    bare = started([python, "-c", "pass"])
    version = started([*labstand, "--version"])
    help_ = started([*labstand, "table2", "--help"])
    print(f"python -c pass               {bare * 1e3:7.1f} ms")
    print(f"labstand --version           {version * 1e3:7.1f} ms  (labstand's own: {(version - bare) * 1e3:.1f} ms; "
          f"target <= {TARGET_S * 1e3:.0f} ms: {'met' if version <= TARGET_S else 'NOT met'})")
    print(f"labstand table2 --help       {help_ * 1e3:7.1f} ms")
    print(f"ratio --version / python     {version / bare:7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
