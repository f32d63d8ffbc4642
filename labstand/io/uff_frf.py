"""FRFs in Universal File Format: dataset 58/58b function type 4, with geometry from 15/2411/82 (pyuff).

Reading (:func:`read_uff_frfs`)
-------------------------------
- every dataset 58 with function type 4 (FRF) is one H(response, reference); response and reference
  are the header's node and direction; the data must be complex (ordinate data type 5 or 6);
- function type 6 (ordinary coherence) with the same nodes, directions and load case becomes the
  coherence of that FRF;
- what H is, from the header: ordinate data type 8 / 11 / 12 = displacement / velocity /
  acceleration (receptance / mobility / accelerance), or the ordinate unit label when the type is 1
  (general); the units are the ordinate and denominator unit labels (denominator type 13 =
  excitation force, 'N' when unlabelled);
- node coordinates from dataset 15 or 2411 (in this file, or in the file given as ``geometry``),
  converted to metres with dataset 164's length factor; a response's ``x_m`` is its node's x;
- one :class:`FrfSet` per load case (a labstand export writes one load case per tension block and
  names the block in ID line 2, which becomes the set's name);
- any other function type is refused with what it is (time data is reprocessed by
  :func:`labstand.io.frf_source.read_frf_source`, not read here): spectra and correlations
  (types 2, 3, 7-10, 12) do not fix the phase convention a cross spectrum needs to form an FRF.

Writing (:func:`write_uff_frfs`): dataset 151 (header), 164 (SI units), 2411 (nodes in double
precision, so positions survive exactly), 82 (a trace line through the responses), then one 58 per
FRF (function type 4; 58b binary with ``binary=True``) and per coherence (type 6).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyuff

from labstand.errors import DataFormatError
from labstand.io.frfset import QUANTITIES, QUANTITY_UNITS, UNKNOWN_QUANTITY, FrfDof, FrfSet, quantity_from_unit
from labstand.io.sources import PathLike
from labstand.io.uff_reader import read_uff_datasets

logger = logging.getLogger(__name__)

#: UFF function types (dataset 58 record 6 field 1) and what they are, for messages.
FUNCTION_TYPES: dict[int, str] = {
    0: "general or unknown", 1: "time response", 2: "auto spectrum", 3: "cross spectrum",
    4: "frequency response function", 5: "transmissibility", 6: "coherence", 7: "auto correlation",
    8: "cross correlation", 9: "power spectral density", 10: "energy spectral density",
    11: "probability density function", 12: "spectrum", 13: "cumulative frequency distribution",
    14: "peaks valley", 15: "stress/cycles", 16: "strain/cycles", 17: "orbit", 18: "mode indicator function",
    19: "force pattern", 20: "partial power", 21: "partial coherence", 22: "eigenvalue", 23: "eigenvector",
    24: "shock response spectrum", 25: "finite impulse response filter", 26: "multiple coherence",
    27: "order function",
}
FUNC_TIME, FUNC_FRF, FUNC_COHERENCE = 1, 4, 6
#: UFF specific data types (records 8-10) that name a response quantity or a force.
_ORDINATE_QUANTITY = {8: "receptance", 11: "mobility", 12: "accelerance"}
_QUANTITY_ORDINATE = {v: k for k, v in _ORDINATE_QUANTITY.items()}
UFF_TYPE_GENERAL, UFF_TYPE_FORCE, UFF_TYPE_FREQUENCY = 1, 13, 18
_FORCE_TYPES = (9, 13)
_BLOCK_NAME = re.compile(r"^T\d+p\d{2}N$")


@dataclass(frozen=True)
class UffGeometry:
    """Node coordinates (and trace lines) of a UFF file.

    Attributes
    ----------
    nodes_m : dict of int to (x, y, z)
        Node coordinates [m] (converted with dataset 164's length factor).
    traces : tuple of (name, node numbers)
        Dataset 82 trace lines.
    length_factor : float
        Dataset 164's length factor (file units per metre; 1 when the file has no 164).
    source : Path or None
    """

    nodes_m: dict[int, tuple[float, float, float]]
    traces: tuple[tuple[str, tuple[int, ...]], ...] = ()
    length_factor: float = 1.0
    source: Path | None = None


def _label(value: object) -> str:
    text = str(value).strip() if value is not None else ""
    return "" if text.upper() == "NONE" else text


def _read_all(path: Path) -> tuple[list[int], list[dict[str, Any]], list[str]]:
    types, dsets, repairs = read_uff_datasets(path, expected="a Universal File (datasets 58, 15, 82 ...)")
    if not types:
        raise DataFormatError(f"{path}: expected a Universal File, found no dataset (no '    -1' delimited block)")
    return types, dsets, repairs


def _geometry_from(path: Path, dsets: Sequence[Mapping[str, Any]]) -> UffGeometry | None:
    length = 1.0
    for d in dsets:
        if d.get("type") == 164:
            value = float(d.get("length", 1.0) or 1.0)
            if not value > 0:
                raise DataFormatError(f"{path}: dataset 164 length factor {value!r}; expected > 0")
            length = value
    nodes: dict[int, tuple[float, float, float]] = {}
    traces: list[tuple[str, tuple[int, ...]]] = []
    for d in dsets:
        if d.get("type") in (15, 2411):
            nums = np.asarray(d.get("node_nums", ()), dtype=float)
            xyz = [np.asarray(d.get(k, ()), dtype=float) for k in ("x", "y", "z")]
            if any(c.size != nums.size for c in xyz):
                raise DataFormatError(f"{path}: dataset {d['type']} has {nums.size} nodes but coordinate lists of "
                                      f"{[c.size for c in xyz]}")
            if np.any(np.asarray(d.get("def_cs", np.zeros(nums.size)), dtype=float) != 0):
                logger.warning("%s: dataset %s gives nodes in local coordinate systems; their coordinates are used "
                               "as if global", path, d["type"])
            for k, n in enumerate(nums):
                nodes[int(n)] = (xyz[0][k] / length, xyz[1][k] / length, xyz[2][k] / length)
        elif d.get("type") == 82:
            members = tuple(int(n) for n in np.asarray(d.get("nodes", ()), dtype=float) if n != 0)
            traces.append((_label(d.get("id")), members))
    if not nodes and not traces:
        return None
    return UffGeometry(nodes_m=nodes, traces=tuple(traces), length_factor=length, source=path)


def read_uff_geometry(source: PathLike) -> UffGeometry:
    """Nodes (datasets 15/2411, in metres by dataset 164) and trace lines (82) of a UFF file.

    Raises
    ------
    DataFormatError
        If the file cannot be read or holds no node.
    """
    path = Path(source)
    _, dsets, _ = _read_all(path)
    geometry = _geometry_from(path, dsets)
    if geometry is None or not geometry.nodes_m:
        raise DataFormatError(f"{path}: expected geometry (dataset 15 or 2411 nodes), found none")
    return geometry


def uff_function_types(source: PathLike) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(dataset types, function types of its 58 datasets) of a UFF file, for choosing a reader."""
    path = Path(source)
    types, dsets, _ = _read_all(path)
    return tuple(types), tuple(int(d.get("func_type", 0)) for d in dsets if d.get("type") == 58)


def _axis(where: str, d: Mapping[str, Any], n: int) -> np.ndarray:
    if int(d.get("abscissa_spacing", 1)) == 1:
        f0, inc = float(d["abscissa_min"]), float(d["abscissa_inc"])
        if not inc > 0:
            raise DataFormatError(f"{where}: expected a positive abscissa increment, found {inc!r}")
        return f0 + inc * np.arange(n)
    x = np.asarray(d.get("x", ()), dtype=float)
    if x.size != n:
        raise DataFormatError(f"{where}: uneven abscissa of {x.size} values for {n} data points")
    return x


def _quantity(d: Mapping[str, Any]) -> tuple[str, str]:
    unit = _label(d.get("ordinate_axis_units_lab"))
    q = _ORDINATE_QUANTITY.get(int(d.get("ordinate_spec_data_type", 0)), UNKNOWN_QUANTITY)
    if q == UNKNOWN_QUANTITY:
        q = quantity_from_unit(unit)
    return q, unit or QUANTITY_UNITS.get(q, "")


def _denominator_unit(d: Mapping[str, Any]) -> str:
    unit = _label(d.get("orddenom_axis_units_lab"))
    if not unit and int(d.get("orddenom_spec_data_type", 0)) in _FORCE_TYPES:
        return "N"
    return unit


def _dof(d: Mapping[str, Any], side: str) -> FrfDof:
    node = int(d.get(f"{side}_node", 0))
    direction = int(d.get(f"{side}_dir", 0))
    ent = _label(d.get(f"{side}_ent_name"))
    dof = FrfDof(label="", node=node if node else None, direction=direction)
    text = f"{node}{dof.direction_text}" if node else (ent or side)
    return FrfDof(label=f"{ent}:{text}" if ent and node else text, node=dof.node, direction=direction)


def _key(d: Mapping[str, Any]) -> tuple[int, int, int, int, int]:
    return (int(d.get("load_case_id", 0)), int(d.get("rsp_node", 0)), int(d.get("rsp_dir", 0)),
            int(d.get("ref_node", 0)), int(d.get("ref_dir", 0)))


def _refuse(path: Path, funcs: Sequence[int], types: Sequence[int]) -> DataFormatError:
    found = sorted(set(funcs))
    named = ", ".join(f"{t} ({FUNCTION_TYPES.get(t, 'unknown')})" for t in found) or "none"
    if FUNC_TIME in found:
        hint = "this is time data: `labstand reprocess` / `labstand identify` estimate FRFs from it"
    elif found:
        hint = ("spectra, correlations and other functions do not give an FRF with a defined phase: export "
                "FRFs (function type 4) from the acquisition software")
    else:
        hint = f"the file has dataset types {sorted(set(types))} and no dataset 58"
    return DataFormatError(f"{path}: expected dataset 58 FRFs (function type 4), found function types {named}; {hint}")


def read_uff_frfs(source: PathLike, *, geometry: PathLike | UffGeometry | None = None) -> tuple[FrfSet, ...]:
    """Read every FRF (dataset 58, function type 4) of a UFF file; see the module docstring.

    Parameters
    ----------
    source
        A ``.uff`` / ``.unv`` file.
    geometry
        A UFF file (or :class:`UffGeometry`) with the nodes, when ``source`` has none.

    Returns
    -------
    tuple of FrfSet
        One per load case, in load-case order.

    Raises
    ------
    DataFormatError
        Naming the file and the dataset: unreadable, no FRF, real-valued FRF data, FRFs that disagree
        on frequency axis, quantity or units, duplicated or missing response/reference pairs.
    """
    path = Path(source)
    types, dsets, repairs = _read_all(path)
    series = [d for d in dsets if d.get("type") == 58]
    frfs = [d for d in series if int(d.get("func_type", 0)) == FUNC_FRF]
    if not frfs:
        raise _refuse(path, [int(d.get("func_type", 0)) for d in series], types)
    ignored = sorted({int(d.get("func_type", 0)) for d in series} - {FUNC_FRF, FUNC_COHERENCE})
    if ignored:
        logger.warning("%s: ignored dataset 58 function types %s beside the FRFs", path, ignored)
    geom = geometry if isinstance(geometry, UffGeometry) else \
        read_uff_geometry(geometry) if geometry is not None else _geometry_from(path, dsets)
    coherence = {_key(d): d for d in series if int(d.get("func_type", 0)) == FUNC_COHERENCE}

    f_ref: np.ndarray | None = None
    kinds: set[tuple[str, str, str]] = set()
    cases: dict[int, dict[tuple[int, int, int, int], tuple[np.ndarray, np.ndarray | None, dict]]] = {}
    for k, d in enumerate(frfs):
        where = f"{path}: FRF dataset #{k + 1} ('{_label(d.get('id1'))}')"
        data = np.asarray(d.get("data", ()))
        n = int(d.get("num_pts", data.size))
        if data.size != n:
            raise DataFormatError(f"{where}: header declares {n} values, found {data.size}")
        if not np.iscomplexobj(data) or int(d.get("ord_data_type", 0)) not in (5, 6):
            raise DataFormatError(f"{where}: expected complex FRF values (ordinate data type 5 or 6), found data "
                                  f"type {d.get('ord_data_type')}: magnitudes alone have no phase to identify modes from")
        if int(d.get("abscissa_spec_data_type", UFF_TYPE_FREQUENCY)) not in (0, UFF_TYPE_FREQUENCY):
            raise DataFormatError(f"{where}: expected a frequency abscissa (data type 18), found "
                                  f"{d.get('abscissa_spec_data_type')}")
        f = _axis(where, d, n)
        if f_ref is None:
            f_ref = f
        elif f.shape != f_ref.shape or not np.allclose(f, f_ref, rtol=1e-6, atol=1e-9):
            raise DataFormatError(f"{where}: frequency axis {f[0]:g} .. {f[-1]:g} Hz ({f.size} lines) differs from "
                                  f"the first FRF's {f_ref[0]:g} .. {f_ref[-1]:g} Hz ({f_ref.size} lines)")
        quantity, unit = _quantity(d)
        kinds.add((quantity, unit, _denominator_unit(d)))
        if len(kinds) > 1:
            raise DataFormatError(f"{where}: FRFs of different kinds in one file: "
                                  f"{sorted(kinds)} (quantity, response unit, reference unit)")
        key = _key(d)
        coh = coherence.get(key)
        coh_data = None
        if coh is not None:
            coh_data = np.asarray(coh.get("data", ()), dtype=complex).real
            if coh_data.size != n:
                raise DataFormatError(f"{where}: its coherence has {coh_data.size} values, expected {n}")
        case = cases.setdefault(key[0], {})
        if key[1:] in case:
            raise DataFormatError(f"{where}: a second FRF for response {key[1]}/{key[2]} and reference "
                                  f"{key[3]}/{key[4]} in load case {key[0]}")
        case[key[1:]] = (data.astype(complex), coh_data, d)
    assert f_ref is not None
    quantity, unit, ref_unit = kinds.pop()
    sets = []
    for load_case, entries in sorted(cases.items()):
        sets.append(_frf_set(path, load_case, entries, f_ref, quantity, unit, ref_unit, geom, repairs,
                             multiple=len(cases) > 1))
    if repairs:
        # pyuff's own half byte count is a known quirk of a writer, not damage: say it at INFO only
        quirk = all("as pyuff writes them" in r for r in repairs)
        logger.log(logging.INFO if quirk else logging.WARNING, "%s: %d repair(s) while reading, e.g. %s", path,
                   len(repairs), repairs[0])
    logger.info("read %s: %d load case(s), %s", path, len(sets), [s.H.shape[:2] for s in sets])
    return tuple(sets)


def _frf_set(path: Path, load_case: int, entries: Mapping, f_Hz: np.ndarray, quantity: str, unit: str,
             ref_unit: str, geom: UffGeometry | None, repairs: Sequence[str], *, multiple: bool) -> FrfSet:
    rsp_keys = list(dict.fromkeys(k[:2] for k in entries))
    ref_keys = list(dict.fromkeys(k[2:] for k in entries))
    H = np.full((len(rsp_keys), len(ref_keys), f_Hz.size), np.nan + 0j)
    any_coh = any(c is not None for c, _ in ((v[1], 0) for v in entries.values()))
    all_coh = all(v[1] is not None for v in entries.values())
    if any_coh and not all_coh:
        logger.warning("%s: load case %d has coherence for some FRFs only; coherence left out", path, load_case)
    coh = np.zeros(H.shape) if all_coh else None
    responses: dict[tuple[int, int], FrfDof] = {}
    references: dict[tuple[int, int], FrfDof] = {}
    first: dict = {}
    for key, (data, c, d) in entries.items():
        i, j = rsp_keys.index(key[:2]), ref_keys.index(key[2:])
        H[i, j] = data
        if coh is not None:
            coh[i, j] = c
        responses.setdefault(key[:2], _dof(d, "rsp"))
        references.setdefault(key[2:], _dof(d, "ref"))
        first = first or dict(d)
    missing = [(r, q) for r in rsp_keys for q in ref_keys if r + q not in entries]
    if missing:
        (rn, rd), (qn, qd) = missing[0]
        raise DataFormatError(f"{path}: load case {load_case} has no FRF for response {rn}/{rd} and reference "
                              f"{qn}/{qd} ({len(missing)} pair(s) missing): every response needs an FRF to "
                              "every reference")
    x = None
    if geom is not None and geom.nodes_m:
        x = np.array([geom.nodes_m.get(n, (np.nan,) * 3)[0] for n, _ in rsp_keys], dtype=float)
    id2 = _label(first.get("id2"))
    token = id2.split()[0] if id2 else ""
    name = token if _BLOCK_NAME.match(token) else (f"load case {load_case}" if multiple else path.stem)
    id1 = _label(first.get("id1"))
    estimator = id1[:2] if id1[:2] in ("H1", "H2") else ""
    metadata: dict[str, Any] = {"format": "uff58", "load_case": load_case, "repairs": tuple(repairs),
                                "id_lines": tuple(_label(first.get(f"id{k}")) for k in range(1, 6)),
                                "geometry": None if geom is None or geom.source is None else str(geom.source)}
    if " per " in id1:
        metadata["reference"] = id1.split(" per ", 1)[1].strip()
    if _BLOCK_NAME.match(token):
        match = re.search(r"T=([0-9.]+) N", id2)
        if match:
            metadata["tension_nominal_N"] = float(match.group(1))
    return FrfSet(f_Hz=f_Hz, H=H, coherence=coh, quantity=quantity, response_unit=unit, reference_unit=ref_unit,
                  responses=tuple(responses[k] for k in rsp_keys), references=tuple(references[k] for k in ref_keys),
                  x_m=x, name=name, estimator=estimator, source=(path,) + ((geom.source,) if geom and geom.source
                                                                          and geom.source != path else ()),
                  metadata=metadata)


# ---------------------------------------------------------------------------------------------- writing

def _ordinate(frf_set: FrfSet) -> tuple[int, int]:
    """(ordinate data type, length exponent) for the set's quantity."""
    q = frf_set.quantity
    return _QUANTITY_ORDINATE.get(q, UFF_TYPE_GENERAL), (1 if q in QUANTITIES else 0)


def frf_set_datasets(frf_set: FrfSet, *, binary: bool = True, include_coherence: bool = True,
                     program: str = "labstand", load_case: int = 1) -> list[dict]:
    """The pyuff dataset dictionaries :func:`write_uff_frfs` writes."""
    from labstand import __version__

    f = frf_set.f_Hz
    steps = np.diff(f)
    even = bool(np.allclose(steps, steps[0], rtol=1e-9, atol=0.0))
    nodes = [r.node if r.node is not None else i + 1 for i, r in enumerate(frf_set.responses)]
    ref_nodes = [r.node if r.node is not None else 1000 + j for j, r in enumerate(frf_set.references)]
    dsets: list[dict] = [
        pyuff.prepare_151(model_name=frf_set.name or "labstand FRFs", description=frf_set.quantity,
                          db_app=program, program=program),
        pyuff.prepare_164(units_code=1, units_description="SI", temp_mode=1, length=1.0, force=1.0, temp=1.0,
                          temp_offset=273.15),
    ]
    if frf_set.x_m is not None:
        known = [(n, x) for n, x in zip(nodes, frf_set.x_m) if np.isfinite(x)]
        nums = np.array([n for n, _ in known])
        xs = np.array([x for _, x in known], dtype=float)
        dsets.append(pyuff.prepare_2411(node_nums=nums, def_cs=np.zeros_like(nums), disp_cs=np.zeros_like(nums),
                                        color=np.ones_like(nums), x=xs, y=np.zeros_like(xs), z=np.zeros_like(xs)))
        if nums.size >= 2:
            dsets.append(pyuff.prepare_82(trace_num=1, n_nodes=int(nums.size), color=1, id="responses",
                                          nodes=nums))
    ord_type, len_exp = _ordinate(frf_set)
    ref_is_force = frf_set.reference_unit == "N"
    for i, rsp in enumerate(frf_set.responses):
        for j, ref in enumerate(frf_set.references):
            for kind in ("FRF", "coherence"):
                if kind == "coherence" and (frf_set.coherence is None or not include_coherence):
                    continue
                frf = kind == "FRF"
                data = frf_set.H[i, j] if frf else frf_set.coherence[i, j]  # type: ignore[index]
                if not np.all(np.isfinite(data)):
                    raise DataFormatError(f"{frf_set.where}: {kind} {rsp.label}/{ref.label} has NaN or inf values; "
                                          "UFF has no way to mark them (pyuff would write 0): choose a band without")
                est = frf_set.estimator or "FRF"
                dset = pyuff.prepare_58(
                    binary=int(binary), id1=f"{est} {rsp.label}/{ref.label}" if frf else f"coherence {rsp.label}/{ref.label}",
                    id2=frf_set.name or "NONE", id3=frf_set.quantity, id4=", ".join(str(s) for s in frf_set.source)[:80]
                    or "NONE", id5=f"labstand {__version__}", func_type=FUNC_FRF if frf else FUNC_COHERENCE,
                    ver_num=0, load_case_id=load_case, rsp_ent_name="NONE", rsp_node=int(nodes[i]),
                    rsp_dir=int(rsp.direction), ref_ent_name="NONE", ref_node=int(ref_nodes[j]),
                    ref_dir=int(ref.direction), abscissa_spacing=1 if even else 0, abscissa_min=float(f[0]),
                    abscissa_inc=float(steps[0]) if even else 0.0, z_axis_value=0.0,
                    abscissa_spec_data_type=UFF_TYPE_FREQUENCY, abscissa_len_unit_exp=0, abscissa_force_unit_exp=0,
                    abscissa_temp_unit_exp=0, abscissa_axis_units_lab="Hz",
                    ordinate_spec_data_type=ord_type if frf else UFF_TYPE_GENERAL,
                    ordinate_len_unit_exp=len_exp if frf else 0, ordinate_force_unit_exp=0, ordinate_temp_unit_exp=0,
                    ordinate_axis_units_lab=(frf_set.response_unit or "NONE") if frf else "1",
                    orddenom_spec_data_type=(UFF_TYPE_FORCE if ref_is_force else UFF_TYPE_GENERAL) if frf else 0,
                    orddenom_len_unit_exp=0, orddenom_force_unit_exp=1 if frf and ref_is_force else 0,
                    orddenom_temp_unit_exp=0,
                    orddenom_axis_units_lab=(frf_set.reference_unit or "NONE") if frf else "NONE",
                    z_axis_spec_data_type=0, z_axis_len_unit_exp=0, z_axis_force_unit_exp=0, z_axis_temp_unit_exp=0,
                    z_axis_axis_units_lab="NONE", data=np.asarray(data, dtype=complex if frf else float), x=f.copy())
                dsets.append(dset)
    return dsets


def write_uff_frfs(path: PathLike, frf_set: FrfSet, *, binary: bool = True, include_coherence: bool = True,
                   program: str = "labstand") -> Path:
    """Write an FRF set as UFF (151, 164, 2411, 82 and one 58 per FRF and coherence), atomically.

    Binary 58b (the default) keeps the doubles exactly; ASCII 58 (``binary=False``) 12 significant digits. The
    frequency start and step are E13.5 fields (6 digits) in either case.
    """
    from labstand.archive.atomic import write_atomic

    path = Path(path)
    dsets = frf_set_datasets(frf_set, binary=binary, include_coherence=include_coherence, program=program)

    write_atomic(path, lambda tmp: write_pyuff_sets(tmp, dsets))
    logger.info("wrote %s (%d UFF datasets)", path, len(dsets))
    return path


_58B_LINE = re.compile(rb"(?m)^(    58b\s+\S+\s+\S+\s+\S+)(\s+)(\d+)")


def write_pyuff_sets(path: Path, dsets: Sequence[dict]) -> None:
    """Write datasets with pyuff, then correct the byte count pyuff declares for complex 58b blocks
    (it writes half of it), so that any reader that trusts the header finds the end of each block."""
    pyuff.UFF(str(path)).write_sets(list(dsets), mode="overwrite")
    if not any(d.get("binary") for d in dsets):
        return
    raw = path.read_bytes()
    out, last = [], 0
    for match in _58B_LINE.finditer(raw):
        lines = raw[match.end():match.end() + 800].split(b"\n")
        try:
            ord_type, num_pts = (int(v) for v in lines[7].split()[:2])
        except (IndexError, ValueError):
            continue
        if ord_type in (5, 6):
            width = len(match.group(2)) + len(match.group(3))
            out += [raw[last:match.start(2)], str(num_pts * (16 if ord_type == 6 else 8)).rjust(width).encode()]
            last = match.end()
    if out:
        path.write_bytes(b"".join(out) + raw[last:])
