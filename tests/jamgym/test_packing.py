"""Tests of jamgym.packing: kernels, the O'Hern et al. (2003) jamming point, random packings.

Published truth: O'Hern, Silbert, Liu & Nagel, PRE 68, 011306 (2003) report for frictionless
harmonic particles phi_J = 0.842 (2D 50:50 bidisperse discs, diameter ratio 1.4) and
phi_J = 0.639 (3D monodisperse spheres), both extrapolated to N -> infinity, with phi_J(N)
approaching from below and an isostatic contact number z = 2d at jamming (rattlers removed).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from jamgym.kernels import packing as pk
from jamgym.packing import (
    Bidisperse,
    Box,
    FireSettings,
    FrictionalJammingResult,
    JammingResult,
    PackingError,
    bond_order_q6,
    frictional_jamming_point,
    jamming_point,
    random_packing,
    remove_rattlers,
)


# ---------------------------------------------------------------------------- helpers
def _pad3(x: np.ndarray) -> np.ndarray:
    out = np.zeros((x.shape[0], 3))
    out[:, : x.shape[1]] = x
    return out


def _brute_gaps(x: np.ndarray, r: np.ndarray, period: np.ndarray | None) -> np.ndarray:
    """All pair surface gaps relative to r_i + r_j (minimum image on periodic axes)."""
    d = x[None, :, :] - x[:, None, :]
    if period is not None:
        for a, p in enumerate(period):
            if p > 0:
                d[..., a] -= p * np.rint(d[..., a] / p)
    dist = np.linalg.norm(d, axis=-1)
    s = r[None, :] + r[:, None]
    iu = np.triu_indices(x.shape[0], 1)
    return ((dist - s) / s)[iu]


def _energy_forces(x3, rad, lo, hi, period, code, wp, skin=0.3):
    start, nbr = pk.neighbor_list(x3, rad, skin, lo, hi, period)
    f = np.zeros_like(x3)
    e, om, fm = pk.total_forces(x3, rad, period, start, nbr, code, wp, f)
    return e, f


# ---------------------------------------------------------------------------- kernels
@pytest.mark.parametrize("dim,periodic", [(2, True), (2, False), (3, True), (3, False)])
def test_forces_are_minus_energy_gradient(dim, periodic):
    rng = np.random.default_rng(3)
    n, length = 40, 5.0
    box = Box((0.0,) * dim, (length,) * dim, periodic=periodic)
    rad = rng.uniform(0.4, 0.6, n)
    x3 = _pad3(rng.uniform(0.2, length - 0.2, (n, dim)))
    lo, hi = np.zeros(3), np.zeros(3)
    lo[:dim], hi[:dim] = box.bounds
    period = np.zeros(3)
    if periodic:
        period[:dim] = length
    code, wp = box.wall_code()
    e0, f = _energy_forces(x3, rad, lo, hi, period, code, wp)
    assert e0 > 0
    h = 1e-6
    for i in range(0, n, 7):
        for a in range(dim):
            xp, xm = x3.copy(), x3.copy()
            xp[i, a] += h
            xm[i, a] -= h
            ep, _ = _energy_forces(xp, rad, lo, hi, period, code, wp)
            em, _ = _energy_forces(xm, rad, lo, hi, period, code, wp)
            assert f[i, a] == pytest.approx(-(ep - em) / (2 * h), rel=1e-5, abs=1e-8)
    if dim == 2:
        assert np.all(f[:, 2] == 0.0)


@pytest.mark.parametrize("dim,length,periodic", [(2, 3.0, True), (2, 9.0, True), (3, 4.5, True),
                                                 (2, 9.0, False), (3, 6.0, False)])
def test_neighbor_list_matches_brute_force(dim, length, periodic):
    rng = np.random.default_rng(5)
    n, skin = 60, 0.25
    rad = rng.uniform(0.2, 0.35, n)
    x3 = _pad3(rng.uniform(0, length, (n, dim)))
    lo, hi, period = np.zeros(3), np.zeros(3), np.zeros(3)
    hi[:dim] = length
    if periodic:
        period[:dim] = length
    start, nbr = pk.neighbor_list(x3, rad, skin, lo, hi, period)
    got = {(i, int(j)) for i in range(n) for j in nbr[start[i]:start[i + 1]]}
    assert all(i < j for i, j in got)
    d = x3[None, :, :] - x3[:, None, :]
    if periodic:
        d -= length * np.rint(d / length)
    dist = np.linalg.norm(d, axis=-1)
    want = {(i, j) for i in range(n) for j in range(i + 1, n)
            if dist[i, j] < rad[i] + rad[j] + skin}
    assert got == want
    assert len(got) == start[n]


def test_fire_separates_two_overlapping_discs_exactly():
    x3 = np.array([[1.0, 1.0, 0.0], [1.6, 1.0, 0.0]])
    rad = np.array([0.5, 0.5])
    lo, hi, period = np.zeros(3), np.array([10.0, 10.0, 0.0]), np.array([10.0, 10.0, 0.0])
    e, om, fm, it, why = pk.fire_minimize(x3, rad, lo, hi, period, pk.WALLS_NONE, np.zeros(9),
                                          0.3, 0.05, 0.3, 1e-4, 0.0, -1.0, 1e-14, 1e-6,
                                          10_000, 5, 0.1)
    assert why == pk.STOP_ZERO_ENERGY and e == 0.0
    assert np.linalg.norm(x3[1] - x3[0]) >= 1.0
    # momentum-free relaxation: the centre of mass does not move
    assert x3[:, 0].mean() == pytest.approx(1.3, abs=1e-12)


def test_box_signed_distance_and_sampling():
    box = Box((0.0, 0.0, 0.0), (2.0, 4.0, 6.0))
    sdf = box.signed_distance([[1.0, 2.0, 3.0], [0.25, 2.0, 3.0], [3.0, 2.0, 3.0],
                               [3.0, 5.0, 3.0]])
    np.testing.assert_allclose(sdf, [-1.0, -0.25, 1.0, math.sqrt(2.0)])
    slab = Box((0.0, 0.0, 0.0), (2.0, 4.0, 6.0), periodic=(True, True, False))
    np.testing.assert_allclose(slab.signed_distance([[0.1, 0.1, 1.0]]), [-1.0])
    assert np.isneginf(Box((0, 0), (1, 1), periodic=True).signed_distance([[0.5, 0.5]])).all()
    r = np.full(500, 0.3)
    x = box.sample(np.random.default_rng(0), r)
    assert (box.wall_overlaps(x, r) <= 0).all()
    assert box.volume == 48.0 and box.dim == 3


def test_bidisperse_exact_composition():
    r = Bidisperse(0.5, 1.4, 0.5)(np.random.default_rng(0), 101)
    assert (r == 0.5).sum() == 50 and np.isclose(r, 0.7).sum() == 51


def test_remove_rattlers_recursive():
    # 2D: a triangle 0-1-2 fully connected plus 3 linked to 0 and 1, 4 linked to 3 only.
    pairs = np.array([[0, 1], [0, 2], [1, 2], [0, 3], [1, 3], [3, 4], [2, 3]])
    keep = remove_rattlers(pairs, 5, 2)
    assert keep.tolist() == [True, True, True, True, False]
    keep = remove_rattlers(np.array([[0, 1], [1, 2]]), 3, 2)
    assert not keep.any()
    # the frictional rule: two contacts suffice (a chain's ends still go, recursively)
    chain = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [3, 4]])
    assert remove_rattlers(chain, 5, 3, min_contacts=2).tolist() == [True] * 4 + [False]
    assert not remove_rattlers(chain, 5, 3).any()
    with pytest.raises(ValueError, match=r"min_contacts=0 is outside"):
        remove_rattlers(chain, 5, 3, min_contacts=0)


# ---------------------------------------------------------------------------- validation
@pytest.mark.parametrize("kwargs,needle", [
    (dict(dt_max=-1.0), "FireSettings.dt_max=-1.0 is outside the valid range (0, 2]"),
    (dict(max_iter=0), "FireSettings.max_iter=0 is outside the valid range [1, inf]"),
    (dict(skin=5.0), "FireSettings.skin=5.0"),
])
def test_fire_settings_validation(kwargs, needle):
    with pytest.raises(ValueError) as err:
        FireSettings(**kwargs)
    assert needle in str(err.value)


def test_argument_validation_names_field_value_and_range():
    with pytest.raises(ValueError, match=r"n=4 is outside the valid range \[8, inf\]"):
        jamming_point(4)
    with pytest.raises(ValueError, match=r"dim=1 is outside"):
        jamming_point(64, dim=1)
    with pytest.raises(ValueError, match=r"tol=0.5 is outside the valid range \(0, 0.05\]"):
        jamming_point(64, tol=0.5)
    with pytest.raises(ValueError, match=r"Box.hi\[1\]=0.0 is outside"):
        Box((0, 0), (1, 0))
    with pytest.raises(ValueError, match=r"fraction=1.2 is outside the valid range \(0, 1\)"):
        random_packing(Box((0, 0), (10, 10)), fraction=1.2, n=10)
    with pytest.raises(ValueError, match="give n, fraction or both"):
        random_packing(Box((0, 0), (10, 10)))
    with pytest.raises(ValueError, match="periodic length"):
        random_packing(Box((0, 0), (1.5, 10), periodic=True), n=2, radii=0.5)
    with pytest.raises(ValueError, match=r"tangential_ratio=0.0 is outside the valid range "
                                         r"\(0, 1\]"):
        frictional_jamming_point(64, tangential_ratio=0.0)


# ---------------------------------------------------------------------------- random packing
def test_random_packing_periodic_2d_bidisperse():
    box = Box((0.0, 0.0), (20.0, 20.0), periodic=True)
    res = random_packing(box, fraction=0.78, n=300, radii=Bidisperse(), seed=2)
    x, r = res.positions, res.radii
    assert res.n == 300 and x.shape == (300, 2)
    assert res.fraction == pytest.approx(0.78, rel=1e-12)
    assert (math.pi * r**2).sum() / 400.0 == pytest.approx(0.78, rel=1e-12)
    assert r.max() / r.min() == pytest.approx(1.4)
    gaps = _brute_gaps(x, r, np.array([20.0, 20.0]))
    assert gaps.min() >= 1e-6 * (1 - 1e-6)  # stated clearance: no overlaps at all
    assert res.max_overlap == 0.0 and res.min_gap == pytest.approx(gaps.min(), rel=1e-9)
    assert ((x >= 0) & (x < 20)).all()
    assert not x.flags.writeable


def test_random_packing_walls_3d_fraction_mode():
    box = Box((0.0, 0.0, 0.0), (0.03, 0.03, 0.06))
    res = random_packing(box, fraction=0.55, radii=0.002, seed=0)
    x, r = res.positions, res.radii
    assert (r == 0.002).all()  # sizes kept, n chosen: fraction within half a bead volume
    half_bead = 0.5 * 4 / 3 * math.pi * 0.002**3 / box.volume
    assert abs(res.fraction - 0.55) <= half_bead
    assert _brute_gaps(x, r, None).min() >= 0.0
    assert (box.wall_overlaps(x, r) < 0).all()
    assert (x > 0.002).all() and (x[:, :2] < 0.028).all() and (x[:, 2] < 0.058).all()


def test_random_packing_mixed_periodic_and_explicit_radii():
    rng = np.random.default_rng(1)
    radii = rng.uniform(0.3, 0.6, 150)
    box = Box((0.0, 0.0), (12.0, 15.0), periodic=(True, False))
    res = random_packing(box, fraction=0.7, radii=radii, seed=4)
    np.testing.assert_allclose(res.radii / radii, res.radii[0] / radii[0])  # one scale factor
    assert res.fraction == pytest.approx(0.7)
    assert _brute_gaps(res.positions, res.radii, np.array([12.0, 0.0])).min() > 0
    y = res.positions[:, 1]
    assert (y - res.radii > 0).all() and (y + res.radii < 15.0).all()


def test_random_packing_is_deterministic_and_seed_dependent():
    box = Box((0.0, 0.0), (10.0, 10.0), periodic=True)
    a = random_packing(box, fraction=0.6, n=80, seed=7)
    b = random_packing(box, fraction=0.6, n=80, seed=7)
    c = random_packing(box, fraction=0.6, n=80, seed=8)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert not np.allclose(a.positions, c.positions)


def test_random_packing_above_jamming_raises():
    box = Box((0.0, 0.0), (12.0, 12.0), periodic=True)
    with pytest.raises(PackingError, match="fraction=0.9000"):
        random_packing(box, fraction=0.90, n=120, radii=Bidisperse(), seed=0,
                       fire=FireSettings(max_iter=5_000))


# ---------------------------------------------------------------------------- jamming
def _force_balance(res: JammingResult) -> float:
    """Largest net force relative to the mean contact force in the jammed state."""
    x3 = _pad3(res.positions)
    d = res.box.shape[0]
    period = np.zeros(3)
    period[:d] = res.box
    hi = period.copy()
    start, nbr = pk.neighbor_list(x3, res.radii, 0.0, np.zeros(3), hi, period)
    f = np.zeros_like(x3)
    pk.total_forces(x3, res.radii, period, start, nbr, pk.WALLS_NONE, np.zeros(9), f)
    i, j = res.contacts[:, 0], res.contacts[:, 1]
    dx = x3[j] - x3[i]
    dx -= period * np.rint(dx / np.where(period > 0, period, 1.0))
    s = res.radii[i] + res.radii[j]
    fc = (1 - np.linalg.norm(dx, axis=1) / s) / s
    return float(np.linalg.norm(f, axis=1).max() / fc.mean())


def test_jamming_point_small_system_contract():
    res = jamming_point(64, dim=2, seed=1, tol=1e-3)
    assert isinstance(res, JammingResult)
    assert 0.78 < res.phi_j < 0.87
    assert 0 < res.phi_j - res.phi_unjammed <= 1e-3 + 1e-12
    assert res.energy > 1e-16 and res.pressure > 0
    vol = res.box.prod()
    assert (math.pi * res.radii**2).sum() / vol == pytest.approx(res.phi_j, rel=1e-12)
    assert res.positions.shape == (64, 2)
    assert ((res.positions >= 0) & (res.positions < res.box)).all()
    assert not res.positions.flags.writeable
    assert _force_balance(res) < 1e-4
    again = jamming_point(64, dim=2, seed=1, tol=1e-3)
    assert again.phi_j == res.phi_j


def test_jamming_point_literal_ohern_threshold_and_progress(capsys):
    res = jamming_point(48, dim=2, seed=3, tol=1e-3, energy_tol=1e-16, progress=True)
    # the bar (stderr) counts the compress/decompress steps after the first minimisation and
    # ends on the returned state
    bars = [ln for ln in re.split(r"[\r\n]", capsys.readouterr().err)
            if ln.startswith("jamming n=48 d=2:")]
    assert bars, "no progress bar written"
    last = bars[-1]
    assert int(re.search(r": (\d+)min ", last).group(1)) == res.minimizations - 1 >= 1
    assert float(re.search(r"\bphi=([0-9.]+)", last).group(1)) == pytest.approx(res.phi_j,
                                                                             abs=1e-5)
    # (printed with 2 significant digits: within half a unit of the last, <= 5 %)
    assert float(re.search(r"E=([0-9.e+-]+)", last).group(1)) == pytest.approx(res.energy,
                                                                              rel=0.05)
    assert res.energy_tol == 1e-16 and res.energy > 1e-16
    assert 0.78 < res.phi_j < 0.87
    assert abs(res.z - 4.0) < 0.3
    res3 = jamming_point(32, dim=3, size_ratio=1.0, seed=0, tol=1e-3)
    assert 0.55 < res3.phi_j < 0.67 and abs(res3.z - 6.0) < 0.4
    with pytest.raises(ValueError, match="n=8 is too small for dim=3"):
        jamming_point(8, dim=3, size_ratio=1.0)


N_2D, SEEDS_2D = 512, 8


@pytest.fixture(scope="module")
def jammed_2d() -> list[JammingResult]:
    return [jamming_point(N_2D, dim=2, size_ratio=1.4, fraction_small=0.5, seed=s, tol=1e-4)
            for s in range(SEEDS_2D)]


@pytest.mark.slow
def test_jamming_point_2d_bidisperse_matches_ohern(jammed_2d):
    # O'Hern et al. 2003: phi_J = 0.842 (N -> inf). Measured with this code (mean +- s.e.m.):
    # N = 256: 0.840(1), 512: 0.840(0.4), 1024: 0.840(1), 2048: 0.842(1); the seed-to-seed
    # spread at N = 512 is ~0.002 (finite-size phi_J(N) lies slightly below 0.842).
    phis = np.array([r.phi_j for r in jammed_2d])
    assert abs(phis.mean() - 0.842) < 0.01
    assert phis.std() < 0.006
    assert (np.abs(phis - 0.842) < 0.015).all()


@pytest.mark.slow
def test_jamming_point_2d_is_isostatic(jammed_2d):
    for r in jammed_2d:
        assert abs(r.z - 4.0) < 0.2  # isostatic 2d (finite-N: 4 - 2/N'), rattlers removed
        assert r.n_rattlers < 0.1 * N_2D
        assert r.energy > 1e-16
        assert _force_balance(r) < 1e-4
    assert abs(np.mean([r.z for r in jammed_2d]) - 4.0) < 0.05


@pytest.mark.slow
def test_jamming_point_3d_monodisperse():
    # O'Hern et al. 2003: phi_J = 0.639 for N -> inf; finite systems jam lower. Measured with
    # this code (mean +- s.e.m.): N = 256: 0.633(1), 512: 0.636(1), 1024: 0.635(1),
    # 2048: 0.637 (2 seeds). Kept small (N = 512, 4 seeds) for CI, hence the 0.01 band.
    res = [jamming_point(512, dim=3, size_ratio=1.0, seed=s, tol=1e-4) for s in range(4)]
    phis = np.array([r.phi_j for r in res])
    assert abs(phis.mean() - 0.639) < 0.01
    assert phis.mean() < 0.639 + 0.002  # approached from below
    for r in res:
        assert abs(r.z - 6.0) < 0.2  # isostatic 2d = 6, rattlers removed
        assert np.all(r.radii == 0.5)
        assert _force_balance(r) < 1e-4


# ---------------------------------------------------------------------- 3D sleeve region
def test_cylindrical_shell_geometry():
    from jamgym.packing import CylindricalShell

    reg = CylindricalShell(0.15, 5e-3, 13e-3, x0=0.01)
    assert reg.volume == pytest.approx(math.pi * (13e-3**2 - 5e-3**2) * 0.15)
    pts = [[0.05, 9e-3, 0.0],      # mid-shell: 4 mm from both cylinders
           [0.05, 0.0, 4e-3],      # inside the core: 1 mm outside the region
           [0.05, 0.0, -14e-3],    # outside the membrane: 1 mm
           [0.005, 9e-3, 0.0],     # before the base plane: 5 mm
           [0.158, 0.0, 9e-3]]     # 2 mm from the tip plane, inside
    np.testing.assert_allclose(reg.signed_distance(pts),
                               [-4e-3, 1e-3, 1e-3, 5e-3, -2e-3], atol=1e-15)
    with pytest.raises(ValueError, match="outer_radius"):
        CylindricalShell(0.1, 5e-3, 4e-3)
    with pytest.raises(ValueError, match="thinner than a particle diameter"):
        CylindricalShell(0.1, 5e-3, 7e-3).sample(np.random.default_rng(0), np.full(3, 1.5e-3))


def test_random_packing_fills_the_3d_sleeve_without_overlaps():
    """Spheres (2 mm +-10 %) in the default segment's sleeve (core 5 mm, 8 mm thick,
    15 cm) at 0.50: the fraction is exact and, checked independently of the packer, no two
    spheres overlap and every sphere lies inside the shell."""
    from jamgym.packing import CylindricalShell

    reg = CylindricalShell(0.15, 5e-3, 13e-3)

    def radii(rng, k):
        return 2e-3 * (1.0 + 0.2 * (rng.random(k) - 0.5))

    res = random_packing(reg, fraction=0.5, radii=radii, seed=3)
    x, r = res.positions, res.radii
    vol = (4.0 / 3.0 * math.pi * r**3).sum()
    assert vol / reg.volume == pytest.approx(0.5, abs=0.5 * (4 / 3 * math.pi * 2e-3**3)
                                             / reg.volume)
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=2)
    gap = d - (r[:, None] + r[None, :])
    np.fill_diagonal(gap, np.inf)
    assert gap.min() > 0.0
    rho = np.hypot(x[:, 1], x[:, 2])
    assert (rho - r >= 5e-3).all() and (rho + r <= 13e-3).all()
    assert (x[:, 0] - r >= 0.0).all() and (x[:, 0] + r <= 0.15).all()
    # the beads fill the whole sleeve: every quarter of its length and every quadrant
    assert np.histogram(x[:, 0], bins=4, range=(0, 0.15))[0].min() > 0.2 * len(x) / 4
    ang = np.arctan2(x[:, 2], x[:, 1])
    assert np.histogram(ang, bins=4, range=(-math.pi, math.pi))[0].min() > 0.2 * len(x) / 4


# ------------------------------------------------------------- frictional jamming (DEM)
def test_world_set_radii_masses_neighbour_list_and_dt():
    from jamgym import ContactModel, World

    w = World(dim=3, dt=1e-4, contact=ContactModel(stiffness=1e3, friction=0.3))
    idx = w.add_particles([[0.0, 0.0, 0.0], [2.5, 0.0, 0.0]], 1.0, density=1.0)
    w.step(1)
    assert len(w.contacts().pairs) == 0
    m0 = w.masses.copy()
    w.set_radii(idx, [1.3, 1.3])  # now 0.1 overlap: the list must be rebuilt
    c = w.contacts()
    assert c.pairs.tolist() == [[0, 1]] and c.overlaps[0] == pytest.approx(0.1)
    assert np.allclose(w.masses, m0 * 1.3**3) and np.allclose(w.radii, 1.3)
    w.set_radii(1, 1.25, keep_mass=True)
    assert np.allclose(w.masses, m0 * 1.3**3) and w.radii[1] == 1.25
    w.step(1)
    assert w.torques.shape == (2, 3) and np.abs(w.forces).max() > 0
    # tiny particles: the stable dt shrinks, and the next step checks it again
    w.set_radii(idx, 1e-3)
    with pytest.raises(ValueError, match="exceeds the stable bound"):
        w.step(1)
    with pytest.raises(ValueError, match=r"radii\[1\]=-1.0 is outside the valid range"):
        w.set_radii(idx, [1.0, -1.0])


def test_bond_order_q6_crystal_and_disorder():
    a = 1.0  # fcc, nearest neighbours at a / sqrt 2
    cells = np.stack(np.meshgrid(*[np.arange(4)] * 3, indexing="ij"), -1).reshape(-1, 3)
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    x = (cells[:, None, :] + basis[None]).reshape(-1, 3) * a
    box = np.full(3, 4 * a)
    d = x[None] - x[:, None]
    d -= box * np.rint(d / box)
    i, j = np.nonzero(np.triu(np.abs(np.linalg.norm(d, axis=2) - a / math.sqrt(2)) < 1e-9))
    assert len(i) == 6 * len(x)
    assert bond_order_q6(x, np.stack([i, j], 1), box) == pytest.approx(0.57452, abs=1e-4)
    rng = np.random.default_rng(0)
    xr = rng.random((400, 3)) * 8.0
    pairs = rng.integers(0, 400, (1200, 2))
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    assert bond_order_q6(xr, pairs, np.full(3, 8.0)) < 0.1


def test_frictional_jamming_point_small_contract():
    res = frictional_jamming_point(64, friction=0.5, seed=1, pressures=(2e-3, 4e-3))
    assert isinstance(res, FrictionalJammingResult)
    assert res.pressures.tolist() == sorted(res.pressures)
    assert np.allclose(res.pressures, [2e-3, 4e-3], rtol=0.011)
    assert 0.5 < res.phi_j < 0.64 and res.min_contacts == 2
    assert res.positions.shape == (64, 3) and not res.positions.flags.writeable
    assert ((res.positions >= 0) & (res.positions < res.box)).all()
    assert (4 / 3 * math.pi * res.radii**3).sum() / res.box.prod() == pytest.approx(
        res.fractions[0], rel=1e-9)
    assert np.all(res.z >= 2.0) and res.contacts.shape[1] == 2
    again = frictional_jamming_point(64, friction=0.5, seed=1, pressures=(2e-3, 4e-3))
    assert again.phi_j == res.phi_j and again.steps == res.steps


def test_frictional_jamming_point_argument_validation():
    with pytest.raises(ValueError, match=r"friction=-0.1 is outside the valid range"):
        frictional_jamming_point(64, friction=-0.1)
    with pytest.raises(ValueError, match=r"pressures\[1\]=0.2 is outside the valid range"):
        frictional_jamming_point(64, pressures=(1e-3, 0.2))
    with pytest.raises(ValueError, match="at least one target pressure"):
        frictional_jamming_point(64, pressures=())
    with pytest.raises(ValueError, match=r"inertial_number=0.0 is outside"):
        frictional_jamming_point(64, inertial_number=0.0)
    with pytest.raises(ValueError, match="n=20 is too small"):
        frictional_jamming_point(20)
    with pytest.raises(PackingError, match="no static state at p=0.001 within max_steps=50"):
        frictional_jamming_point(64, pressures=(1e-3,), max_steps=50)
    with pytest.raises(ValueError, match="contact_model='hooke' is not one of 'linear', "
                                         "'hertz'"):
        frictional_jamming_point(64, contact_model="hooke")
    with pytest.raises(ValueError, match=r"tangential_ratio=0.8 is for linear contacts"):
        frictional_jamming_point(64, contact_model="hertz", tangential_ratio=0.8)
    with pytest.raises(ValueError, match=r"poisson_ratio=0.5 is outside the valid range"):
        frictional_jamming_point(64, contact_model="hertz", poisson_ratio=0.5)
    with pytest.raises(ValueError, match=r"angular_damping=-1.0 is outside the valid range"):
        frictional_jamming_point(64, angular_damping=-1.0)
    with pytest.raises(ValueError, match=r"equilibrate=-1.0 is outside the valid range"):
        frictional_jamming_point(64, equilibrate=-1.0)
    with pytest.raises(ValueError, match=r"gas_overlap=0.2 is outside the valid range"):
        frictional_jamming_point(64, gas_overlap=0.2)


def test_frictional_jamming_point_budget_error_names_the_failing_criterion():
    # a compression cut short says which static-state criterion fails, and by how much
    with pytest.raises(PackingError, match=r"pressure [0-9.]+ % off its target, "
                                           r"pressure_tol 1 %"):
        frictional_jamming_point(64, friction=0.5, seed=1, pressures=(4e-3,), max_steps=13_000,
                                 equilibrate=0.0)


def test_frictional_jamming_point_settles_with_stiff_tangential_springs():
    # k_t = 0.8 k_n (Mindlin's ratio). At the time step of k_t = 2/7 k_n the tangential
    # dashpot makes the tangential-rotational mode unstable: this packing never settled
    # (1e6 steps, residual kinetic energy 6e4 x its tolerance, phi 0.643 at mu = 0.5). The
    # step shrinks by sqrt((2/7) / 0.8), and the packing settles in ~1.6e5 steps.
    ref = frictional_jamming_point(64, friction=0.5, seed=1, pressures=(2e-3, 4e-3))
    res = frictional_jamming_point(64, friction=0.5, seed=1, pressures=(2e-3, 4e-3),
                                   tangential_ratio=0.8, max_steps=1_000_000)
    assert res.dt == pytest.approx(ref.dt * math.sqrt(2.0 / 7.0 / 0.8), rel=1e-12)
    assert 0.5 < res.phi_j < 0.6 and np.allclose(res.pressures, [2e-3, 4e-3], rtol=0.011)


def test_frictional_jamming_point_stress_controlled_cell():
    # the box lengths relax the normal stresses to the pressure at constant volume: the box
    # is no longer cubic, and phi is still the particle volume over the box volume
    iso = frictional_jamming_point(64, friction=0.5, seed=1, pressures=(2e-3, 4e-3))
    res = frictional_jamming_point(64, friction=0.5, seed=1, pressures=(2e-3, 4e-3),
                                   boundary="stress")
    assert res.boundary == "stress" and iso.boundary == "isotropic"
    assert np.ptp(res.box) > 1e-4 * res.box.mean() and np.ptp(iso.box) == 0.0
    assert (4 / 3 * math.pi * res.radii**3).sum() / res.box.prod() == pytest.approx(
        res.fractions[0], rel=1e-9)
    assert 0.5 < res.phi_j < 0.6
    with pytest.raises(ValueError, match="boundary='walls' is not one of"):
        frictional_jamming_point(64, boundary="walls")


def test_frictional_jamming_point_hertz_small_contract():
    # Hertz-Mindlin: pressures reduced by E*, phi fitted against p^(2/3).
    res = frictional_jamming_point(64, friction=0.5, seed=1, contact_model="hertz",
                                   max_steps=1_000_000)
    assert res.contact_model == "hertz" and res.min_contacts == 2
    assert np.allclose(res.pressures, [6.25e-5, 1.25e-4, 2.5e-4], rtol=0.011)
    assert np.all(np.diff(res.fractions) > 0)
    coef = np.polyfit(res.pressures ** (2.0 / 3.0), res.fractions, 1)
    assert res.phi_j == pytest.approx(coef[1], abs=1e-12)
    assert 0.5 < res.phi_j < 0.6


def test_frictional_jamming_point_2d_frictionless_path():
    res = frictional_jamming_point(128, dim=2, size_ratio=1.4, friction=0.0)
    assert 0.82 < res.phi_j < 0.85 and res.min_contacts == 3  # O'Hern: 0.842 (N -> inf)
    assert abs(res.z_j - 4.0) < 0.3 and math.isnan(res.q6)


# Frictional jamming (DEM, the same code path for mu = 0 and mu = 0.3). Measured with this
# protocol (N = 500, seeds 0-3, mean +- std; the gas equilibrated, rotations damped):
# mu = 0: 0.6374 +- 0.0019, mu = 0.3: 0.5903 +- 0.0022. From random_packing's relaxed
# positions (equilibrate=0): 0.6364 +- 0.0014 and 0.5710 +- 0.0032. See docs/packing.md
# ("Packing and the jamming point").
N_FRICT, SEEDS_FRICT = 500, 3


@pytest.fixture(scope="module")
def frictional_runs() -> dict[float, list[FrictionalJammingResult]]:
    return {mu: [frictional_jamming_point(N_FRICT, friction=mu, seed=s)
                 for s in range(SEEDS_FRICT)] for mu in (0.0, 0.3)}


@pytest.mark.slow
def test_frictional_protocol_frictionless_matches_ohern(frictional_runs):
    # Cross-check of the protocol: without friction it must find O'Hern's phi_J = 0.639
    # (N -> inf; ~0.636 at N = 500) and the isostatic z = 6 (rattlers removed).
    res = frictional_runs[0.0]
    phis = np.array([r.phi_j for r in res])
    assert abs(phis.mean() - 0.639) < 0.005
    for r in res:
        assert abs(r.z_j - 6.0) < 0.15 and r.min_contacts == 4
        assert r.q6 < 0.1  # no crystal
        assert np.all(np.diff(r.fractions) > 0) and r.phi_j_err < 1e-3
        assert np.allclose(r.pressures, (1e-3, 2e-3, 4e-3), rtol=0.011)


@pytest.mark.slow
def test_frictional_jamming_point_mu_03(frictional_runs):
    # mu = 0.3: Agnolin & Roux (2007) find 0.593 and z* ~ 4.5 by compressing a granular gas;
    # the issue asks for 0.593 +- 0.01. Also asserted against independent bounds: above
    # random loose packing, ~0.55 (Onoda & Liniger, PRL 64, 2727, 1990; the mu -> inf
    # limit of Silbert 2010), and well below the frictionless value.
    res = frictional_runs[0.3]
    phis = np.array([r.phi_j for r in res])
    assert abs(phis.mean() - 0.593) < 0.01
    assert 0.55 < phis.mean() < np.mean([r.phi_j for r in frictional_runs[0.0]]) - 0.03
    for r in res:
        assert 4.2 < r.z_j < 4.8 and r.min_contacts == 2
        assert r.q6 < 0.1
    # halving the inertial number changes phi_J by less than the 0.01 tolerance
    slow = frictional_jamming_point(N_FRICT, friction=0.3, seed=0, inertial_number=5e-4)
    assert abs(slow.phi_j - res[0].phi_j) < 0.01
    # random_packing's positions, compressed unequilibrated, jam looser: relaxing the
    # random overlaps leaves pairs at the clearance gap, and friction locks them as soon
    # as they close (measured 0.5671 against 0.5883, seed 0)
    relaxed = frictional_jamming_point(N_FRICT, friction=0.3, seed=0, equilibrate=0.0)
    assert relaxed.phi_j < res[0].phi_j - 0.01


@pytest.mark.slow
def test_frictional_protocol_hertz_mindlin():
    # Agnolin & Roux's contact law: Hertz-Mindlin, k_t / k_n = 0.82 (nu = 0.3). The jamming
    # point does not depend on the contact law: without friction the protocol finds
    # O'Hern's 0.639 (measured 0.6383, seed 0)
    hz0 = frictional_jamming_point(N_FRICT, friction=0.0, seed=0, contact_model="hertz")
    assert abs(hz0.phi_j - 0.639) < 0.005 and abs(hz0.z_j - 6.0) < 0.15
    assert hz0.contact_model == "hertz" and hz0.q6 < 0.1


@pytest.mark.slow
@pytest.mark.long
def test_frictional_protocol_hertz_mindlin_with_friction(frictional_runs):
    # ... and with mu = 0.3 the Hookean value within 0.01 (0.5854 against 0.5883, seed 0)
    hz = frictional_jamming_point(N_FRICT, friction=0.3, seed=0, contact_model="hertz")
    assert abs(hz.phi_j - frictional_runs[0.3][0].phi_j) < 0.01
    assert 4.2 < hz.z_j < 4.8 and hz.q6 < 0.1
