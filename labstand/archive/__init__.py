"""Session archive: raw time data, FRFs and provenance of a scan, crash-safe; UFF 58 / CSV export.

Typical use by the orchestrator::

    plan = ArchivePlan(x_m=xs, tensions_N=(10.5,))
    with SessionArchive.create(out, session_config=..., rig_config=..., seed=seed, simulated=True,
                               identities=ids, plan=plan) as archive:
        archive.record_event("block_start", block=block_name(10.5), tension_N=10.5)
        archive.write_point(PointRecord(...))          # one per finished point
    # later, or after a kill:  SessionArchive.resume(out) / SessionArchive.open(out)
"""

from labstand.archive.errors import ArchiveError, ArchiveLockedError
from labstand.archive.journal import EVENT_KINDS
from labstand.archive.records import (FRF_REFERENCES, POINT_STATUSES, ArchivePlan, Attempt, BurstData, FrfData,
                                      PointRecord, block_name, utc_now)
from labstand.archive.session import END_STATUSES, FrfMatrix, SessionArchive, SessionMetadata

__all__ = [
    "ArchiveError", "ArchiveLockedError", "ArchivePlan", "Attempt", "BurstData", "END_STATUSES", "EVENT_KINDS",
    "FRF_REFERENCES", "FrfData", "FrfMatrix", "POINT_STATUSES", "PointRecord", "SessionArchive",
    "SessionMetadata", "block_name",
    "utc_now",
]
