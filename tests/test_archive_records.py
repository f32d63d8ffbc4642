"""Archive record dataclasses; also the shared builders the other archive tests import."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from labstand.archive import Attempt, ArchivePlan, BurstData, FrfData, PointRecord, block_name

T0 = dt.datetime(2025, 3, 1, 12, 0, 0, tzinfo=dt.timezone.utc)
N_F = 33
DF_HZ = 0.25


def make_plan(n_points: int = 5, tensions_N: tuple[float, ...] = (10.5,)) -> ArchivePlan:
    x = np.linspace(0.0109, 0.2071, n_points)
    return ArchivePlan(x_m=tuple(x), tensions_N=tensions_N, details={"averages": 2, "f_stop_Hz": 325.0})


def make_attempt(seed: int, *, passed: bool = True, n_bursts: int = 2, n_samples: int = 128,
                 with_frf: bool = True) -> Attempt:
    """Deterministic from ``seed``: the same seed always gives the same arrays."""
    rng = np.random.default_rng(seed)
    bursts = BurstData(fs_Hz=1024.0,
                       drive_command_V=rng.normal(size=(n_bursts, n_samples)),
                       drive_monitor_V=rng.normal(size=(n_bursts, n_samples)),
                       velocity_m_s=1e-3 * rng.normal(size=(n_bursts, n_samples)),
                       overrange=tuple(bool(v) for v in rng.integers(0, 2, n_bursts)))
    frf = None
    if with_frf:
        f = np.arange(N_F) * DF_HZ
        frf = FrfData(f_Hz=f, H1=rng.normal(size=N_F) + 1j * rng.normal(size=N_F),
                      H2=rng.normal(size=N_F) + 1j * rng.normal(size=N_F), coherence=rng.uniform(size=N_F))
    return Attempt(bursts=bursts, frf=frf, passed=passed, reason="" if passed else "min coherence 0.42 < 0.9",
                   min_coherence=float(rng.uniform()), tension_before_N=10.5 + 0.01 * rng.normal(),
                   tension_after_N=10.5 + 0.01 * rng.normal(), vibrometer_range_m_s_per_V=0.005,
                   started_utc=T0 + dt.timedelta(seconds=seed), finished_utc=T0 + dt.timedelta(seconds=seed + 1),
                   quality={"clipped": False, "overrange_bursts": 0, "monitor_error_rel": 0.003, "note": "x"})


def make_point(index: int, *, plan: ArchivePlan | None = None, tension_N: float = 10.5, status: str = "ok",
               n_samples: int = 128) -> PointRecord:
    plan = plan or make_plan()
    seed = 1000 * index + int(tension_N * 10)
    if status == "ok":
        attempts = [make_attempt(seed, n_samples=n_samples)]
    elif status == "retried":
        attempts = [make_attempt(seed, passed=False, n_samples=n_samples), make_attempt(seed + 1, n_samples=n_samples)]
    else:
        attempts = [make_attempt(seed + k, passed=False, n_samples=n_samples) for k in range(3)]
    return PointRecord(block=block_name(tension_N), tension_nominal_N=tension_N, point_index=index,
                       x_m=plan.x_m[index], status=status, reason="" if status != "failed" else "coherence",
                       attempts=attempts)


def assert_points_equal(a: PointRecord, b: PointRecord) -> None:
    assert (a.block, a.point_index, a.x_m, a.status, a.reason, a.selected_attempt) == \
        (b.block, b.point_index, b.x_m, b.status, b.reason, b.selected_attempt)
    assert len(a.attempts) == len(b.attempts)
    for x, y in zip(a.attempts, b.attempts):
        for name in ("drive_command_V", "drive_monitor_V", "velocity_m_s"):
            np.testing.assert_array_equal(getattr(x.bursts, name), getattr(y.bursts, name))
        assert x.bursts.fs_Hz == y.bursts.fs_Hz and x.bursts.overrange == y.bursts.overrange
        assert (x.passed, x.reason, x.min_coherence, x.tension_before_N, x.tension_after_N,
                x.vibrometer_range_m_s_per_V, x.started_utc, x.finished_utc, x.quality) == \
            (y.passed, y.reason, y.min_coherence, y.tension_before_N, y.tension_after_N,
             y.vibrometer_range_m_s_per_V, y.started_utc, y.finished_utc, y.quality)
        assert (x.frf is None) == (y.frf is None)
        if x.frf is not None:
            for name in ("f_Hz", "H1", "H2", "coherence"):
                np.testing.assert_array_equal(getattr(x.frf, name), getattr(y.frf, name))


def test_block_name_is_stable_and_rejects_bad_tension():
    assert block_name(10.5) == "T10p50N"
    assert block_name(6.9) == "T6p90N"
    with pytest.raises(ValueError, match="tension_N"):
        block_name(-1.0)


def test_point_derived_fields():
    point = make_point(2, status="retried")
    assert point.retries == 1
    assert point.selected is point.attempts[-1]
    assert point.tension_before_N == point.attempts[0].tension_before_N
    assert point.tension_after_N == point.attempts[-1].tension_after_N


def test_records_refuse_inconsistent_input():
    attempt = make_attempt(1)
    with pytest.raises(ValueError, match="one shape"):
        BurstData(fs_Hz=1.0, drive_command_V=np.zeros((2, 4)), drive_monitor_V=np.zeros((2, 5)),
                  velocity_m_s=np.zeros((2, 4)))
    with pytest.raises(ValueError, match="retried"):
        PointRecord("T10p50N", 10.5, 0, 0.01, "ok", "", [attempt, attempt])
    with pytest.raises(ValueError, match="status"):
        PointRecord("T10p50N", 10.5, 0, 0.01, "good", "", [attempt])
    with pytest.raises(ValueError, match="needs an FRF"):
        PointRecord("T10p50N", 10.5, 0, 0.01, "ok", "", [make_attempt(2, with_frf=False)])
    with pytest.raises(ValueError, match="timezone-aware"):
        Attempt(attempt.bursts, attempt.frf, True, "", 0.9, 10.5, 10.5, 0.005,
                dt.datetime(2025, 1, 1), T0)
    with pytest.raises(ValueError, match="duplicate block"):
        ArchivePlan(x_m=(0.1,), tensions_N=(10.5, 10.501))
