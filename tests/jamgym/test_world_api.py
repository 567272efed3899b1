"""The public World API: input validation, time-step bound, divergence reporting, state
snapshots, integrators, 2D planarity, user ordering, masses, fixed particles, walls."""

from __future__ import annotations

import math

import numpy as np
import pytest

import jamgym
from jamgym import ContactModel, SimulationError, World

R = 1e-3
RHO = 2500.0


def small_world(dim=3, n=1, **kw) -> World:
    w = World(dim=dim, dt=1e-6, **kw)
    x = np.zeros((n, dim))
    x[:, 0] = np.arange(n) * 3 * R
    w.add_particles(x, R)
    return w


def random_gas(dim=3, n=60, seed=0, sort=True, integrator="euler", **kw) -> World:
    """Particles in a box with walls, random velocities, gravity, friction, some overlap."""
    rng = np.random.default_rng(seed)
    length = 12 * R
    g = np.zeros(dim)
    g[-1] = -9.81
    w = World(dim=dim, dt=1e-9, gravity=g, sort=sort, integrator=integrator,
              contact=ContactModel(friction=0.5, restitution=0.6, rolling_friction=0.05),
              **kw)
    x = rng.uniform(R, length - R, (n, dim))
    w.add_particles(x, rng.uniform(0.6, 1.0, n) * R, velocities=rng.normal(0, 0.5, (n, dim)),
                    angular_velocities=rng.normal(0, 50, n if dim == 2 else (n, 3)))
    for a in range(dim):
        e = np.zeros(dim)
        e[a] = 1.0
        w.add_wall(np.zeros(dim), e)
        w.add_wall(length * e, -e)
    w.dt = 0.5 * w.stable_dt
    return w


# ----------------------------------------------------------------------------- validation
def _add(dim, positions, radii=R, **kw):
    return lambda: World(dim=dim).add_particles(positions, radii, **kw)


BAD_INPUT = [
    # (id, callable, exception, regex the message must match)
    ("neg-radius", _add(3, [[0, 0, 0], [1, 0, 0]], [R, -R]), ValueError, r"radii\[1\]=-0\.001"),
    ("zero-radius", _add(2, [[0, 0]], 0.0), ValueError, r"radii\[0\]=0\.0 .*\(0, inf\)"),
    ("nan-radius", _add(2, [[0, 0]], math.nan), ValueError, r"radii\[0\]=nan"),
    ("radii-shape", _add(3, np.zeros((3, 3)), [R, R]), ValueError,
     r"radii must be a scalar or have shape \(3,\), got \(2,\)"),
    ("nan-position", _add(3, [[0, 0, 0], [0, math.nan, 0]]), ValueError,
     r"positions has a non-finite entry at row 1: \[0\.0, nan, 0\.0\]"),
    ("inf-position", _add(2, [[math.inf, 0]]), ValueError, r"positions .*non-finite.*inf"),
    ("positions-3-cols-in-2d", _add(2, np.zeros((4, 3))), ValueError,
     r"positions must have shape \(n, 2\) for dim=2, got shape \(4, 3\)"),
    ("positions-2-cols-in-3d", _add(3, np.zeros((4, 2))), ValueError,
     r"positions must have shape \(n, 3\) for dim=3, got shape \(4, 2\)"),
    ("positions-3d-array", _add(3, np.zeros((2, 2, 3))), ValueError,
     r"positions must have shape .*got shape \(2, 2, 3\)"),
    ("velocities-rows", _add(3, np.zeros((3, 3)), velocities=np.zeros((2, 3))), ValueError,
     r"velocities must have 3 rows, got 2"),
    ("velocities-cols", _add(2, np.zeros((3, 2)), velocities=np.zeros((3, 3))), ValueError,
     r"velocities must have shape \(n, 2\)"),
    ("omega-2d-shape", _add(2, np.zeros((3, 2)), angular_velocities=np.zeros((3, 3))),
     ValueError, r"angular_velocities must be 3 finite values in 2D"),
    ("omega-3d-shape", _add(3, np.zeros((3, 3)), angular_velocities=np.zeros(3)),
     ValueError, r"angular_velocities must have shape \(n, 3\) for dim=3, got shape \(3,\)"),
    ("density-neg", _add(3, np.zeros((2, 3)), density=[RHO, -1.0]), ValueError,
     r"density\[1\]=-1\.0"),
    ("density-shape", _add(3, np.zeros((2, 3)), density=[RHO] * 3), ValueError,
     r"density must be a scalar or have shape \(2,\), got \(3,\)"),
    ("fixed-shape", _add(3, np.zeros((2, 3)), fixed=[True, False, True]), ValueError,
     r"fixed must be a bool or have shape \(2,\), got \(3,\)"),
    ("dim", lambda: World(dim=4), ValueError, r"dim=4 is outside the valid range \[2, 3\]"),
    ("dim-type", lambda: World(dim=2.0), TypeError, r"dim must be an integer, got 2\.0"),
    ("dt-zero", lambda: World(dt=0.0), ValueError, r"dt=0\.0 is outside the valid range \(0"),
    ("dt-neg", lambda: World(dt=-1e-6), ValueError, r"dt=-1e-06"),
    ("dt-nan", lambda: World(dt=math.nan), ValueError, r"dt=nan"),
    ("dt-str", lambda: World(dt="fast"), TypeError, r"dt must be a real number, got 'fast'"),
    ("dt-setter", lambda: setattr(World(), "dt", -1.0), ValueError, r"dt=-1\.0"),
    ("dt_safety", lambda: World(dt_safety=1.5), ValueError,
     r"dt_safety=1\.5 is outside the valid range \(0, 1\]"),
    ("skin", lambda: World(skin=0.0), ValueError, r"skin=0\.0"),
    ("gravity-dim", lambda: World(dim=2, gravity=(0, 0, -9.81)), ValueError,
     r"gravity must have 2 components for dim=2, got shape \(3,\)"),
    ("gravity-nan", lambda: World(gravity=(0, 0, math.nan)), ValueError,
     r"gravity=\[0\.0, 0\.0, nan\] has a non-finite component"),
    ("integrator", lambda: World(integrator="rk4"), ValueError,
     r"integrator='rk4' is not one of 'euler', 'verlet'"),
    ("contact-type", lambda: World(contact="linear"), TypeError,
     r"contact must be a ContactModel, got str"),
    ("periodic-len", lambda: World(dim=3, periodic=[(0, 1), None]), ValueError,
     r"periodic must have 3 entries"),
    ("periodic-order", lambda: World(dim=2, periodic=[None, (1.0, 0.5)]), ValueError,
     r"periodic\[1\]=\(1\.0, 0\.5\) needs hi > lo"),
    ("periodic-nan", lambda: World(dim=2, periodic=[(0.0, math.nan), None]), ValueError,
     r"periodic\[0\]\[1\]=nan"),
    ("thickness-3d", lambda: World(dim=3, thickness=1e-3), ValueError,
     r"thickness=0\.001 is only valid for dim=2"),
    ("thickness-neg", lambda: World(dim=2, thickness=-1.0), ValueError, r"thickness=-1\.0"),
    ("model-name", lambda: ContactModel(model="hooke"), ValueError,
     r"ContactModel\.model='hooke' is not one of 'linear', 'hertz'"),
    ("restitution>1", lambda: ContactModel(restitution=1.5), ValueError,
     r"ContactModel\.restitution=1\.5 is outside the valid range \(0, 1\]"),
    ("restitution=0", lambda: ContactModel(restitution=0.0), ValueError,
     r"ContactModel\.restitution=0\.0"),
    ("friction<0", lambda: ContactModel(friction=-1), ValueError,
     r"ContactModel\.friction=-1 is outside the valid range \[0, inf\)"),
    ("rolling<0", lambda: ContactModel(rolling_friction=-0.1), ValueError,
     r"ContactModel\.rolling_friction=-0\.1"),
    ("both-dampings", lambda: ContactModel(restitution=0.5, damping_rate=10.0), ValueError,
     r"either restitution or damping_rate.*restitution=0\.5, damping_rate=10\.0"),
    ("damping<0", lambda: ContactModel(damping_rate=-1.0), ValueError,
     r"ContactModel\.damping_rate=-1\.0"),
    ("stiffness=0", lambda: ContactModel(stiffness=0), ValueError,
     r"ContactModel\.stiffness=0 is outside the valid range \(0, inf\)"),
    ("kt<0", lambda: ContactModel(tangential_stiffness=-5.0), ValueError,
     r"ContactModel\.tangential_stiffness=-5\.0"),
    ("E=0", lambda: ContactModel(model="hertz", youngs_modulus=0.0), ValueError,
     r"ContactModel\.youngs_modulus=0\.0"),
    ("nu=0.5", lambda: ContactModel(poisson_ratio=0.5), ValueError,
     r"ContactModel\.poisson_ratio=0\.5 is outside the valid range \(-1, 0\.5\)"),
    ("with_-validates", lambda: ContactModel().with_(friction=-2.0), ValueError,
     r"ContactModel\.friction=-2\.0"),
    ("wall-zero-normal", lambda: World(dim=3).add_wall((0, 0, 0), (0, 0, 0)), ValueError,
     r"normal=\[0\.0, 0\.0, 0\.0\] must be a non-zero vector"),
    ("wall-normal-dim", lambda: World(dim=2).add_wall((0, 0), (0, 0, 1)), ValueError,
     r"normal must have 2 components for dim=2"),
    ("wall-point-nan", lambda: World(dim=2).add_wall((0, math.nan), (0, 1)), ValueError,
     r"point=\[0\.0, nan\] has a non-finite component"),
    ("wall-velocity-dim", lambda: World(dim=3).add_wall((0, 0, 0), (0, 0, 1), velocity=(1, 0)),
     ValueError, r"velocity must have 3 components for dim=3"),
    ("index-range", lambda: small_world(n=2).set_velocities([2], [[0, 0, 0]]), IndexError,
     r"particle index out of range \[0, 1\]: \[2\]"),
    ("index-neg", lambda: small_world(n=2).set_positions(-1, [0, 0, 0]), IndexError,
     r"particle index out of range"),
    ("set-positions-nan", lambda: small_world(n=2).set_positions([0], [[0, math.nan, 0]]),
     ValueError, r"positions has a non-finite entry at row 0"),
    ("set-velocities-rows", lambda: small_world(n=2).set_velocities([0, 1], np.zeros((3, 3))),
     ValueError, r"velocities must have 2 rows, got 3"),
    ("set-omega-2d", lambda: small_world(dim=2, n=2).set_angular_velocities([0, 1], [1.0]),
     ValueError, r"omega must be 2 finite values in 2D"),
    ("external-force-shape", lambda: small_world(n=2).set_external_force([0, 1], [1.0, 2.0]),
     ValueError, r"force must have shape \(n, 3\) for dim=3, got shape \(2,\)"),
    ("external-force-nan", lambda: small_world(n=2).set_external_force(1, [0, 0, math.nan]),
     ValueError, r"force has a non-finite entry"),
    ("exclude-self", lambda: small_world(n=2).exclude_pairs([[1, 1]]), ValueError,
     r"exclude_pairs: a particle cannot be paired with itself"),
    ("exclude-range", lambda: small_world(n=2).exclude_pairs([[0, 5]]), ValueError,
     r"exclude_pairs: indices must be in \[0, 1\]"),
    ("step-neg", lambda: small_world().step(-1), ValueError, r"n=-1 is outside the valid range"),
    ("step-float", lambda: small_world().step(1.5), TypeError, r"n must be an integer, got 1\.5"),
    ("run-neg", lambda: small_world().run(-1.0), ValueError, r"duration=-1\.0"),
    ("contact-setter", lambda: setattr(small_world(), "contact", 3), TypeError,
     r"contact must be a ContactModel, got int"),
]


@pytest.mark.parametrize(("make", "exc", "match"), [c[1:] for c in BAD_INPUT],
                         ids=[c[0] for c in BAD_INPUT])
def test_bad_input_raises_naming_argument_and_value(make, exc, match):
    with pytest.raises(exc, match=match):
        make()


def test_failed_add_leaves_world_unchanged():
    w = small_world(n=2)
    with pytest.raises(ValueError):
        w.add_particles([[0, 0, 0], [1, 1, 1]], [R, -R])
    assert w.n == 2
    w.step(3)


# ----------------------------------------------------------------------------- time step
def test_dt_above_stable_bound_raises_when_stepping():
    w = small_world(n=2)
    bound = w.stable_dt
    assert 0 < bound < math.inf and bound == pytest.approx(0.5 * w.critical_dt)
    w.dt = 1.01 * bound  # accepted here, refused when stepping
    with pytest.raises(ValueError, match=r"dt=.* exceeds the stable bound") as ei:
        w.step()
    assert f"{bound:.4g}" in str(ei.value)
    assert w.steps == 0
    w.dt = bound  # exactly the bound is allowed
    w.step(5)
    assert w.steps == 5
    # a stiffer contact law tightens the bound (re-checked after a change)
    w.contact = ContactModel(stiffness=100 * w.contact.stiffness)
    with pytest.raises(ValueError, match="stable bound"):
        w.step()
    big = World(dim=2, dt=1.0)
    big.add_particles([[0, 0]], R)
    with pytest.raises(ValueError, match="stable bound"):
        big.run(10.0)


def test_stable_bound_matches_linear_oscillator_and_hertz():
    c = ContactModel(stiffness=2e4, restitution=0.4)
    w = World(dim=3, contact=c, dt_safety=1.0)
    w.add_particles([[0, 0, 0], [5 * R, 0, 0]], [R, 2 * R])
    m_star = 0.5 * RHO * 4 / 3 * math.pi * R**3
    omega = math.sqrt(max(c.stiffness, 3.5 * c.kt) / m_star)
    zeta = c.damping_ratio
    assert w.critical_dt == pytest.approx(2 / omega * (math.sqrt(1 + zeta**2) - zeta))
    assert w.stable_dt == w.critical_dt
    # fixing the lightest particle relaxes the bound to the next one (8 times heavier)
    w.set_fixed(0)
    assert w.critical_dt == pytest.approx(2 * math.sqrt(8) / omega *
                                          (math.sqrt(1 + zeta**2) - zeta))
    h = World(dim=3, contact=ContactModel(model="hertz", youngs_modulus=1e8, poisson_ratio=0.25))
    h.add_particles([[0, 0, 0]], R)
    g = 1e8 / 2.5
    assert h.critical_dt == pytest.approx(math.pi * R * math.sqrt(RHO / g) / (0.1631 * 0.25 +
                                                                             0.8766))


def test_critical_dt_is_independent_of_the_internal_order():
    """After the cell sort, the mass of an internal slot belongs to another particle."""
    rng = np.random.default_rng(5)
    w = World(dim=3, dt=1e-9)
    n = 40
    x = rng.uniform(0, 0.03, (n, 3))
    r = rng.uniform(0.3, 1.5, n) * R
    fixed = np.zeros(n, bool)
    fixed[np.argsort(r)[:5]] = True  # the five lightest are fixed
    w.add_particles(x, r, fixed=fixed)
    before = w.critical_dt
    w.step(1)  # rebuild + sort
    assert not (w._ids == np.arange(n)).all()
    assert w.critical_dt == before
    m = w.masses
    assert before == pytest.approx(2 / math.sqrt(1e4 / (0.5 * m[~fixed].min())) *
                                   (math.sqrt(1 + ContactModel().damping_ratio**2) -
                                    ContactModel().damping_ratio))


# ----------------------------------------------------------------------------- divergence
def test_huge_external_force_raises_simulation_error_naming_step_and_particle():
    w = random_gas(n=30)
    w.step(20)
    k = 17
    w.set_external_force(k, [0.0, 1e305, 0.0])
    with pytest.raises(SimulationError) as ei:
        w.step(50)
    e = ei.value
    assert isinstance(e, FloatingPointError) and isinstance(e, jamgym.SimulationError)
    assert e.particle == k
    assert e.step == w.steps
    assert 20 <= e.step < 70
    assert f"particle {k}" in str(e) and f"step {e.step}" in str(e)
    assert "stable bound" in str(e)
    # the World does not carry on silently from the broken state
    with pytest.raises(SimulationError):
        w.step(1)


def test_divergence_from_overlong_step_is_reported():
    """A dt far beyond the stable bound (the guard is bypassed on purpose) blows up."""
    w = random_gas(n=40, seed=3)
    w._dt_checked = True  # skip the guard: simulate an unguarded, far too large dt
    w._dt = 50 * w.critical_dt
    with pytest.raises(SimulationError) as ei:
        w.step(100_000)
    e = ei.value
    assert e.step == w.steps < 100_000
    assert 0 <= e.particle < w.n
    assert f"particle {e.particle}" in str(e) and f"step {e.step}" in str(e)


def test_coincident_particles_raise_simulation_error():
    w = World(dim=3, dt=1e-6)
    w.add_particles([[0, 0, 0], [1e-2, 0, 0], [0, 0, 0]], R)
    with pytest.raises(SimulationError) as ei:
        w.step(5)
    assert ei.value.particle in (0, 2)


def test_periodic_box_shorter_than_twice_the_cutoff_is_refused():
    w = World(dim=2, dt=1e-6, periodic=[(0.0, 3e-3), None])
    w.add_particles([[0.0, 0.0], [1.5e-3, 0.0]], 1e-3)
    with pytest.raises(ValueError, match="periodic\\[0\\] box length"):
        w.step(1)


def test_steps_never_return_non_finite_positions():
    """A violent but finite run: every completed step has finite state."""
    w = random_gas(n=80, seed=4)
    rng = np.random.default_rng(0)
    for _ in range(20):
        w.set_velocities(np.arange(w.n), rng.normal(0, 3.0, (w.n, 3)))
        w.step(50)
        assert np.isfinite(w.positions).all() and np.isfinite(w.velocities).all()
        assert np.isfinite(w.angular_velocities).all() and np.isfinite(w.forces).all()


# ----------------------------------------------------------------------------- state
def _observe(w: World):
    c = w.contacts()
    order = np.lexsort(c.pairs.T[::-1])
    wc = w.wall_contacts()
    return [w.positions, w.velocities, w.angular_velocities, w.forces, c.pairs[order],
            c.normal_forces[order], c.tangential_forces[order], wc.tangential_forces,
            np.array([w.time, w.steps, w.kinetic_energy()])]


@pytest.mark.parametrize("integrator", ["euler", "verlet"])
@pytest.mark.parametrize("dim", [2, 3])
def test_get_set_state_replays_bit_for_bit(dim, integrator):
    w = random_gas(dim=dim, n=60, seed=6, integrator=integrator,
                   periodic=None)
    w.step(150)
    state = w.get_state()
    r0 = w.rebuilds
    w.step(300)
    assert w.rebuilds >= r0 + 3, "the replay should cross rebuilds with sorting"
    first = _observe(w)
    ids_after = w._ids.copy()
    w.step(7)  # wander off, then restore
    w.set_state(state)
    assert w.steps == 150
    w.step(300)
    second = _observe(w)
    assert (w._ids == ids_after).all()
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)
    # the snapshot is a deep copy: restoring it again replays once more
    w.set_state(state)
    w.step(300)
    for a, b in zip(first, _observe(w), strict=True):
        np.testing.assert_array_equal(a, b)


def test_set_state_restores_pending_rebuild_and_walls():
    w = random_gas(n=30, seed=7)
    w.add_wall((0, 0, 0.5 * R), (0, 0, 1), velocity=(0, 0, 0.05))
    w.step(10)
    s = w.get_state()
    w.step(100)
    a = _observe(w) + [w.walls[0]]
    w.set_state(s)
    w.step(100)
    for x, y in zip(a, _observe(w) + [w.walls[0]], strict=True):
        np.testing.assert_array_equal(x, y)



@pytest.mark.parametrize("integrator", ["euler", "verlet"])
@pytest.mark.parametrize("dim", [2, 3])
def test_wall_from_afar_hits_a_resting_sphere(dim, integrator):
    # the force loop only evaluates the walls a particle may reach before the next rebuild
    # (kernels.contact.wall_candidates); a wall that starts 40 skins away must still be
    # found when it arrives. An infinitely heavy wall at u hits a free sphere elastically:
    # the sphere leaves at 2u (and at (1 + e) u with restitution e).
    u = 0.5
    for e in (1.0, 0.5):
        w = World(dim=dim, dt=2e-7, gravity=(0.0,) * dim, integrator=integrator,
                  contact=ContactModel(stiffness=1e5, restitution=e), skin=0.02 * R)
        w.add_particles([np.zeros(dim)], R)
        nrm = np.eye(dim)[0]
        w.add_wall(-(R + 40 * w.skin) * nrm, nrm, velocity=u * nrm)
        w.run(1.2 * 40 * w.skin / u + 0.002)
        assert w.velocities[0, 0] == pytest.approx((1.0 + e) * u, rel=1e-2), (dim, e)
        assert not w.wall_contacts().pairs.size  # it has left the wall


def test_more_than_63_walls():
    # past 63 walls every wall is a candidate of every particle: the last one still works,
    # and a sphere bounces off it with the requested restitution
    w = World(dim=3, dt=1e-6, gravity=(0, 0, 0), contact=ContactModel(restitution=0.5))
    for k in range(64):
        w.add_wall((0, 0, -1.0 - k), (0, 0, 1))  # far below
    floor = w.add_wall((0, 0, 0), (0, 0, 1))
    w.add_particles([[0, 0, 1.001 * R]], R, velocities=[[0, 0, -0.3]])
    w.run(0.01)
    assert floor == 64
    assert w.velocities[0, 2] == pytest.approx(0.5 * 0.3, rel=0.01)


@pytest.mark.parametrize("dim", [2, 3])
def test_parallel_kernels_match_serial_bit_for_bit(dim):
    # the prange force loops sum each particle's forces in the serial order, so one and
    # two threads give the same trajectory to the last bit (friction, rolling resistance,
    # a moving wall, rebuilds with sorting)
    import numba

    def pile(parallel):
        w = World(dim=dim, dt=5e-6, gravity=(0.0,) * (dim - 1) + (-9.81,), skin=0.1 * R,
                  contact=ContactModel(stiffness=2e4, restitution=0.5, friction=0.5,
                                       rolling_friction=0.05), parallel=parallel)
        rng = np.random.default_rng(3)
        side = 6
        grid = np.stack(np.meshgrid(*[np.arange(side)] * dim, indexing="ij"), -1)
        x = (grid.reshape(-1, dim) + 0.5) * 2.02 * R \
            + rng.uniform(-0.01, 0.01, (side**dim, dim)) * R
        w.add_particles(x, R * rng.uniform(0.9, 1.0, len(x)))
        e = np.eye(dim)
        w.add_wall(np.zeros(dim), e[-1], velocity=0.02 * e[0])  # a sliding floor
        w.add_wall(np.zeros(dim), e[0])
        w.add_wall(side * 2.02 * R * e[0], -e[0])
        return w

    threads = numba.get_num_threads()
    a, b = pile(False), pile(True)
    try:
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        for _ in range(4):
            a.step(2000)
            b.step(2000)
    finally:
        numba.set_num_threads(threads)
    assert a.rebuilds > 2 and len(a.contacts().pairs) > len(a.positions) / 2
    assert len(a.wall_contacts().pairs) > 3
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.velocities, b.velocities)
    np.testing.assert_array_equal(a.angular_velocities, b.angular_velocities)

# ----------------------------------------------------------------------------- integrators
@pytest.mark.parametrize("dim", [2, 3])
def test_free_flight_matches_each_integrator(dim):
    g = np.array([3.0, -9.81] if dim == 2 else [3.0, 1.0, -9.81])
    x0 = np.zeros(dim)
    v0 = np.full(dim, 0.7)
    n, dt = 1000, 1e-5
    for integ in ("euler", "verlet"):
        w = World(dim=dim, dt=dt, gravity=g, integrator=integ)
        w.add_particles(x0[None], R, velocities=v0[None])
        w.step(n)
        t = n * dt
        if integ == "verlet":  # exact for constant acceleration
            x = x0 + v0 * t + 0.5 * g * t * t
        else:  # semi-implicit Euler: v += dt g, then x += dt v
            x = x0 + v0 * t + 0.5 * g * dt * dt * n * (n + 1)
        np.testing.assert_allclose(w.positions[0], x, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(w.velocities[0], v0 + g * t, rtol=1e-10)
        assert w.time == pytest.approx(t) and w.steps == n


@pytest.mark.parametrize("integrator", ["euler", "verlet"])
def test_wall_bounce_restitution(integrator):
    e = 0.6
    w = World(dim=3, dt=1e-9, contact=ContactModel(restitution=e, friction=0.0),
              integrator=integrator)
    w.add_particles([[0, 0, 1.2 * R]], R, velocities=[[0, 0, -0.3]])
    w.add_wall((0, 0, 0), (0, 0, 1))
    w.dt = 0.05 * w.stable_dt
    w.step(int(round(2.0 * 0.2 * R / 0.3 / w.dt)) + 20000)
    assert w.velocities[0, 2] > 0
    # a wall contact (m_eff = m) has the pair law's restitution
    assert w.velocities[0, 2] / 0.3 == pytest.approx(e, rel=0.02)


@pytest.mark.parametrize("integrator", ["euler", "verlet"])
def test_both_integrators_run_a_dissipative_box(integrator):
    w = random_gas(dim=2, n=40, seed=8, integrator=integrator)
    ke0 = w.kinetic_energy()
    w.step(6000)
    assert w.rebuilds > 5
    x = w.positions
    assert np.isfinite(x).all() and (x > 0).all() and (x < 12 * R).all()
    assert w.kinetic_energy() < 0.5 * ke0  # inelastic, frictional contacts dissipate


# ----------------------------------------------------------------------------- 2D and ordering
def test_2d_stays_exactly_planar_and_shapes():
    w = random_gas(dim=2, n=50, seed=9)
    w.step(2000)
    assert w.positions.shape == (50, 2) and w.velocities.shape == (50, 2)
    assert w.angular_velocities.shape == (50,) and w.forces.shape == (50, 2)
    assert (w._x[:, 2] == 0).all() and (w._v[:, 2] == 0).all()
    assert (w._w[:, :2] == 0).all() and (w._f[:, 2] == 0).all() and (w._t[:, :2] == 0).all()
    c = w.contacts()
    assert len(c.pairs) > 0 and c.normals.shape[1] == 2
    w3 = random_gas(dim=3, n=20, seed=9)
    w3.step(10)
    assert w3.angular_velocities.shape == (20, 3) and w3.positions.shape == (20, 3)


def test_user_order_is_kept_through_sorting():
    rng = np.random.default_rng(10)
    n = 200
    x = rng.uniform(0, 0.2, (n, 3))
    r = rng.uniform(0.5, 1.0, n) * R
    rho = rng.uniform(1000, 3000, n)
    w = World(dim=3, dt=1e-6, skin=0.2 * R)
    ids = w.add_particles(x, r, density=rho)
    assert ids.tolist() == list(range(n))
    x0 = w.positions.copy()  # drop any accidental contacts far apart
    k = 123
    vk = np.array([3.0, -2.0, 1.0])
    w.set_velocities([k], vk[None])
    w.set_external_force([7, 9], [[1e-5, 0, 0], [0, 0, -1e-5]])
    w.step(200)
    w.set_velocities([k], vk[None])  # index k still means the same particle
    w.step(300)
    assert w.rebuilds > 10 and not (w._ids == np.arange(n)).all()
    np.testing.assert_allclose(w.positions[k], x0[k] + 500 * w.dt * vk, rtol=1e-12)
    moving = {k, 7, 9}
    still = [i for i in range(n) if i not in moving]
    touching = {i for p in w.contacts().pairs for i in p}
    assert not touching & moving
    still = [i for i in still if i not in touching]
    np.testing.assert_array_equal(w.positions[still], x0[still])
    np.testing.assert_array_equal(w.radii, r)
    np.testing.assert_allclose(w.masses, rho * 4 / 3 * np.pi * r**3, rtol=1e-14)
    f = w.forces
    np.testing.assert_array_equal(f[7], [1e-5, 0, 0])
    np.testing.assert_array_equal(f[9], [0, 0, -1e-5])
    assert w.velocities[7, 0] > 0 and w.velocities[9, 2] < 0


def test_kinetic_energy_and_momentum_after_sorting():
    """Regression: the cell sort permuted the velocities but not the internal masses."""
    for dim in (2, 3):
        w = random_gas(dim=dim, n=80, seed=11)
        w.step(300)
        assert not (w._ids == np.arange(w.n)).all()
        m, v, om = w.masses, w.velocities, w.angular_velocities
        inertia = 0.4 * m * w.radii**2
        rot = (om**2 if dim == 2 else (om**2).sum(1))
        ke = 0.5 * (m * (v**2).sum(1)).sum() + 0.5 * (inertia * rot).sum()
        assert w.kinetic_energy() == pytest.approx(ke, rel=1e-12)
        np.testing.assert_allclose(w.momentum(), (m[:, None] * v).sum(0), rtol=1e-12,
                                   atol=1e-15)


# ----------------------------------------------------------------------------- masses
def test_masses_spheres_and_discs():
    r = np.array([0.5, 1.0, 2.0]) * R
    rho = np.array([1000.0, 2500.0, 7800.0])
    x2 = np.array([[0, 0], [0.01, 0], [0.02, 0]])
    for dim in (2, 3):
        w = World(dim=dim)
        x = x2 if dim == 2 else np.c_[x2, np.zeros(3)]
        w.add_particles(x, r, density=rho)
        np.testing.assert_allclose(w.masses, 4 / 3 * np.pi * r**3 * rho, rtol=1e-14)
        w.add_particles(x + 1.0, r, density=1500.0)
        np.testing.assert_allclose(w.masses[3:], 4 / 3 * np.pi * r**3 * 1500.0, rtol=1e-14)
    t = 2e-3
    d = World(dim=2, thickness=t)
    d.add_particles(x2, r, density=rho)
    np.testing.assert_allclose(d.masses, rho * np.pi * r**2 * t, rtol=1e-14)
    # disc inertia m r^2 / 2: a spinning disc's energy
    d.set_angular_velocities([0, 1, 2], [10.0, 20.0, 30.0])
    ke = 0.5 * (0.5 * d.masses * r**2 * np.array([10.0, 20.0, 30.0]) ** 2).sum()
    assert d.kinetic_energy() == pytest.approx(ke, rel=1e-13)


# ----------------------------------------------------------------------------- fixed / walls
def test_fixed_particles_do_not_move_or_move_with_their_velocity():
    w = random_gas(n=50, seed=12)
    x0 = w.positions.copy()
    w.set_fixed([3, 4])
    vfix = np.array([0.05, 0.0, -0.02])
    w.set_velocities([4], vfix[None])
    w.set_velocities([3], np.zeros((1, 3)))
    w.set_angular_velocities([3], np.zeros((1, 3)))
    w.step(3000)
    assert w.fixed[[3, 4]].all() and w.fixed.sum() == 2
    np.testing.assert_array_equal(w.positions[3], x0[3])
    np.testing.assert_allclose(w.positions[4], x0[4] + 3000 * w.dt * vfix, rtol=1e-10)
    np.testing.assert_array_equal(w.velocities[4], vfix)
    np.testing.assert_array_equal(w.velocities[3], 0.0)
    np.testing.assert_array_equal(w.angular_velocities[3], 0.0)
    assert w.rebuilds > 3  # moved through several rebuilds with sorting
    w.set_fixed([3], False)
    w.step(500)
    assert (w.positions[3] != x0[3]).any()  # falls under gravity once freed


def test_fixed_particle_added_fixed_is_not_pushed():
    w = World(dim=3, dt=1e-6)
    w.add_particles([[0, 0, 0]], R, fixed=True)
    w.add_particles([[1.8 * R, 0, 0]], R, velocities=[[-0.5, 0, 0]])
    w.step(2000)
    np.testing.assert_array_equal(w.positions[0], [0, 0, 0])
    assert w.velocities[1, 0] > 0  # bounced off


def test_touching_fixed_particles():
    """Two overlapping fixed particles (m_eff = 1/(0 + 0)) must not break the step."""
    w = World(dim=3, dt=1e-6)
    w.add_particles([[0, 0, 0], [1.5 * R, 0, 0]], R, fixed=True)
    w.add_particles([[0.75 * R, 1.5 * R, 0]], R)  # a free one touching both
    w.step(10)
    np.testing.assert_array_equal(w.positions[:2], [[0, 0, 0], [1.5 * R, 0, 0]])
    assert w.velocities[2, 1] > 0


def test_moving_walls():
    # a piston (floor moving up) lifts a resting sphere and carries it along
    w = World(dim=3, dt=1e-6, gravity=(0, 0, -9.81),
              contact=ContactModel(restitution=0.3, friction=0.5))
    w.add_particles([[0, 0, 0.999 * R]], R)
    vw = np.array([0.0, 0.0, 0.02])
    k = w.add_wall((0, 0, 0), (0, 0, 1), velocity=vw)
    n = 20000
    w.step(n)
    np.testing.assert_allclose(w.walls[0][k], n * w.dt * vw, rtol=1e-9)
    np.testing.assert_allclose(w.walls[1][k], [0, 0, 1])
    assert w.velocities[0, 2] == pytest.approx(0.02, rel=0.05)
    assert w.positions[0, 2] > 0.9 * R + 0.5 * n * w.dt * vw[2]
    # a conveyor (floor moving sideways) drags a sphere by friction
    c = World(dim=2, dt=1e-6, gravity=(0, -9.81), contact=ContactModel(friction=0.5))
    c.add_particles([[0, 0.999 * R]], R)
    c.add_wall((0, 0), (0, 1), velocity=(0.1, 0.0))
    c.step(20000)
    assert c.velocities[0, 0] > 0.01
    assert c.angular_velocities[0] > 0  # friction at the bottom spins it anticlockwise
    # a tilted wall normal is normalised
    t = World(dim=2)
    t.add_wall((0, 0), (3.0, 4.0))
    np.testing.assert_allclose(t.walls[1][0], [0.6, 0.8])


def test_scale_box_deforms_the_periodic_box_affinely():
    # two spheres (r = 0.5) 1.8 apart in a periodic x-length of 8: no contact (the images
    # are 6.2 apart). Halving the x-length maps them to 0.9 apart in a box of 4: they
    # overlap by 0.1, and their images (3.1 apart) still do not touch
    w = World(dim=3, dt=1e-3, contact=ContactModel(stiffness=1.0, friction=0.3),
              periodic=[(-1.0, 7.0), (0.0, 6.0), None])
    w.add_particles(np.array([[0.0, 3.0, 0.0], [1.8, 3.0, 0.0]]), 0.5, density=1.0)
    w.step(1)
    assert len(w.contacts().pairs) == 0
    assert w.box_lengths.tolist() == [8.0, 6.0, 0.0]
    w.scale_box([0.5, 1.0, 1.0])
    assert w.box_lengths.tolist() == [4.0, 6.0, 0.0]
    # coordinates scale about the box's lower corner (x = -1)
    assert np.allclose(w.positions[:, 0], [-0.5, 0.4])
    w.step(1)
    c = w.contacts()
    assert len(c.pairs) == 1 and c.overlaps[0] == pytest.approx(0.1, abs=1e-3)
    with pytest.raises(ValueError, match=r"factors\[2\]=2.0: axis 2 is not periodic"):
        w.scale_box([1.0, 1.0, 2.0])
    with pytest.raises(ValueError, match=r"factors\[0\]=0.0 is outside the valid range"):
        w.scale_box([0.0, 1.0, 1.0])


def _snapshot(w: World) -> dict:
    s = w.get_state()
    s.update(positions=w.positions.copy(), n=w.n, n_walls=w.n_walls)
    return s


def _assert_unchanged(w: World, before: dict) -> None:
    after = _snapshot(w)
    assert set(after) == set(before)
    for k, v in before.items():
        if isinstance(v, np.ndarray):
            assert v.dtype == after[k].dtype and np.array_equal(v, after[k]), k
        else:
            assert v == after[k], k


def test_set_state_refuses_another_worlds_state_and_changes_nothing():
    """A 3D state into a 2D world, another particle count in a broken state, a disc world's
    state into a sphere world, a periodic one into a closed one: each refused with what
    differs, the world unchanged (and a good state restores as before)."""
    w2 = random_gas(dim=2, n=20, seed=1)
    w2.step(5)
    good = w2.get_state()
    w2.step(5)
    before = _snapshot(w2)
    bad = {"dim": (random_gas(dim=3, n=20, seed=1).get_state(), r"state\['dim'\]=3 .*dim=2"),
           "thickness": (random_gas(dim=2, n=20, seed=1, thickness=1e-3).get_state(),
                         r"state\['thickness'\]=0.001"),
           "periodic": (random_gas(dim=2, n=20, seed=1, periodic=[(0.0, 1.0), None])
                        .get_state(), r"state\['periodic'\]=\(True, False, False\)")}
    torn = dict(good, _v=good["_v"][:-1])
    bad["rows"] = (torn, r"state\['_v'\] has 19 rows for 20 particles")
    bad["dtype"] = (dict(good, _fixed=good["_fixed"].astype(np.int64)),
                    r"state\['_fixed'\] must be a uint8 array")
    bad["missing"] = ({k: v for k, v in good.items() if k != "dim"}, r"lacks \['dim'\]")
    bad["index"] = (dict(good, _ids=good["_ids"][::-1] * 2), "not a permutation")
    for state, match in bad.values():
        with pytest.raises(ValueError, match=match):
            w2.set_state(state)
        _assert_unchanged(w2, before)
    with pytest.raises(TypeError, match="must be a dict"):
        w2.set_state([1, 2])
    w2.set_state(good)
    assert w2.steps == 5
    # loading into an empty world of the same kind (dim, box) stays allowed
    empty = World(dim=2, dt=1e-9)
    empty.set_state(good)
    assert empty.n == 20 and np.array_equal(empty.positions, w2.positions)


@pytest.mark.parametrize("dim", [2, 3])
def test_nonfinite_fixed_particle_is_a_simulation_error(dim):
    """A fixed particle moves with its prescribed velocity: a NaN in that velocity (or
    its position) stops the run with a SimulationError, never a NaN state."""
    w = World(dim=dim, dt=1e-5, gravity=(0.0,) * dim,
              contact=ContactModel(stiffness=1e3, restitution=0.5, friction=0.3))
    x = np.zeros((3, dim))
    x[:, 0] = [0.0, 0.05, 0.1]
    ids = w.add_particles(x, 0.01, density=1000.0)
    w.set_fixed(ids[:1])
    w.step(5)
    w._v[0, 0] = np.nan
    with pytest.raises(SimulationError, match="diverged"):
        w.step(50)
    w2 = World(dim=dim, dt=1e-5, gravity=(0.0,) * dim,
               contact=ContactModel(stiffness=1e3, restitution=0.5, friction=0.3))
    w2.add_particles(x, 0.01, density=1000.0, fixed=True)
    w2._x[1, 0] = np.inf
    with pytest.raises(SimulationError, match="diverged"):
        w2.step(50)


THREADS_SCRIPT = """
import hashlib, sys
import numpy as np
import numba
from jamgym import ContactModel, World
dim, R = int(sys.argv[1]), 1e-3
out = []
for threads in (1, 3, 7):
    numba.set_num_threads(threads)
    w = World(dim=dim, dt=5e-6, gravity=(0.0,) * (dim - 1) + (-9.81,), skin=0.1 * R,
              contact=ContactModel(stiffness=2e4, restitution=0.5, friction=0.5,
                                   rolling_friction=0.05), parallel=True)
    rng = np.random.default_rng(3)
    side = 6
    grid = np.stack(np.meshgrid(*[np.arange(side)] * dim, indexing="ij"), -1)
    x = (grid.reshape(-1, dim) + 0.5) * 2.02 * R + rng.uniform(-0.01, 0.01, (side**dim, dim)) * R
    w.add_particles(x, R * rng.uniform(0.9, 1.0, len(x)))
    e = np.eye(dim)
    w.add_wall(np.zeros(dim), e[-1], velocity=0.02 * e[0])
    w.step(6000)
    out.append(hashlib.sha256(np.concatenate([w.positions.ravel(), w.velocities.ravel()])
                              .tobytes()).hexdigest())
print(" ".join(out))
"""


@pytest.mark.parametrize("dim", [2, 3])
def test_parallel_kernels_do_not_depend_on_the_thread_count(dim):
    """One, three and seven threads (more than this machine's cores: Numba's pool is
    sized by NUMBA_NUM_THREADS) give the same trajectory bit for bit."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_NUM_THREADS": "7"}
    out = subprocess.run([sys.executable, "-c", THREADS_SCRIPT, str(dim)], env=env,
                         capture_output=True, text=True, timeout=600, check=True)
    hashes = out.stdout.split()
    assert len(hashes) == 3 and len(set(hashes)) == 1, hashes
