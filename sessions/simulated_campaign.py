"""A campaign's worth of simulated sessions: dry-run-like scans of strips that each have their own truth.

Run it, then fit every archive at once::

    python sessions/simulated_campaign.py --count 20 --out /tmp/campaign        # 20 archives, ~3 s each
    labstand campaign /tmp/campaign --do fit --out /tmp/campaign/fits.parquet   # one row per archive
    python sessions/simulated_campaign.py --count 4 --points 8 --averages 3 --out /tmp/small   # a quick look

Session ``i`` is the dry run (``sessions/dry_run.toml``: the paper's chirp, H1 from the amplifier monitor)
on ``sessions/rigs/sim.toml`` with the simulated world's truth redrawn from ``--seed`` + ``i``: the
nominal tension (9-12 N), the load cell's offset (so the strip carries another tension than it reads),
the patch's leading edge (16 +- 1.5 mm), both Kelvin-Voigt coefficients (x0.8-1.5) and the actuator
(x0.9-1.2); the session seed (the world's noise) is ``--seed`` + ``i`` too. Every archive records its
full rig configuration, so the truth is in its ``session.json``; ``truths.csv`` beside the archives lists
it for comparison with the fits. The same seed gives the same archives, bit for bit.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from labstand.errors import LabstandError
from labstand.scan import STRIP_LENGTH_M, equally_spaced_points, load_session, make_session, run_session

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

HERE = Path(__file__).resolve().parent
SIM_RIG = HERE / "rigs" / "sim.toml"
DRY_RUN = HERE / "dry_run.toml"


@dataclass(frozen=True)
class Truth:
    """One simulated strip: what its world really is (SI units)."""

    name: str
    seed: int
    tension_nominal_N: float
    load_cell_offset_N: float
    leading_edge_m: float
    strip_kv_damping_Pa_s: float
    patch_kv_damping_Pa_s: float
    actuator_scale: float


def draw_truth(index: int, seed: int, world: Mapping[str, Any]) -> Truth:
    """The truth of session ``index``, drawn around the simulated rig's ``world`` table."""
    rng = np.random.default_rng([seed, index])
    return Truth(name=f"sim_{index + 1:03d}", seed=seed + index,
                 tension_nominal_N=round(float(rng.uniform(9.0, 12.0)), 2),
                 load_cell_offset_N=round(float(rng.normal(0.0, 0.1)), 3),
                 leading_edge_m=round(0.016 + float(rng.uniform(-1.5e-3, 1.5e-3)), 5),
                 strip_kv_damping_Pa_s=float(world["strip_kv_damping_Pa_s"]) * float(rng.uniform(0.8, 1.5)),
                 patch_kv_damping_Pa_s=float(world["patch_kv_damping_Pa_s"]) * float(rng.uniform(0.8, 1.5)),
                 actuator_scale=round(float(rng.uniform(0.9, 1.2)), 4))


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"TOML has no {value}")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)    # a TOML basic string uses JSON's escapes
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def toml_text(data: Mapping[str, Any], prefix: str = "") -> str:
    """``data`` (tables of scalars and lists, as a rig file is) as TOML text."""
    scalars = [f"{k} = {_toml_value(v)}" for k, v in data.items() if not isinstance(v, Mapping)]
    out = ([f"[{prefix}]"] if prefix and scalars else []) + scalars
    text = "\n".join(out) + ("\n\n" if out else "")
    for key, value in data.items():
        if isinstance(value, Mapping):
            text += toml_text(value, f"{prefix}.{key}" if prefix else key)
    return text


def _world_table(rig: dict[str, Any]) -> dict[str, Any]:
    for role, table in rig.items():
        if isinstance(table, dict) and isinstance(table.get("world"), dict):
            return table["world"]
    raise KeyError(f"{SIM_RIG}: no [<role>.world] table")


def rig_for(truth: Truth, base: Mapping[str, Any]) -> dict[str, Any]:
    """The simulated rig with ``truth`` written into its world and load cell."""
    rig = json.loads(json.dumps(base))  # a deep copy of plain data
    world = _world_table(rig)
    world.update({"seed": truth.seed, "leading_edge_m": truth.leading_edge_m,
                  "strip_kv_damping_Pa_s": truth.strip_kv_damping_Pa_s,
                  "patch_kv_damping_Pa_s": truth.patch_kv_damping_Pa_s, "actuator_scale": truth.actuator_scale})
    rig["load_cell"]["offset_N"] = truth.load_cell_offset_N
    return rig


def simulated_archives(out: str | Path, count: int, *, seed: int = 17, points: int = 20, averages: int = 10,
                       progress: bool = False) -> list[Path]:
    """Scan ``count`` simulated strips (see the module docstring) into ``out/<name>``; returns the archives.

    ``points`` and ``averages`` shrink the dry run for a quick look (its 20 and 10 by default). Archives
    that exist already are kept (a re-run adds the missing ones), so the call is cheap to repeat.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    base = tomllib.loads(SIM_RIG.read_text(encoding="utf-8"))
    dry = load_session(DRY_RUN).plan
    plan_of = {}
    archives, rows = [], []
    for index in range(int(count)):
        truth = draw_truth(index, seed, _world_table(base))
        archive = out / truth.name
        rows.append(truth)
        archives.append(archive)
        if (archive / "session.json").is_file():
            continue
        rig_file = out / f".{truth.name}_rig.toml"
        rig_file.write_text(toml_text(rig_for(truth, base)), encoding="utf-8")
        key = (points, averages, truth.tension_nominal_N)
        if key not in plan_of:
            plan_of[key] = replace(dry, x_m=equally_spaced_points(points, STRIP_LENGTH_M),
                                   tensions_N=(truth.tension_nominal_N,),
                                   acquisition=replace(dry.acquisition, averages=int(averages)))
        session = make_session(plan_of[key], rig_file, name=truth.name, seed=truth.seed, output_dir=out)
        run_session(session, out=archive, progress=progress)
        rig_file.unlink()
    with open(out / "truths.csv", "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(Truth.__dataclass_fields__))
        writer.writeheader()
        writer.writerows(t.__dict__ for t in rows)
    return archives


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=20, help="number of sessions (20)")
    parser.add_argument("--out", required=True, help="folder for the archives")
    parser.add_argument("--seed", type=int, default=17, help="seed of the truths and of the sessions (17)")
    parser.add_argument("--points", type=int, default=20, help="scan points per session (20)")
    parser.add_argument("--averages", type=int, default=10, help="bursts per point (10)")
    args = parser.parse_args(argv)
    try:
        archives = simulated_archives(args.out, args.count, seed=args.seed, points=args.points,
                                      averages=args.averages, progress=True)
    except LabstandError as exc:
        print(f"simulated_campaign: {exc}", file=sys.stderr)
        return 1
    print(f"{len(archives)} archives in {args.out} (truths in {Path(args.out) / 'truths.csv'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
