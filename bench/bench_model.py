"""Benchmark of the FE model, beside an independent peer (scikit-fem Hermite beam elements).

Prints figures measured in this run:
  * assembly + first 10 modes at 64, 256 and 1024 elements (and the same for scikit-fem's
    ElementLineHermite on the uniform beam under tension, with the frequency agreement);
  * the FRF at 20 points x 4096 frequencies (direct and modal);
  * the time response of 20 points to a 1e5-sample drive.
Targets (issue 2): model + 10 modes at 256 elements < 20 ms; 20 points x 1e5 samples < 50 ms.

Run: .venv/bin/python bench/bench_model.py
"""

from __future__ import annotations


import numpy as np

from labstand.model import StripDesign, StripModel, string_frequencies_Hz

from _timing import best_of


def skfem_uniform_beam(design: StripDesign, n_elements: int, n_modes: int) -> np.ndarray:
    from scipy.sparse.linalg import eigsh
    from skfem import Basis, BilinearForm, ElementLineHermite, MeshLine, condense
    from skfem.helpers import d, dd, ddot, dot

    EI, T, rhoA = design.bending_stiffness_Nm2, design.tension_N, design.mass_per_length_kg_m
    basis = Basis(MeshLine(np.linspace(0, design.length_m, n_elements + 1)), ElementLineHermite())

    @BilinearForm
    def stiffness(u, v, w):
        return EI * ddot(dd(u), dd(v)) + T * dot(d(u), d(v))

    @BilinearForm
    def mass(u, v, w):
        return rhoA * u * v

    K, M = stiffness.assemble(basis), mass.assemble(basis)
    Kc, Mc, _, _ = condense(K, M, D=basis.get_dofs().nodal["u"])  # pinned: w = 0 at both ends
    lam = eigsh(Kc, k=n_modes, M=Mc, sigma=0.0, which="LM", return_eigenvectors=False)
    return np.sqrt(np.sort(lam)) / (2 * np.pi)


def main() -> None:
    design = StripDesign()
    bare = design.without_patch().in_vacuum()   # the peer and the closed form have no air
    print("== assembly + first 10 modes (undamped), best of 5; the patched strip in air, the bare one in a vacuum")
    print(f"{'elements':>8} {'labstand [ms]':>14} {'bare: labstand':>15} {'bare: skfem':>12} "
          f"{'skfem/labstand':>15} {'max |df|/f vs skfem':>20} {'vs closed form':>15}")
    for n in (64, 256, 1024):
        t_ours = best_of(lambda: StripModel(design, n).undamped_modes(10))
        t_bare = best_of(lambda: StripModel(bare, n).undamped_modes(10))
        t_peer = best_of(lambda: skfem_uniform_beam(bare, n, 10))
        f_ours = StripModel(bare, n).undamped_modes(10)[0] / (2 * np.pi)
        f_peer = skfem_uniform_beam(bare, n, 10)
        exact = string_frequencies_Hz(bare, 10)
        print(f"{n:>8} {1e3 * t_ours:>14.2f} {1e3 * t_bare:>15.2f} {1e3 * t_peer:>12.2f} "
              f"{t_peer / t_bare:>15.2f} {np.max(np.abs(f_ours / f_peer - 1)):>20.2e} "
              f"{np.max(np.abs(f_ours / exact - 1)):>15.2e}")
    model = StripModel(design, 256)
    t_modes = best_of(lambda: StripModel(design, 256).modes(10), repeat=3)
    print(f"complex (damped) modes incl. Newton refinement, 10 modes at 256 elements: {1e3 * t_modes:.1f} ms")

    print("== FRF, 20 points x 4096 frequencies (256 elements)")
    x = np.linspace(0.0104, 0.2076, 20)
    f = np.linspace(0.0, 400.0, 4096)
    t_direct = best_of(lambda: model.frf(x, f), repeat=3)
    model.frf(x, f, method="modal")
    t_modal = best_of(lambda: model.frf(x, f, method="modal"), repeat=3)
    print(f"direct banded solve: {1e3 * t_direct:.1f} ms   modal (30 modes + residual): {1e3 * t_modal:.1f} ms")

    print("== time response, 20 points x 1e5 samples (256 elements, fs = 2048 Hz)")
    u = np.random.default_rng(1).standard_normal(100_000)
    model.time_response(u[:16], 2048.0, x)
    t_resp = best_of(lambda: model.time_response(u, 2048.0, x))
    print(f"time response: {1e3 * t_resp:.1f} ms  ({u.size / 2048.0:.1f} s of signal, "
          f"{u.size / 2048.0 / t_resp:.0f}x real time)")
    t256 = best_of(lambda: StripModel(design, 256).undamped_modes(10))
    print(f"targets: model + 10 modes at 256 elements {1e3 * t256:.1f} ms (< 20 ms: "
          f"{'met' if t256 < 0.020 else 'NOT met'}); time response {1e3 * t_resp:.1f} ms (< 50 ms: "
          f"{'met' if t_resp < 0.050 else 'NOT met'})")


if __name__ == "__main__":
    main()
