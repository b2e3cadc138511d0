"""VOF advection against published results: Basilisk's reversed vortex and Zalesak's disk
(slow)."""
import numpy as np
import pytest

from stonejax.fluid.vof_cases import reversed_vortex, zalesak

BASILISK_PLIC = {32: 0.0609, 64: 0.0117, 128: 0.00140}


@pytest.mark.slow
def test_reversed_vortex_convergence():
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
    assert rows["plic", 128] <= 0.0030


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
