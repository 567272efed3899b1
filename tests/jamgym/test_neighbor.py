"""Neighbour search against an O(N^2) NumPy reference, and history across list rebuilds.

The World reorders particles by cell at every rebuild (``sort=True``), rebuilds its Verlet
list whenever a particle has moved half a skin, and has to carry the tangential contact
history of every touching pair across rebuilds and reorderings. Here the contact set and
the pair list are compared with a brute-force reference on random dense polydisperse
packings (2D/3D, free, periodic and mixed boundaries, sorted and unsorted), also over
thousands of steps with many rebuilds, and trajectories with very different rebuild
schedules are required to agree to rounding.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from jamgym import ContactModel, World

R0 = 1e-3  # largest radius, m
REL_TIE = 1e-12  # pairs this close (relative) to a cutoff may go either way


# ----------------------------------------------------------------------------- reference
def ref_distances(x: np.ndarray, period) -> np.ndarray:
    """All pair distances |x_j - x_i| with the minimum image on periodic axes (L > 0)."""
    d = x[None, :, :] - x[:, None, :]
    for a, length in enumerate(period):
        if length > 0.0:
            d[..., a] -= length * np.rint(d[..., a] / length)
    return np.sqrt((d * d).sum(axis=-1))


def ref_pairs(x, r, period, extra=0.0, rel=0.0) -> set[tuple[int, int]]:
    """Pairs (i < j) with |x_i - x_j| < (r_i + r_j + extra) (1 + rel)."""
    dist = ref_distances(np.asarray(x, dtype=float), period)
    cut = (r[:, None] + r[None, :] + extra) * (1.0 + rel)
    i, j = np.nonzero(np.triu(dist < cut, k=1))
    return set(zip(i.tolist(), j.tolist(), strict=True))


def assert_same_pairs(found: set, x, r, period, extra=0.0, what="contacts") -> None:
    """``found`` must hold every pair clearly inside the cutoff and none clearly outside."""
    must = ref_pairs(x, r, period, extra, -REL_TIE)
    may = ref_pairs(x, r, period, extra, +REL_TIE)
    missing = must - found
    spurious = found - may
    assert not missing, f"{what}: {len(missing)} pairs missing, e.g. {sorted(missing)[:5]}"
    assert not spurious, f"{what}: {len(spurious)} spurious pairs, e.g. {sorted(spurious)[:5]}"


def contact_set(world: World) -> set[tuple[int, int]]:
    pairs = world.contacts().pairs
    assert pairs.shape[1] == 2 and (pairs[:, 0] < pairs[:, 1]).all()
    s = set(map(tuple, pairs.tolist()))
    assert len(s) == len(pairs), "a contact is reported twice"
    return s


def world_period(world: World) -> np.ndarray:
    return world._period[: world.dim]


def check_contacts(world: World) -> int:
    found = contact_set(world)
    assert_same_pairs(found, world.positions, world.radii, world_period(world))
    return len(found)


def check_pair_list(world: World) -> int:
    """The Verlet list equals all pairs within r_i + r_j + skin at the last rebuild."""
    if world._need_rebuild:
        world._ensure_list()
    start, nbr, ids = world._start, world._nbr, world._ids
    n = world.n
    m = int(start[n])
    assert start[0] == 0 and (np.diff(start) >= 0).all()
    owner = np.repeat(np.arange(n), np.diff(start))
    j = nbr[:m]
    assert (j > owner).all(), "half list must hold j > i (internal indices)"
    ui, uj = ids[owner], ids[j]
    found = set(zip(np.minimum(ui, uj).tolist(), np.maximum(ui, uj).tolist(), strict=True))
    assert len(found) == m, "a pair is listed twice"
    # xref holds the (wrapped) positions of the last rebuild, internal order
    xref = np.empty((n, 3))
    xref[ids] = world._xref
    rad = world.radii
    assert_same_pairs(found, xref[:, : world.dim], rad, world_period(world), world.skin,
                      what="pair list")
    return m


# ----------------------------------------------------------------------------- set-up
CASES = [
    (2, (False, False)),
    (2, (True, True)),
    (2, (True, False)),
    (3, (False, False, False)),
    (3, (True, True, True)),
    (3, (True, False, True)),
]
CASE_IDS = [f"{d}d-" + "".join("p" if p else "f" for p in per) for d, per in CASES]


def dense_world(dim, periodic_axes, sort, seed, n=None, phi=None, skin=None,
                contact=None, integrator="euler"):
    """Random polydisperse particles (overlaps allowed) in a box of edge L; walls bound
    the non-periodic axes. Returns (world, L)."""
    rng = np.random.default_rng(seed)
    if n is None:
        n = 300 if dim == 2 else 350
    if phi is None:
        phi = 0.8 if dim == 2 else 0.6
    r = rng.uniform(0.5 * R0, R0, n)
    vol = np.pi * (r**2).sum() if dim == 2 else 4.0 / 3.0 * np.pi * (r**3).sum()
    length = (vol / phi) ** (1.0 / dim)
    periodic = [(0.0, length) if p else None for p in periodic_axes]
    w = World(dim=dim, dt=1e-9, periodic=periodic, sort=sort, skin=skin,
              contact=contact or ContactModel(friction=0.5, restitution=0.7),
              integrator=integrator)
    x = rng.uniform(0.0, length, (n, dim))
    w.add_particles(x, r)
    for a, p in enumerate(periodic_axes):
        if not p:
            e = np.zeros(dim)
            e[a] = 1.0
            w.add_wall(np.zeros(dim), e)
            w.add_wall(length * e, -e)
    w.dt = 0.5 * w.stable_dt
    return w, length


# ----------------------------------------------------------------------------- tests
@pytest.mark.parametrize("sort", [True, False], ids=["sort", "nosort"])
@pytest.mark.parametrize(("dim", "periodic_axes"), CASES, ids=CASE_IDS)
def test_initial_contacts_match_reference(dim, periodic_axes, sort):
    w, _ = dense_world(dim, periodic_axes, sort, seed=1)
    nc = check_contacts(w)
    assert nc > w.n  # dense: many overlaps
    check_pair_list(w)
    if sort:
        assert not (w._ids == np.arange(w.n)).all(), "sort=True should reorder particles"
    else:
        assert (w._ids == np.arange(w.n)).all()


@pytest.mark.parametrize("sort", [True, False], ids=["sort", "nosort"])
@pytest.mark.parametrize(("dim", "periodic_axes"), CASES, ids=CASE_IDS)
def test_contacts_match_reference_over_many_rebuilds(dim, periodic_axes, sort):
    w, length = dense_world(dim, periodic_axes, sort, seed=2)
    rng = np.random.default_rng(3)
    vscale = 0.5 * R0 / (40 * w.dt)  # about a skin per 40 steps
    checks = 0
    for _ in range(30):
        w.set_velocities(np.arange(w.n), rng.normal(0.0, vscale, (w.n, dim)))
        w.step(100)
        assert np.isfinite(w.positions).all()
        check_contacts(w)
        check_pair_list(w)
        checks += 1
    assert w.rebuilds >= 60, f"only {w.rebuilds} rebuilds: dynamics too slow for the test"
    # still dense (walls / periodic box keep the particles together) and in the box
    assert check_contacts(w) > w.n // 2
    x = w.positions
    for a, p in enumerate(periodic_axes):
        if p:  # wrapped into the box at every rebuild, may drift out by < skin/2 between
            assert (x[:, a] > -w.skin).all() and (x[:, a] < length + w.skin).all()


@pytest.mark.parametrize(("dim", "periodic_axes"), [CASES[2], CASES[5]], ids=["2d", "3d"])
def test_pair_list_small_periodic_box(dim, periodic_axes):
    """Periodic axes only 2-3 cells wide (cell edge >= cutoff) must still find all pairs
    (the box stays longer than twice the cutoff, so the minimum image is unambiguous)."""
    for n, seed in (((8, 4), (12, 5)) if dim == 2 else ((20, 4), (40, 5), (60, 6))):
        w, length = dense_world(dim, periodic_axes, True, seed=seed, n=n, phi=0.3)
        cell = 2 * w.radii.max() + w.skin
        assert 2 * cell < length < 4 * cell
        check_contacts(w)
        check_pair_list(w)
        w.set_velocities(np.arange(n), np.random.default_rng(seed).normal(0, 1.0, (n, dim)))
        for _ in range(10):
            w.step(50)
            check_contacts(w)
            check_pair_list(w)


def test_far_apart_particles_do_not_break_the_grid():
    """A particle very far away (e.g. one that flew off) once overflowed the int64 cell
    count (``ValueError: negative dimensions``); the grid must coarsen instead."""
    for far in (1e6, 1e30, 1e140):
        w = World(dim=3, dt=1e-6)
        w.add_particles([[0, 0, 0], [1.5e-3, 0, 0], [far, far, far]], 1e-3)
        w.step(3)
        assert contact_set(w) == {(0, 1)}
        check_pair_list(w)


def test_exclude_pairs_removes_contacts():
    w, _ = dense_world(3, (True, False, True), True, seed=7)
    ref = sorted(ref_pairs(w.positions, w.radii, world_period(w)))
    rng = np.random.default_rng(8)
    excl = [ref[k] for k in rng.choice(len(ref), 40, replace=False)]
    # also a not-touching pair, and pairs given as (j, i)
    excl += [(5, 0)] + [(j, i) for i, j in ref[:3]]
    w.exclude_pairs(excl)
    banned = {(min(i, j), max(i, j)) for i, j in excl}
    found = contact_set(w)
    assert not found & banned
    assert found == set(ref) - banned
    w.set_velocities(np.arange(w.n), rng.normal(0.0, 0.5 * R0 / (40 * w.dt), (w.n, 3)))
    r0 = w.rebuilds
    for _ in range(10):
        w.step(100)
        found = contact_set(w)
        assert not found & banned
        assert_found = ref_pairs(w.positions, w.radii, world_period(w), rel=-REL_TIE) - banned
        assert assert_found <= found
    assert w.rebuilds > r0 + 5


def test_excluded_overlapping_pair_feels_no_force():
    w = World(dim=3, dt=1e-6, skin=1e-4)
    w.add_particles([[0, 0, 0], [1e-3, 0, 0], [2.9e-3, 0, 0]], 1e-3)
    w.exclude_pairs([[1, 0]])
    assert contact_set(w) == {(1, 2)}
    w.step(1)
    f = w.forces
    assert f[0].tolist() == [0.0, 0.0, 0.0]
    assert f[1, 0] < 0 and f[2, 0] > 0


# ----------------------------------------------------------------------------- history
def _pile_world(dim, x, r, g, sort, skin, integrator, periodic_x, length, v=None, om=None):
    w = World(dim=dim, dt=1e-9, gravity=g, skin=skin, sort=sort, integrator=integrator,
              contact=ContactModel(friction=0.4, restitution=0.3),
              periodic=[(0.0, length)] + [None] * (dim - 1) if periodic_x else None)
    w.add_particles(x, r, velocities=v, angular_velocities=om)
    up = np.zeros(dim)
    up[-1] = 1.0
    w.add_wall(np.zeros(dim), up)  # floor
    if not periodic_x:
        e = np.zeros(dim)
        e[0] = 1.0
        w.add_wall(np.zeros(dim), e)
        w.add_wall(np.full(dim, length), -e)
    if dim == 3:
        e = np.array([0.0, 1.0, 0.0])
        w.add_wall(np.zeros(3), e)
        w.add_wall(np.full(3, length), -e)
    w.dt = 0.5 * w.stable_dt
    return w


G_DOWN = 200.0  # strong gravity: the pile settles in few steps


@functools.cache
def _settled_pile(dim, periodic_x, seed=11):
    """A polydisperse pile settled on the floor under vertical gravity (no history)."""
    rng = np.random.default_rng(seed)
    shape = (10, 4) if dim == 2 else (5, 5, 3)
    grid = np.stack(np.meshgrid(*[np.arange(k) for k in shape], indexing="ij"), -1)
    grid = grid.reshape(-1, dim).astype(float)
    a = 2.0 * R0
    x = (grid + 0.5) * a + rng.uniform(-0.02, 0.02, grid.shape) * R0
    r = rng.uniform(0.85, 0.97, len(x)) * R0
    g = np.zeros(dim)
    g[-1] = -G_DOWN
    length = shape[0] * a
    w = _pile_world(dim, x, r, g, False, None, "euler", periodic_x, length)
    w.step(4000)
    return w.positions.copy(), r, w.velocities.copy(), w.angular_velocities.copy(), length


def sliding_pile(dim, sort, skin, integrator="euler", periodic_x=False):
    """The settled pile under tilted gravity (tan = 0.6 > friction 0.4): persistent
    sliding/rolling contacts with large tangential forces (pairs and walls)."""
    x, r, v, om, length = _settled_pile(dim, periodic_x)
    g = np.zeros(dim)
    g[-1] = -G_DOWN
    g[0] = 0.6 * G_DOWN
    return _pile_world(dim, x, r, g, sort, skin, integrator, periodic_x, length, v, om)


def snapshot(w: World) -> np.ndarray:
    return np.concatenate([w.positions.ravel(), w.velocities.ravel(),
                           np.ravel(w.angular_velocities)])


def assert_trajectories_agree(a: World, b: World, length: float, x_rtol=1e-12, v_rtol=1e-9):
    """Positions agree to ``x_rtol`` of the box size (modulo periods), velocities and
    angular velocities to ``v_rtol`` of their largest magnitude. (Summation order differs
    between list schedules, and a dense frictional pile amplifies rounding
    exponentially, so velocities are compared a little more loosely, over a short run.
    The force loops' fused multiply-adds (``kernels.contact.FASTMATH``) round a pair
    differently when i and j swap roles: 600 steps then reach 1.05e-10 in the 2D Verlet
    pile, against 1e-6 and more for the negative control.)"""
    d = a.positions - b.positions
    for ax, period in enumerate(world_period(a)):
        if period > 0:
            d[:, ax] -= period * np.rint(d[:, ax] / period)
    err = np.abs(d).max()
    assert err <= x_rtol * length, f"positions differ by {err:.3g} m"
    for name in ("velocities", "angular_velocities"):
        va, vb = getattr(a, name), getattr(b, name)
        err = np.abs(va - vb).max() / np.abs(va).max()
        assert err <= v_rtol, f"{name} differ by {err:.3g} (relative)"


def tangential_by_pair(w: World, walls=False) -> dict:
    c = w.wall_contacts() if walls else w.contacts()
    return {tuple(p): ft for p, ft in zip(c.pairs.tolist(), c.tangential_forces, strict=True)}


@pytest.mark.parametrize("integrator", ["euler", "verlet"])
@pytest.mark.parametrize(("dim", "periodic_x"), [(3, False), (2, False), (2, True)],
                         ids=["3d", "2d", "2d-periodic"])
def test_history_survives_rebuilds_and_sorting(dim, periodic_x, integrator):
    """Rebuilding every step with sorting must give the trajectory of (almost) never
    rebuilding: the physics cannot depend on the list schedule. Dropping the history once
    (negative control) changes the trajectory far beyond rounding."""
    a = sliding_pile(dim, sort=True, skin=1e-6 * R0, integrator=integrator,
                     periodic_x=periodic_x)
    b = sliding_pile(dim, sort=False, skin=1.5 * R0, integrator=integrator,
                     periodic_x=periodic_x)
    c = sliding_pile(dim, sort=False, skin=1.5 * R0, integrator=integrator,
                     periodic_x=periodic_x)
    length = _settled_pile(dim, periodic_x)[-1]
    nsteps, chunk = 600, 50
    ft_max = 0.0
    flipped = 0
    orient_prev: dict = {}
    for k in range(nsteps // chunk):
        for w in (a, b, c):
            w.step(chunk)
        assert_trajectories_agree(a, b, length)
        ca = a.contacts()
        assert len(ca.pairs) > a.n // 2
        ft_max = max(ft_max, float(np.linalg.norm(ca.tangential_forces, axis=1).max()))
        # pair orientation in a's internal order: flips must occur and be handled
        inv = a._inv()
        orient = {tuple(p): bool(inv[p[0]] < inv[p[1]]) for p in ca.pairs.tolist()}
        flipped += sum(orient_prev.get(p, o) != o for p, o in orient.items())
        orient_prev = orient
        if k == 3:  # negative control: lose the contact history of world c once
            c._hist[:] = 0.0
            c._whist[:] = 0.0
    assert a.rebuilds >= nsteps - 1, a.rebuilds
    assert b.rebuilds <= 5, b.rebuilds
    assert flipped > 0, "no contact changed orientation: the sort path was not exercised"
    fn_max = float(a.contacts().normal_forces.max())
    assert ft_max > 0.1 * fn_max, "tangential forces too small for a meaningful test"
    with pytest.raises(AssertionError):  # negative control
        assert_trajectories_agree(c, b, length, x_rtol=1e-9, v_rtol=1e-6)


@pytest.mark.parametrize("sort", [True, False], ids=["sort", "nosort"])
def test_tangential_force_continuous_across_forced_rebuild(sort):
    w = sliding_pile(3, sort=sort, skin=0.5 * R0)
    twin = sliding_pile(3, sort=sort, skin=0.5 * R0)
    w.step(400)
    twin.step(400)
    before = tangential_by_pair(w)
    wall_before = tangential_by_pair(w, walls=True)
    assert max(np.linalg.norm(f) for f in before.values()) > 0
    n0 = w.rebuilds
    w.set_positions(np.arange(w.n), w.positions)  # same positions, forces a rebuild
    after = tangential_by_pair(w)
    assert w.rebuilds == n0 + 1
    assert after.keys() == before.keys()
    for p, ft in before.items():
        np.testing.assert_array_equal(after[p], ft, err_msg=f"pair {p}")
    wall_after = tangential_by_pair(w, walls=True)
    assert wall_after.keys() == wall_before.keys() and len(wall_before) > 5
    for p, ft in wall_before.items():
        np.testing.assert_array_equal(wall_after[p], ft, err_msg=f"wall contact {p}")
    # and the continued run equals the run without the forced rebuild
    w.step(200)
    twin.step(200)
    assert_trajectories_agree(w, twin, _settled_pile(3, False)[-1])
