"""Errors of the session archive (in addition to :class:`labstand.errors.DataFormatError`)."""

from __future__ import annotations

from labstand.errors import LabstandError


class ArchiveError(LabstandError):
    """The archive was used in a way that would lose or overwrite data (the data on disk is untouched)."""


class ArchiveLockedError(ArchiveError):
    """Another process has the archive open for writing."""
