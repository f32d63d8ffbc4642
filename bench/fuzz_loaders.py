"""Fuzz the four loaders with hypothesis: only labstand's typed errors may come out, and nothing may hang.

The loaders: session files (parsed mappings and raw bytes), rig files (the same), external time data
(.npy, CSV, UFF 58) and session archives (session.json, the journal, point files: flipped bytes and
wrong attributes). Every input is either accepted or refused with a :class:`labstand.errors.LabstandError`
(ConfigError, DataFormatError, ArchiveError …); any other exception, or an example running past its time
limit, is a finding.

    .venv/bin/python bench/fuzz_loaders.py                 # 10 000 examples, 2 500 per loader
    .venv/bin/python bench/fuzz_loaders.py --examples 400

tests/test_loaders_fuzz.py runs the same strategies with a few hundred examples in the suite.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import io
import json
import random
import shutil
import signal
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
SIM_RIG = ROOT / "sessions" / "rigs" / "sim.toml"
LAB_RIG = ROOT / "sessions" / "rigs" / "lab.toml"
DRY_RUN = ROOT / "sessions" / "dry_run.toml"
#: Longest any one example may take, s: far above the slowest legitimate one.
TIME_LIMIT_S = 20.0


class Hang(Exception):
    """An example ran past its time limit."""


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    """Raise :class:`Hang` in the main thread after ``seconds`` (SIGALRM; no limit elsewhere)."""
    if not hasattr(signal, "setitimer"):  # pragma: no cover - Windows
        yield
        return

    def expired(signum, frame):  # noqa: ARG001
        raise Hang(f"no result after {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, expired)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


# ------------------------------------------------------------------------------------------ values
#: Anything a TOML or JSON file (or a Python caller) can put where a value goes.
SCALARS = st.one_of(
    st.integers(min_value=-2 ** 70, max_value=2 ** 70), st.integers(min_value=-5, max_value=25),
    st.floats(allow_nan=True, allow_infinity=True), st.floats(min_value=1e-9, max_value=1e7),
    st.booleans(), st.text(max_size=40), st.text(max_size=600), st.just("\0"), st.none(),
    st.sampled_from(["loop://", "socket://192.0.2.1:1", "spy://loop://?file=/tmp/x", "@py", "/usr/lib/x.so",
                     "rectangular", "hann", "log", "linear", "../../etc", "x" * 300]))
VALUES = st.one_of(SCALARS, st.lists(SCALARS, max_size=12), st.dictionaries(st.text(max_size=8), SCALARS,
                                                                            max_size=4))


def _toml_tables(path: Path) -> dict[str, Any]:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib

    return tomllib.loads(path.read_text(encoding="utf-8"))


def _override(base: dict[str, Any], edits: list[tuple[list[str], Any]]) -> dict[str, Any]:
    """``base`` (deep-copied) with each (key path, value) set; a path may end in a new key."""
    data = json.loads(json.dumps(base))
    for path, value in edits:
        node: Any = data
        for key in path[:-1]:
            if not isinstance(node, dict):
                break
            node = node.setdefault(key, {})
        if isinstance(node, dict):
            node[path[-1]] = value
    return data


def _key_paths(data: Any, prefix: tuple[str, ...] = ()) -> list[list[str]]:
    out = []
    if isinstance(data, dict):
        for key, value in data.items():
            out.append([*prefix, key])
            out += _key_paths(value, (*prefix, key))
    return out


def _edits(base: dict[str, Any]) -> st.SearchStrategy:
    known = _key_paths(base)
    path = st.one_of(st.sampled_from(known), st.lists(st.text(max_size=6), min_size=1, max_size=3),
                     st.sampled_from(known).flatmap(lambda p: st.text(max_size=6).map(lambda k: [*p[:-1], k])))
    return st.lists(st.tuples(path, VALUES), max_size=5)


def _mutated_bytes(raw: bytes) -> st.SearchStrategy:
    """``raw`` with bytes flipped, inserted, deleted or the file cut short."""
    def mutate(ops: list[tuple[str, int, int]]) -> bytes:
        data = bytearray(raw)
        for kind, where, byte in ops:
            if not data:
                break
            k = where % len(data)
            if kind == "flip":
                data[k] ^= 1 << (byte % 8)
            elif kind == "set":
                data[k] = byte
            elif kind == "insert":
                data[k:k] = bytes([byte]) * (1 + byte % 7)
            elif kind == "delete":
                del data[k:k + 1 + byte % 13]
            else:
                del data[k:]
        return bytes(data)

    op = st.tuples(st.sampled_from(["flip", "set", "insert", "delete", "cut"]), st.integers(0, 2 ** 31),
                   st.integers(0, 255))
    return st.lists(op, min_size=1, max_size=8).map(mutate)


# ------------------------------------------------------------------------------------------ loaders
class Workspace:
    """Temporary files the examples write (one folder per run) and the valid inputs they mutate."""

    def __init__(self) -> None:
        self.root = Path(tempfile.mkdtemp(prefix="labstand_fuzz_"))
        self._count = 0
        self.base_archive = self.root / "base_archive"
        make_base_archive(self.base_archive)
        self.npy = _npy_bytes()
        self.csv = _csv_bytes()
        self.uff = _uff_bytes(self.root / "base.uff")

    def fresh(self, name: str) -> Path:
        self._count += 1
        folder = self.root / f"ex{self._count}"
        folder.mkdir()
        return folder / name

    def clean(self) -> None:
        for child in self.root.iterdir():
            if child.name.startswith("ex"):
                shutil.rmtree(child, ignore_errors=True)

    def close(self) -> None:
        shutil.rmtree(self.root, ignore_errors=True)


def session_cases(ws: Workspace) -> st.SearchStrategy:
    from labstand.scan.session import session_from_mapping, load_session

    base = _toml_tables(DRY_RUN)
    base["session"]["rig"] = str(SIM_RIG)

    def from_mapping(edits):
        return lambda ws: session_from_mapping(_override(base, edits), file=ws.fresh("session.toml"),
                                               base_dir=ROOT / "sessions")

    def from_bytes(raw):
        def case(ws):
            path = ws.fresh("session.toml")
            path.write_bytes(raw)
            return load_session(path)
        return case

    text = DRY_RUN.read_bytes().replace(b'"rigs/sim.toml"', f'"{SIM_RIG.as_posix()}"'.encode())
    return st.one_of(_edits(base).map(from_mapping), _mutated_bytes(text).map(from_bytes),
                     st.dictionaries(st.text(max_size=10), VALUES, max_size=4).map(
                         lambda data: (lambda ws: session_from_mapping(data, file="fuzz.toml"))))


def rig_cases(ws: Workspace) -> st.SearchStrategy:
    from labstand.rig import load_rig, validate_rig

    bases = [_toml_tables(SIM_RIG), _toml_tables(LAB_RIG)]

    def from_mapping(pair):
        which, edits = pair
        return lambda ws: validate_rig(_override(bases[which], edits), path=ws.fresh("rig.toml"))

    def from_bytes(raw):
        def case(ws):
            path = ws.fresh("rig.toml")
            path.write_bytes(raw)
            return load_rig(path)
        return case

    edits = st.integers(0, 1).flatmap(lambda i: _edits(bases[i]).map(lambda e: (i, e)))
    return st.one_of(edits.map(from_mapping), st.sampled_from([SIM_RIG, LAB_RIG]).flatmap(
        lambda p: _mutated_bytes(p.read_bytes())).map(from_bytes))


def _npy_bytes() -> bytes:
    t = np.arange(256) / 256.0
    buffer = io.BytesIO()
    np.save(buffer, np.vstack([t, np.sin(2 * np.pi * 10 * t), np.cos(2 * np.pi * 10 * t)]))
    return buffer.getvalue()


def _csv_bytes() -> bytes:
    t = np.arange(128) / 128.0
    rows = ["# fuzz", "time [s],record,drive [V],velocity [m/s]"]
    rows += [f"{ti:.6f},{i // 64},{np.sin(9 * ti):.6g},{np.cos(9 * ti):.6g}" for i, ti in enumerate(t)]
    return ("\n".join(rows) + "\n").encode()


def _uff_bytes(path: Path) -> bytes:
    import pyuff

    t = np.arange(128) / 128.0
    units = dict(abscissa_len_unit_exp=0, abscissa_force_unit_exp=0, abscissa_temp_unit_exp=0,
                 ordinate_len_unit_exp=1, ordinate_force_unit_exp=0, ordinate_temp_unit_exp=0,
                 orddenom_spec_data_type=0, orddenom_len_unit_exp=0, orddenom_force_unit_exp=0,
                 orddenom_temp_unit_exp=0, orddenom_axis_units_lab="NONE", z_axis_spec_data_type=0,
                 z_axis_len_unit_exp=0, z_axis_force_unit_exp=0, z_axis_temp_unit_exp=0, z_axis_axis_units_lab="NONE")
    sets = [pyuff.prepare_58(binary=b, func_type=1, ver_num=0, load_case_id=0, rsp_node=1, rsp_dir=3, ref_node=1,
                             ref_dir=3, id1=f"ch{b}", id2="fuzz", id3="fuzz", id4="fuzz", id5="fuzz",
                             rsp_ent_name=f"p{b}", ref_ent_name="ref", data=np.sin(7 * t + b), x=t,
                             abscissa_spacing=1, abscissa_min=0.0, abscissa_inc=float(t[1]), z_axis_value=0.0,
                             abscissa_spec_data_type=17, ordinate_spec_data_type=12,
                             ordinate_axis_units_lab="m/s2", abscissa_axis_units_lab="s", **units) for b in (0, 1)]
    pyuff.UFF(str(path)).write_sets(sets, mode="overwrite")
    return path.read_bytes()


def timedata_cases(ws: Workspace) -> st.SearchStrategy:
    from labstand.io import read_csv_records, read_npy_records, read_uff_time

    def reader(suffix: str, read: Callable[[Path], Any]):
        def make(raw: bytes):
            def case(ws):
                path = ws.fresh(f"data{suffix}")
                path.write_bytes(raw)
                return read(path)
            return case
        return make

    def npy_header(text: str):
        def case(ws):
            header = text.encode("latin1", "replace")
            raw = b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header + bytes(64)
            path = ws.fresh("data.npy")
            path.write_bytes(raw)
            return read_npy_records(path)
        return case

    shapes = st.lists(st.integers(-3, 2 ** 62), max_size=4).map(lambda s: "(" + ", ".join(map(str, s)) + ",)")
    header = st.one_of(st.text(max_size=120), st.builds(
        lambda d, s: f"{{'descr': '{d}', 'fortran_order': False, 'shape': {s}, }}",
        st.sampled_from(["<f8", "<i4", "|O", "<c16", "V8", "<f8)", "S3"]), shapes))
    return st.one_of(
        _mutated_bytes(ws.npy).map(reader(".npy", read_npy_records)), header.map(npy_header),
        _mutated_bytes(ws.csv).map(reader(".csv", read_csv_records)),
        st.text(max_size=400).map(lambda t: t.encode("utf-8", "surrogatepass")).map(reader(".csv", read_csv_records)),
        _mutated_bytes(ws.uff).map(reader(".uff", read_uff_time)))


def make_base_archive(directory: Path) -> None:
    """A small valid archive: two points of one block, small raw bursts."""
    from labstand.archive import ArchivePlan, Attempt, BurstData, FrfData, PointRecord, SessionArchive

    rng = np.random.default_rng(0)
    plan = ArchivePlan(x_m=(0.05, 0.1, 0.15), tensions_N=(10.5,), details={"averages": 2})
    with SessionArchive.create(directory, session_config={"fuzz": True}, rig_config={"amplifier": {"gain": 50.0}},
                               seed=1, simulated=True, identities={"daq": "fuzz"}, plan=plan) as archive:
        for index in (0, 1):
            t0 = _dt.datetime.now(_dt.timezone.utc)
            f = np.arange(33) * 4.0
            frf = FrfData(f_Hz=f, H1=rng.normal(size=33) + 1j, H2=rng.normal(size=33) + 1j,
                          coherence=np.clip(rng.random(33), 0, 1), reference="amplifier_input_V")
            bursts = BurstData(fs_Hz=256.0, drive_command_V=rng.normal(size=(2, 64)),
                               drive_monitor_V=rng.normal(size=(2, 64)), velocity_m_s=rng.normal(size=(2, 64)),
                               overrange=(False, False))
            attempt = Attempt(bursts=bursts, frf=frf, passed=True, reason="", min_coherence=0.9,
                              tension_before_N=10.5, tension_after_N=10.51, vibrometer_range_m_s_per_V=0.005,
                              started_utc=t0, finished_utc=t0, quality={"window": "rectangular"})
            archive.write_point(PointRecord(block="T10p50N", tension_nominal_N=10.5, point_index=index,
                                            x_m=plan.x_m[index], status="ok", reason="", attempts=[attempt]))


def _read_everything(directory: Path) -> None:
    from labstand.archive import SessionArchive
    from labstand.errors import LabstandError

    archive = SessionArchive.open(directory)
    for block in archive.blocks():
        archive.point_summaries(block)
        archive.point_frfs(block, include_failed=True)
        archive.points(block)
        with contextlib.suppress(LabstandError):
            archive.frf_matrix(block)
    archive.events()
    _ = archive.status, archive.damaged_points()
    SessionArchive.resume(directory).close()


def archive_cases(ws: Workspace) -> st.SearchStrategy:
    import h5py

    def copy(ws) -> Path:
        target = ws.fresh("archive")
        shutil.copytree(ws.base_archive, target)
        return target

    def session_json(edits):
        def case(ws):
            directory = copy(ws)
            path = directory / "session.json"
            path.write_text(json.dumps(_override(json.loads(path.read_text()), edits)))
            _read_everything(directory)
        return case

    def damaged(pair):
        name, ops_seed = pair

        def case(ws):
            directory = copy(ws)
            path = directory / name
            raw = path.read_bytes()
            rnd = random.Random(ops_seed)
            data = bytearray(raw)
            for _ in range(rnd.randint(1, 6)):
                data[rnd.randrange(len(data))] ^= 1 << rnd.randrange(8)
            if rnd.random() < 0.2:
                del data[rnd.randrange(len(data)):]
            path.write_bytes(bytes(data))
            _read_everything(directory)
        return case

    def attributes(pair):
        edits, unverified = pair

        def case(ws):
            directory = copy(ws)
            point = directory / "blocks" / "T10p50N" / "point_001.h5"
            with h5py.File(point, "r+") as f:
                for (where, name), value in edits:
                    obj = f[where] if where in f else f
                    if value is None:
                        if name in obj.attrs:
                            del obj.attrs[name]
                    else:
                        obj.attrs[name] = value
            if unverified:  # an archive from before journalled digests: the attributes themselves are read
                journal = directory / "events.jsonl"
                lines = [json.loads(x) for x in journal.read_text().splitlines()]
                journal.write_text("".join(json.dumps({k: v for k, v in e.items() if k != "sha256"}) + "\n"
                                           for e in lines))
            _read_everything(directory)
        return case

    names = ["format", "block", "point_index", "x_m", "status", "reason", "retries", "n_attempts",
             "selected_attempt", "min_coherence", "tension_before_N", "started_utc", "has_frf", "fs_Hz",
             "quality_json", "reference", "passed"]
    attr_value = st.one_of(st.none(), st.integers(-2 ** 40, 2 ** 40), st.floats(allow_nan=True),
                           st.text(max_size=20).filter(lambda s: "\0" not in s), st.booleans(),
                           st.sampled_from(["ok", "failed", "T10p50N", "labstand-point/1", "{}", "[1"]))
    where = st.sampled_from(["/", "attempts/000", "attempts/000/frf"])
    attr_edits = st.lists(st.tuples(st.tuples(where, st.sampled_from(names)), attr_value), min_size=1, max_size=4)
    files = st.sampled_from(["session.json", "events.jsonl", "blocks/T10p50N/point_000.h5",
                             "blocks/T10p50N/point_001.h5"])
    session_keys = _edits(json.loads((ws.base_archive / "session.json").read_text()))
    return st.one_of(session_keys.map(session_json), st.tuples(files, st.integers(0, 2 ** 32)).map(damaged),
                     st.tuples(attr_edits, st.booleans()).map(attributes))


#: Each loader's strategy of cases; a case is ``case(workspace)`` and either returns or raises.
LOADERS: dict[str, Callable[[Workspace], st.SearchStrategy]] = {
    "session loader": session_cases, "rig loader": rig_cases, "time-data readers": timedata_cases,
    "archive reader": archive_cases,
}


def outcome(case: Callable[[Workspace], Any], ws: Workspace, limit_s: float = TIME_LIMIT_S) -> str:
    """'accepted', 'refused' (a LabstandError), 'hang', or 'untyped <Exception>: message'."""
    from labstand.errors import LabstandError

    try:
        with time_limit(limit_s):
            case(ws)
    except LabstandError:
        return "refused"
    except Hang:
        return "hang"
    except Exception as exc:  # noqa: BLE001 - what this script counts
        return f"untyped {type(exc).__name__}: {str(exc)[:160]}"
    return "accepted"


def fuzz(name: str, examples: int, ws: Workspace, seed: int = 0) -> Counter:
    """Run ``examples`` hypothesis examples of one loader; count the outcomes."""
    counts: Counter = Counter()

    @settings(max_examples=examples, deadline=None, database=None, derandomize=False, print_blob=False,
              suppress_health_check=list(HealthCheck), phases=("generate",))
    @given(LOADERS[name](ws))
    def one(case):
        counts[outcome(case, ws)] += 1
        if sum(counts.values()) % 200 == 0:
            ws.clean()

    import logging

    logging.disable(logging.WARNING)   # damaged points are warned about; thousands of lines help nobody
    try:
        one()
    finally:
        logging.disable(logging.NOTSET)
    return counts


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=10_000, help="total examples, split over the loaders")
    args = parser.parse_args()
    ws = Workspace()
    per = max(1, args.examples // len(LOADERS))
    bad = 0
    total = Counter()
    try:
        for name in LOADERS:
            t0 = time.monotonic()
            counts = fuzz(name, per, ws)
            total.update(counts)
            untyped = {k: v for k, v in counts.items() if k.startswith("untyped")}
            print(f"{name:18s} {sum(counts.values()):6d} examples in {time.monotonic() - t0:6.1f} s: "
                  f"{counts['accepted']} accepted, {counts['refused']} refused with a typed error, "
                  f"{sum(untyped.values())} other exceptions, {counts['hang']} hangs")
            for kind, n in sorted(untyped.items(), key=lambda kv: -kv[1]):
                print(f"    {n:5d} x {kind}")
            bad += sum(untyped.values()) + counts["hang"]
    finally:
        ws.close()
    n = sum(total.values())
    print(f"total {n} examples: {n - bad} accepted or refused with a typed error; {bad} other exceptions or hangs")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
