"""FRF files with known modes, written as a commercial system writes them (tests and bench/bench_identify.py).

Six lightly damped modes (zeta 0.02 - 0.06 %) of a free-free beam, accelerance per newton on 1 Hz lines
to 1 kHz, at 9 response points against one hammer reference, with 0.5 % complex noise on every line
and a noise floor: the kind of file a Simcenter Test.Lab or Polytec PSV export holds. Written with
pyuff as binary 58b with Test.Lab-style headers (dataset 151, 164 in mm, 15 geometry, function type 4,
ordinate type 12 over excitation force 13), and as CSV.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyuff

F_HZ = np.arange(0.0, 1000.0 + 1e-9, 1.0)
TRUE_F_HZ = np.array([121.37, 298.62, 417.15, 583.41, 729.86, 905.23])
TRUE_ZETA = np.array([0.0002, 0.0003, 0.0006, 0.0004, 0.0005, 0.00025])
L_M = 0.8
X_M = np.linspace(0.05, 0.75, 9)
NODES = np.arange(101, 101 + X_M.size)
REFERENCE_NODE = 101


def poles() -> np.ndarray:
    wn = 2 * np.pi * TRUE_F_HZ
    return -TRUE_ZETA * wn + 1j * wn * np.sqrt(1 - TRUE_ZETA ** 2)


def shapes() -> np.ndarray:
    """Free-free-like shapes: cosines, (n_points, n_modes)."""
    return np.stack([np.cos((k + 1) * np.pi * X_M / L_M) + 0.05 * (k % 2) for k in range(TRUE_F_HZ.size)], axis=1)


def accelerance(noise_rel: float = 0.005, seed: int = 0, n_points: int | None = None) -> np.ndarray:
    """(n_points, n_f) accelerance [(m/s^2)/N] of the six modes with complex noise; 0 Hz line is 0."""
    from labstand.fit.modal_id import modal_frf

    phi = shapes()[: n_points or X_M.size]
    lam = poles()
    # unit modal mass: residue of displacement per force = phi_i phi_ref / (2 i omega_d)
    ref = shapes()[0]
    R = phi * ref[None, :] / (2j * lam.imag)[None, :]
    H = modal_frf(F_HZ, lam, R, quantity="accelerance")
    rng = np.random.default_rng(seed)
    floor = 1e-3 * np.median(np.abs(H[:, 1:]))
    noise = (rng.standard_normal(H.shape) + 1j * rng.standard_normal(H.shape)) / np.sqrt(2)
    H = H + noise * (noise_rel * np.abs(H) + floor)
    H[:, 0] = 0.0
    return H


def write_testlab_uff(path: Path, H: np.ndarray, *, binary: bool = True) -> Path:
    """Write FRFs as a Test.Lab export does: 151, 164 (mm), 15 nodes in mm, one 58b per FRF (types 12/13)."""
    n = H.shape[0]
    nodes = NODES[:n]
    dsets = [
        pyuff.prepare_151(model_name="beam", description="impact test", db_app="LMS Test.Lab 17", program="Test.Lab"),
        pyuff.prepare_164(units_code=5, units_description="mm (milli newton)", temp_mode=1, length=1000.0,
                          force=1.0, temp=1.0, temp_offset=273.15),
        pyuff.prepare_15(node_nums=nodes, def_cs=np.zeros(n, int), disp_cs=np.zeros(n, int), color=np.full(n, 8),
                         x=1000.0 * X_M[:n], y=np.zeros(n), z=np.zeros(n)),
    ]
    for i in range(n):
        d = pyuff.prepare_58(
            binary=int(binary), id1="FRF", id2=f"Point{nodes[i]}:+Z/Point{REFERENCE_NODE}:+Z", id3="Impact", id4="NONE",
            id5="NONE", func_type=4, ver_num=0, load_case_id=0, rsp_ent_name="Point", rsp_node=int(nodes[i]), rsp_dir=3,
            ref_ent_name="Point", ref_node=REFERENCE_NODE, ref_dir=3, abscissa_spacing=1, abscissa_min=0.0,
            abscissa_inc=1.0, z_axis_value=0.0, abscissa_spec_data_type=18, abscissa_len_unit_exp=0,
            abscissa_force_unit_exp=0, abscissa_temp_unit_exp=0, abscissa_axis_units_lab="Hz",
            ordinate_spec_data_type=12, ordinate_len_unit_exp=1, ordinate_force_unit_exp=0, ordinate_temp_unit_exp=0,
            ordinate_axis_units_lab="m/s^2", orddenom_spec_data_type=13, orddenom_len_unit_exp=0,
            orddenom_force_unit_exp=1, orddenom_temp_unit_exp=0, orddenom_axis_units_lab="N", z_axis_spec_data_type=0,
            z_axis_len_unit_exp=0, z_axis_force_unit_exp=0, z_axis_temp_unit_exp=0, z_axis_axis_units_lab="NONE",
            data=H[i].astype(complex), x=F_HZ.copy())
        dsets.append(d)
    pyuff.UFF(str(path)).write_sets(dsets, mode="overwrite")
    return path


def write_csv(path: Path, H: np.ndarray) -> Path:
    """The same FRFs as a plain CSV: freq, then <point>_re, <point>_im (units in brackets)."""
    columns = ["freq [Hz]"]
    values = [F_HZ]
    for i, node in enumerate(NODES[:H.shape[0]]):
        columns += [f"Point{node}_re [(m/s^2)/N]", f"Point{node}_im [(m/s^2)/N]"]
        values += [H[i].real, H[i].imag]
    np.savetxt(path, np.column_stack(values), delimiter=",", header=",".join(columns), comments="", fmt="%.10e")
    return path


def sdypy_frequencies(H: np.ndarray, approx_Hz, *, lower: float = 50.0, upper: float = 1000.0,
                      order: int = 60) -> np.ndarray:
    """sdypy-EMA's LSCF natural frequencies, poles chosen next to ``approx_Hz`` with a narrow window."""
    import contextlib
    import io

    from sdypy import EMA

    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        model = EMA.Model(frf=H[:, 1:], freq=F_HZ[1:], lower=lower, upper=upper, pol_order_high=order,
                          frf_form="accelerance")
        model.get_poles(show_progress=False)
        model.select_closest_poles(list(approx_Hz), f_window=4)
    return np.asarray(model.nat_freq, dtype=float)
