"""Export an archive's FRFs: Universal File Format (UFF 58 + 15/82/164 geometry and units) and CSV.

UFF layout written by :func:`export_uff`
----------------------------------------
- dataset 164: units, SI (metre, newton, kelvin).
- dataset 2411: one node per planned scan point, node number ``point_index + 1``, at ``(x_m, 0, 0)`` [m]
  (x along the strip from the left grip, on the centerline), in double precision.
- dataset 82: one trace line through the nodes in order ("strip centerline").
- dataset 58 per exported point and block: function type 4 (FRF), response node ``point_index + 1``
  direction +Z (3), reference node ``reference_node`` (default 1000, the PZT drive, which has no
  geometric DOF; direction 0 = scalar), load case = block number (1-based, plan order), even abscissa
  (``abscissa_spacing=1``: pyuff would otherwise store the frequency with every line), ordinate velocity
  (type 11, m/s) over a voltage denominator (type 1 = general with the label 'V', since UFF has no
  voltage type). Optionally one function type 6 (coherence) dataset per point with the same header.
  Leading lines where the estimator has no value (NaN: the 0 Hz line of a mean-removed record) are
  left out, so the abscissa starts at the first defined line; a NaN/inf anywhere else is refused,
  because pyuff would silently write it as 0.

UFF's ``abscissa_min``/``abscissa_inc`` fields are E13.5: the frequency axis survives to ~6 significant
digits; the ordinates exactly in binary 58b (the default), to 12 significant digits with ``binary=False``
(ASCII 58: ~5e-12 relative).

CSV layout written by :func:`export_csv`
----------------------------------------
- ``frf_<block>.csv``: ``f_Hz`` then per point ``point_<n>_<H>_re_m_per_s_per_V``,
  ``point_<n>_<H>_im_m_per_s_per_V`` (or ``_mag_m_per_s_per_V`` / ``_phase_rad``) and ``point_<n>_coherence``,
  ``n`` the 1-based point number (the labels of the archive's FRF sets, ``point 8``); floats in shortest
  round-trip form.
- ``points.csv``: one row per finished point of every exported block (1-based ``point`` beside the archive's
  0-based ``point_index``, status, retries, x, tensions …).
"""

from __future__ import annotations

import csv
import io
import logging
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import pyuff

from labstand import __version__
from labstand.archive.atomic import write_atomic, write_bytes_atomic
from labstand.archive.errors import ArchiveError
from labstand.archive.session import FrfMatrix, SessionArchive, stack_frfs
from labstand.errors import DataFormatError
from labstand.io.uff_frf import write_pyuff_sets

log = logging.getLogger(__name__)

#: UFF specific data types used here (UFF dataset 58 record 8-10, field 1).
UFF_TYPE_GENERAL = 1
UFF_TYPE_VELOCITY = 11
UFF_TYPE_FREQUENCY = 18
#: UFF function types.
UFF_FUNC_FRF = 4
UFF_FUNC_COHERENCE = 6
#: UFF direction codes.
UFF_DIR_SCALAR = 0
UFF_DIR_PLUS_Z = 3

CSV_FORMS: tuple[str, ...] = ("reim", "magphase")

POINTS_COLUMNS: tuple[str, ...] = (
    "block", "tension_nominal_N", "point", "point_index", "x_m", "status", "reason", "retries", "min_coherence",
    "tension_before_N", "tension_after_N", "vibrometer_range_m_s_per_V", "started_utc", "finished_utc",
)


def point_column(point_index: int) -> str:
    """A point's name in CSV column headers: ``point_8`` for point_index 7 (1-based, as people number them)."""
    return f"point_{point_index + 1}"


def node_number(point_index: int) -> int:
    """UFF node number of a scan point (UFF node 0 means 'no node', so numbering starts at 1)."""
    return point_index + 1


def _selected_blocks(archive: SessionArchive, blocks: Sequence[str] | None) -> list[str]:
    if blocks is None:
        chosen = [b for b in archive.blocks() if archive.completed_points(b)]
    else:
        unknown = [b for b in blocks if b not in archive.blocks()]
        if unknown:
            raise ArchiveError(f"{archive.directory}: no block(s) {', '.join(unknown)}; "
                               f"blocks: {', '.join(archive.blocks())}")
        chosen = list(blocks)
    if not chosen:
        raise ArchiveError(f"{archive.directory}: nothing to export, no block has a finished point")
    return chosen


def _block_frfs(archive: SessionArchive, block: str, estimator: str, include_failed: bool,
                band_Hz: tuple[float, float] | None) -> tuple[list[dict], FrfMatrix]:
    pairs = archive.point_frfs(block, include_failed=include_failed)
    if not pairs:
        raise ArchiveError(f"{archive.directory}: block {block} has no point with an FRF"
                           f"{'' if include_failed else ' (failed points excluded; see --include-failed)'}")
    # what the FRF is per volt of travels with each row: UFF's 'V' label alone cannot say it
    rows = [dict(attrs, reference=frf.reference) for attrs, frf in pairs]
    return rows, _band(stack_frfs(pairs, estimator=estimator), band_Hz)


def _band(matrix: FrfMatrix, band_Hz: tuple[float, float] | None) -> FrfMatrix:
    if band_Hz is None:
        return matrix
    lo, hi = band_Hz
    keep = (matrix.f_Hz >= lo) & (matrix.f_Hz <= hi)
    if keep.sum() < 2:
        raise ArchiveError(f"band {lo}-{hi} Hz keeps {int(keep.sum())} frequency lines of "
                           f"{matrix.f_Hz[0]:g}-{matrix.f_Hz[-1]:g} Hz; at least 2 are needed")
    return FrfMatrix(matrix.f_Hz[keep], matrix.x_m, matrix.H[:, keep], matrix.coherence[:, keep])


def _leading_defined(block_frfs: tuple[list[dict], FrfMatrix], block: str) -> tuple[list[dict], FrfMatrix]:
    # The estimator marks lines without information NaN: the 0 Hz line of every mean-removed record,
    # so every archive `labstand run` writes. Dropping such lines at the *start* of the axis keeps it
    # evenly spaced; a non-finite value further up is refused later (pyuff would write it as 0).
    rows, matrix = block_frfs
    finite = np.all(np.isfinite(matrix.H), axis=0) & np.all(np.isfinite(matrix.coherence), axis=0)
    first = int(np.argmax(finite)) if finite.any() else finite.size
    if first == 0 or first >= finite.size - 1:
        return rows, matrix
    log.info("block %s: leaving out %d leading line(s) without an FRF value (%g .. %g Hz)", block, first,
             matrix.f_Hz[0], matrix.f_Hz[first - 1])
    return rows, FrfMatrix(matrix.f_Hz[first:], matrix.x_m, matrix.H[:, first:], matrix.coherence[:, first:])


def uff_datasets(archive: SessionArchive, *, estimator: str = "H1", blocks: Sequence[str] | None = None,
                 include_failed: bool = False, band_Hz: tuple[float, float] | None = None,
                 include_coherence: bool = True, binary: bool = False, reference_node: int = 1000) -> list[dict]:
    """The pyuff dataset dictionaries :func:`export_uff` writes (units, geometry, then FRFs)."""
    chosen = _selected_blocks(archive, blocks)
    x_plan = np.asarray(archive.plan.x_m, dtype=float)
    nodes = np.arange(1, x_plan.size + 1)
    dsets: list[dict] = [
        pyuff.prepare_164(units_code=1, units_description="SI", temp_mode=1, length=1.0, force=1.0, temp=1.0,
                          temp_offset=273.15),
        # 2411 (double precision) rather than 15 (E13.5): the positions survive the file exactly
        pyuff.prepare_2411(node_nums=nodes, def_cs=np.zeros_like(nodes), disp_cs=np.zeros_like(nodes),
                           color=np.ones_like(nodes), x=x_plan, y=np.zeros_like(x_plan), z=np.zeros_like(x_plan)),
    ]
    if nodes.size >= 2:
        dsets.append(pyuff.prepare_82(trace_num=1, n_nodes=int(nodes.size), color=1, id="strip centerline",
                                      nodes=nodes))
    created = archive.metadata.created_utc.strftime("%Y-%m-%d %H:%M:%S UTC")
    for load_case, block in enumerate(archive.blocks(), start=1):
        if block not in chosen:
            continue
        rows, matrix = _leading_defined(_block_frfs(archive, block, estimator, include_failed, band_Hz), block)
        f_Hz = matrix.f_Hz
        steps = np.diff(f_Hz)
        if not np.allclose(steps, steps[0], rtol=1e-9, atol=0.0) or steps[0] <= 0:
            raise DataFormatError(f"{archive.directory}: block {block} frequency axis is not evenly spaced; "
                                  f"UFF 58 even abscissa needs equal steps")
        for row, attrs in enumerate(rows):
            point = int(attrs["point_index"]) + 1  # 1-based in the ID lines, as the UFF node number is
            for kind, data in (("FRF", matrix.H[row]), ("coherence", matrix.coherence[row])):
                if kind == "coherence" and not include_coherence:
                    continue
                if not np.all(np.isfinite(data)):
                    # pyuff silently writes NaN as 0: refuse rather than export a fake zero.
                    raise DataFormatError(f"{archive.directory}: block {block} point {point} {kind} has "
                                          f"non-finite values above {matrix.f_Hz[0]:g} Hz; pass band_Hz (--band) "
                                          f"to export a finite band")
                frf = kind == "FRF"
                dset = pyuff.prepare_58(
                    binary=int(binary),
                    id1=f"{estimator} velocity per {attrs['reference']}" if frf else f"coherence for {estimator}",
                    id2=f"{block} T={attrs['tension_nominal_N']:g} N point {point} x={attrs['x_m']:.6f} m",
                    id3=f"status {attrs['status']} retries {attrs['retries']} min_coherence {attrs['min_coherence']:.4f}",
                    id4=f"session {archive.directory.name} started {created}",
                    id5=f"labstand {__version__}",
                    func_type=UFF_FUNC_FRF if frf else UFF_FUNC_COHERENCE,
                    ver_num=0, load_case_id=load_case,
                    rsp_ent_name="strip", rsp_node=node_number(int(attrs["point_index"])), rsp_dir=UFF_DIR_PLUS_Z,
                    ref_ent_name="pzt", ref_node=int(reference_node), ref_dir=UFF_DIR_SCALAR,
                    abscissa_spacing=1, abscissa_min=float(f_Hz[0]), abscissa_inc=float(steps[0]),
                    z_axis_value=0.0,
                    abscissa_spec_data_type=UFF_TYPE_FREQUENCY, abscissa_len_unit_exp=0,
                    abscissa_force_unit_exp=0, abscissa_temp_unit_exp=0, abscissa_axis_units_lab="Hz",
                    ordinate_spec_data_type=UFF_TYPE_VELOCITY if frf else UFF_TYPE_GENERAL,
                    ordinate_len_unit_exp=1 if frf else 0, ordinate_force_unit_exp=0, ordinate_temp_unit_exp=0,
                    ordinate_axis_units_lab="m/s" if frf else "1",
                    orddenom_spec_data_type=UFF_TYPE_GENERAL if frf else 0, orddenom_len_unit_exp=0,
                    orddenom_force_unit_exp=0, orddenom_temp_unit_exp=0,
                    orddenom_axis_units_lab="V" if frf else "NONE",
                    z_axis_spec_data_type=0, z_axis_len_unit_exp=0, z_axis_force_unit_exp=0, z_axis_temp_unit_exp=0,
                    z_axis_axis_units_lab="NONE",
                    data=np.asarray(data, dtype=complex if frf else float), x=f_Hz.copy())
                # Axis names: the writer supports them but prepare_58 does not take them.
                dset.update(abscissa_axis_lab="Frequency", ordinate_axis_lab="Velocity" if frf else "Coherence",
                            orddenom_axis_lab="Voltage" if frf else "NONE")
                dsets.append(dset)
    return dsets


def export_uff(archive: SessionArchive, path: str | Path, *, estimator: str = "H1",
               blocks: Sequence[str] | None = None, include_failed: bool = False,
               band_Hz: tuple[float, float] | None = None, include_coherence: bool = True, binary: bool = True,
               reference_node: int = 1000) -> Path:
    """Write the archive's FRFs with geometry to a UFF file, atomically.

    Parameters
    ----------
    archive : SessionArchive
    path : path
        Output ``.uff`` file (replaced if it exists).
    estimator : {'H1', 'H2'}
    blocks : sequence of str, optional
        Blocks to export (default: every block with a finished point).
    include_failed : bool
        Also export points with status 'failed'.
    band_Hz : (float, float), optional
        Keep only lines with ``f_lo <= f_Hz <= f_hi`` [Hz].
    include_coherence : bool
        Also write one coherence function (type 6) per point.
    binary : bool
        Write 58b (binary) data records, which keep every double exactly (default); False: ASCII 58.
    reference_node : int
        UFF node number given to the drive (reference) of every FRF.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    dsets = uff_datasets(archive, estimator=estimator, blocks=blocks, include_failed=include_failed,
                         band_Hz=band_Hz, include_coherence=include_coherence, binary=binary,
                         reference_node=reference_node)

    write_atomic(path, lambda tmp: write_pyuff_sets(tmp, dsets))
    log.info("wrote %s (%d UFF datasets)", path, len(dsets))
    return path


def _csv_bytes(header: Sequence[str], rows: Iterable[Sequence[object]]) -> bytes:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow([repr(float(v)) if isinstance(v, (float, np.floating)) else v for v in row])
    return buffer.getvalue().encode("utf-8")


def export_csv(archive: SessionArchive, directory: str | Path, *, estimator: str = "H1", form: str = "reim",
               blocks: Sequence[str] | None = None, include_failed: bool = False,
               band_Hz: tuple[float, float] | None = None) -> list[Path]:
    """Write ``frf_<block>.csv`` per block and ``points.csv`` into ``directory`` (created if needed).

    Parameters
    ----------
    form : {'reim', 'magphase'}
        Real/imaginary parts [(m/s)/V], or magnitude [(m/s)/V] and phase [rad].
    Other parameters as :func:`export_uff`.

    Returns
    -------
    list of Path
        The files written, ``points.csv`` last.
    """
    if form not in CSV_FORMS:
        raise ArchiveError(f"CSV form {form!r} not allowed; allowed: {', '.join(CSV_FORMS)}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    point_rows: list[list[object]] = []
    for block in _selected_blocks(archive, blocks):
        rows, matrix = _block_frfs(archive, block, estimator, include_failed, band_Hz)
        header = ["f_Hz"]
        columns = [matrix.f_Hz]
        for row, attrs in enumerate(rows):
            column = point_column(int(attrs["point_index"]))
            tag = f"{column}_{estimator}"
            H = matrix.H[row]
            if form == "reim":
                header += [f"{tag}_re_m_per_s_per_V", f"{tag}_im_m_per_s_per_V"]
                columns += [H.real, H.imag]
            else:
                header += [f"{tag}_mag_m_per_s_per_V", f"{tag}_phase_rad"]
                columns += [np.abs(H), np.angle(H)]
            header.append(f"{column}_coherence")
            columns.append(matrix.coherence[row])
        path = directory / f"frf_{block}.csv"
        write_bytes_atomic(path, _csv_bytes(header, zip(*[c.tolist() for c in columns])))
        written.append(path)
        for summary in archive.point_summaries(block):
            row = {**summary, "point": int(summary["point_index"]) + 1}
            point_rows.append([row[name] for name in POINTS_COLUMNS])
    path = directory / "points.csv"
    write_bytes_atomic(path, _csv_bytes(POINTS_COLUMNS, point_rows))
    written.append(path)
    log.info("wrote %d CSV files to %s", len(written), directory)
    return written
