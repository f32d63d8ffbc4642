"""Rig files: loading and validation, the backend registry, the opened Rig and preflight.

The orchestrator imports only ``labstand.hal`` and ``labstand.rig``. The file format is in README.md here.
"""

from labstand.rig.loader import ROLES, RigConfig, RoleConfig, load_rig, validate_rig, validate_snapshot
from labstand.rig.preflight import PreflightEntry, preflight
from labstand.rig.registry import (ENTRY_POINT_GROUP, BackendContext, available_backends, backends_for_role,
                                   builds_offline, find_backend, is_simulated_backend)
from labstand.rig.rig import Rig, build_instrument
from labstand.rig.schema import Field, TableSchema, serial_schema

__all__ = [
    "ENTRY_POINT_GROUP", "BackendContext", "Field", "PreflightEntry", "ROLES", "Rig", "RigConfig", "RoleConfig",
    "TableSchema", "available_backends", "backends_for_role", "build_instrument", "builds_offline", "find_backend",
    "is_simulated_backend", "load_rig", "preflight", "serial_schema", "validate_rig", "validate_snapshot",
]
