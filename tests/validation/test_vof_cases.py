"""VOF advection against published results: Basilisk's reversed vortex and Zalesak's disk
(slow)."""
import numpy as np
import pytest

from stonejax.fluid.vof_cases import reversed_vortex, zalesak

BASILISK_PLIC = {32: 0.0609, 64: 0.0117, 128: 0.00140}


@pytest.mark.slow
def test_reversed_vortex_convergence():
    """L1 error after the vortex's reversal at N = 32, 64, 128 (measured, float64): PLIC
    0.0602, 0.00987, 0.00117 (order 2.6 then 3.1; Basilisk's 0.0609, 0.0117, 0.00140, order 2.4
    then 3.1), THINC 0.0595, 0.0119, 0.00233 (order 2.3 twice), donor-acceptor 0.0688, 0.0428,
    0.0108. PLIC within 10 % of Basilisk's at each N, its order from 64 to 128 at least 2.5,
    THINC's at least 2 on both refinements, and donor-acceptor the least accurate at each N."""
    rows = {}
    for scheme in ("plic", "thinc", "donor_acceptor"):
        for n in (32, 64, 128):
            (f0, f1), _ = reversed_vortex(n, scheme)
            rows[scheme, n] = float(np.abs(f1 - f0).mean())
            assert f1.min() >= -1e-12 and f1.max() <= 1 + 1e-12
    print("\nreversed vortex, T = 15, L1 = mean |f(T) - f(0)|")
    print("N      " + "  ".join(f"{s:>15}" for s in ("plic", "thinc", "donor_acceptor", "Basilisk PLIC")))
    for n in (32, 64, 128):
        print(f"{n:<6} " + "  ".join(f"{rows[s, n]:15.5f}" for s in ("plic", "thinc", "donor_acceptor"))
              + f"  {BASILISK_PLIC[n]:15.5f}")
    order = {s: [np.log2(rows[s, a] / rows[s, b]) for a, b in ((32, 64), (64, 128))] for s in ("plic", "thinc")}
    print("orders", {s: np.round(o, 2).tolist() for s, o in order.items()})
    for n in (32, 64, 128):
        assert rows["plic", n] <= 1.1 * BASILISK_PLIC[n]
        assert rows["donor_acceptor", n] > max(rows["plic", n], rows["thinc", n])
    assert order["plic"][1] >= 2.5
    assert min(order["thinc"]) >= 2.0


@pytest.mark.slow
def test_zalesak_disk_sharp_beats_donor_acceptor():
    err = {}
    for scheme in ("plic", "thinc", "donor_acceptor"):
        for n in (100, 200):
            (f0, f1), _ = zalesak(n, scheme)
            err[scheme, n] = float(np.abs(f1 - f0).sum() / f0.sum())  # shape error / disk area
    print("\nZalesak disk, one revolution: sum |f(T) - f(0)| / sum f(0)")
    for n in (100, 200):
        print(n, {s: round(err[s, n], 5) for s in ("plic", "thinc", "donor_acceptor")})
    for n in (100, 200):
        assert err["plic", n] < err["donor_acceptor", n] and err["thinc", n] < err["donor_acceptor", n]
