"""kill -9 a real `labstand run` at random instants, resume every time, and check that nothing was lost.

Each round starts ``labstand run SESSION --resume DIR`` (``--out DIR`` while DIR does not exist yet) on
the simulated rig and kills it with SIGKILL: the first run of an archive the instant its folder appears
(so the kill lands while the archive is being created, before or just after session.json), the others
after a random delay.
After every kill the archive must be resumable, and every point file that existed is kept bit-identical
(SHA-256) to the end. A session that completes is replaced by a fresh one so that every round kills.

    .venv/bin/python bench/kill_resume.py            # 30 kills (about 3 minutes on an idle 2-core machine)
    .venv/bin/python bench/kill_resume.py --kills 5

Prints one line per kill and a summary; exit code 1 if any archive was not resumable or lost a point.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import random
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SIM_RIG = ROOT / "sessions" / "rigs" / "sim.toml"


def write_session(path: Path, *, count: int = 6, averages: int = 2, record_s: float = 1.0) -> Path:
    """A short session on the simulated rig (one block, few bursts)."""
    path.write_text(f"""[session]
name = "kill"
rig = "{SIM_RIG.as_posix()}"
seed = 3
[points]
count = {count}
[tension]
nominal_N = 10.5
settle_s = 1.0
[acquisition]
record_s = {record_s}
averages = {averages}
[quality]
min_coherence = 0.5
max_retries = 1
""")
    return path


def point_digests(archive: Path) -> dict[str, str]:
    """SHA-256 of every finished point file (temporary files excluded)."""
    return {str(p.relative_to(archive)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted((archive / "blocks").rglob("point_*.h5"))} if (archive / "blocks").is_dir() else {}


def phase_of(archive: Path) -> str:
    """Where the killed run was, judged from what it left."""
    from labstand.archive.session import is_half_created

    if not archive.exists():
        return "before the archive folder"
    if is_half_created(archive):
        return "before session.json"
    n = len(point_digests(archive))
    return "after session.json, before any point" if n == 0 else "mid-scan"


def start(session: Path, archive: Path, *, extra: tuple[str, ...] = ()) -> subprocess.Popen:
    where = ("--resume", str(archive)) if archive.exists() else ("--out", str(archive))
    return subprocess.Popen([sys.executable, "-m", "labstand.cli", "run", str(session), *where, "--quiet",
                             "--no-report", *extra], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def scan_duration_s(archive: Path) -> float:
    """From the first to the last journal event of a finished archive, s."""
    import datetime as dt
    import json

    times = [dt.datetime.fromisoformat(json.loads(line)["time_utc"])
             for line in (archive / "events.jsonl").read_text().splitlines() if line.strip()]
    return (times[-1] - times[0]).total_seconds()


def wait_for_new_event(proc: subprocess.Popen, archive: Path, deadline_s: float = 120.0) -> None:
    """Until this run writes its first journal line (its archive is created or resumed)."""
    journal = archive / "events.jsonl"
    before = journal.read_bytes().count(b"\n") if journal.exists() else 0
    end = time.monotonic() + deadline_s
    while proc.poll() is None and time.monotonic() < end:
        if journal.exists() and journal.read_bytes().count(b"\n") > before:
            return
        time.sleep(0.005)


def kill_when_folder_appears(proc: subprocess.Popen, archive: Path, deadline_s: float = 120.0) -> None:
    end = time.monotonic() + deadline_s
    while not archive.exists() and proc.poll() is None and time.monotonic() < end:
        pass                                         # busy-wait: the creation window is milliseconds
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)


@dataclass
class Outcome:
    kills: int = 0
    phases: Counter = field(default_factory=Counter)
    resumes_failed: list[str] = field(default_factory=list)
    points_lost: list[str] = field(default_factory=list)
    archives_completed: int = 0
    finished_points_checked: int = 0


def run(kills: int, work: Path, *, seed: int = 1, max_delay_s: float | None = None, log=print) -> Outcome:
    """Kill ``kills`` runs, resuming each time, and return what happened. The first run of every archive is
    killed the instant its folder appears; the others after a random delay up to ``max_delay_s`` (default:
    the duration of one uninterrupted run, measured first)."""
    rng = random.Random(seed)
    work.mkdir(parents=True, exist_ok=True)
    session = write_session(work / "kill.toml")
    outcome = Outcome()
    t0 = time.monotonic()
    reference = start(session, work / "reference")
    if reference.wait(timeout=600) != 0:
        raise RuntimeError(f"the uninterrupted reference run failed: {reference.stderr.read().decode()}")
    whole_s = time.monotonic() - t0
    scan_s = scan_duration_s(work / "reference")
    max_delay_s = whole_s if max_delay_s is None else max_delay_s
    log(f"one uninterrupted run takes {whole_s:.1f} s, {scan_s:.1f} s of it scanning")
    n_archive = 0
    archive = work / f"arch{n_archive}"
    kept: dict[str, str] = {}
    while outcome.kills < kills:
        early = not archive.exists()
        proc = start(session, archive)
        if early:
            kill_when_folder_appears(proc, archive)
        else:
            # a third anywhere in the run (start-up included), the rest while it scans
            if rng.random() < 1 / 3:
                delay = rng.uniform(0.0, max_delay_s)
            else:
                wait_for_new_event(proc, archive)
                delay = rng.uniform(0.0, 1.1 * scan_s)
            try:
                proc.wait(timeout=delay)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGKILL)
        _, err = proc.communicate(timeout=120)
        if proc.returncode == -signal.SIGKILL:
            outcome.kills += 1
            phase = phase_of(archive)
            outcome.phases[phase] += 1
            now = point_digests(archive)
            lost = [name for name, digest in kept.items() if now.get(name) != digest]
            outcome.points_lost += [f"{archive.name}/{name}" for name in lost]
            kept.update(now)
            log(f"kill {outcome.kills:2d} ({'folder' if early else 'random'}): {phase}, {len(now)} finished "
                f"point(s) in {archive.name}" + (f"; LOST {lost}" if lost else ""))
            continue
        if proc.returncode != 0:
            outcome.resumes_failed.append(f"{archive.name}: exit {proc.returncode}: "
                                          f"{err.decode(errors='replace').strip()[-300:]}")
            log(f"resume FAILED: {outcome.resumes_failed[-1]}")
            break
        # the run completed: check its points against every digest seen, then start a fresh archive
        final = point_digests(archive)
        lost = [name for name, digest in kept.items() if final.get(name) != digest]
        outcome.points_lost += [f"{archive.name}/{name}" for name in lost]
        outcome.finished_points_checked += len(kept)
        outcome.archives_completed += 1
        log(f"{archive.name} complete: {len(final)} points, {len(kept)} kept across kills"
            + (f"; LOST {lost}" if lost else ""))
        n_archive += 1
        archive, kept = work / f"arch{n_archive}", {}
    # finish the last archive without a kill
    if archive.exists() and not outcome.resumes_failed:
        proc = start(session, archive)
        _, err = proc.communicate(timeout=300)
        if proc.returncode != 0:
            outcome.resumes_failed.append(f"{archive.name}: exit {proc.returncode}: "
                                          f"{err.decode(errors='replace').strip()[-300:]}")
        else:
            final = point_digests(archive)
            lost = [name for name, digest in kept.items() if final.get(name) != digest]
            outcome.points_lost += [f"{archive.name}/{name}" for name in lost]
            outcome.finished_points_checked += len(kept)
            outcome.archives_completed += 1
    return outcome


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=30)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--work", type=Path, default=None, help="work folder (default: a temporary one)")
    args = parser.parse_args()
    import tempfile

    work = args.work or Path(tempfile.mkdtemp(prefix="labstand_kill_"))
    t0 = time.monotonic()
    outcome = run(args.kills, work, seed=args.seed)
    print(f"\n{outcome.kills} kills in {time.monotonic() - t0:.0f} s ({os.cpu_count()} cores; work in {work})")
    for phase, n in sorted(outcome.phases.items()):
        print(f"  {n:3d} landed {phase}")
    print(f"  {outcome.archives_completed} archives resumed to completion, "
          f"{len(outcome.resumes_failed)} not resumable; {outcome.finished_points_checked} finished points "
          f"checked bit-identical (SHA-256), {len(outcome.points_lost)} lost")
    for failure in outcome.resumes_failed + outcome.points_lost:
        print(f"  FAILED: {failure}")
    return 1 if outcome.resumes_failed or outcome.points_lost else 0


if __name__ == "__main__":
    sys.exit(main())
