"""3D pressure surfaces (``World.add_pressure_surface``): forces against the gradient of an
independent volume (scipy's convex hull), closure invariants, and the static virial
identity of a pressurised spring-network shell."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jamgym import ContactModel, World, step_worlds
from jamgym.kernels.bonded import pressure_forces_3d, surface_volume


def icosphere(subdiv: int = 1):
    """Unit icosphere: (vertices (n, 3), outward triangles (m, 3), edges (k, 2))."""
    t = (1.0 + 5**0.5) / 2.0
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t),
         (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
         (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
         (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    verts = [np.array(p, dtype=float) / np.linalg.norm(p) for p in v]
    for _ in range(subdiv):
        mid: dict = {}

        def m(a, b, mid=mid):
            key = (min(a, b), max(a, b))
            if key not in mid:
                p = verts[a] + verts[b]
                verts.append(p / np.linalg.norm(p))
                mid[key] = len(verts) - 1
            return mid[key]

        f = [tri for a, b, c in f for tri in
             ((a, m(a, b), m(c, a)), (b, m(b, c), m(a, b)), (c, m(c, a), m(b, c)),
              (m(a, b), m(b, c), m(c, a)))]
    x = np.array(verts)
    tri = np.array(f, dtype=np.int64)
    # orient every triangle outward
    n = np.cross(x[tri[:, 1]] - x[tri[:, 0]], x[tri[:, 2]] - x[tri[:, 0]])
    flip = (n * x[tri].mean(axis=1)).sum(axis=1) < 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    edges = np.unique(np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]),
                              axis=1), axis=0)
    return x, tri, edges


def test_pressure_forces_are_minus_p_grad_of_the_enclosed_volume():
    from scipy.spatial import ConvexHull

    x0, tri, _ = icosphere(1)
    rng = np.random.default_rng(0)
    x = x0 * (1.0 + 0.02 * rng.standard_normal((len(x0), 1)))  # still convex
    x = x + 0.3  # off the origin: the result must not depend on it
    inv = np.arange(len(x))
    p = 2.5e3
    f = np.zeros_like(x)
    pressure_forces_3d(x, f, inv, tri, p)
    assert surface_volume(x, inv, tri) == pytest.approx(ConvexHull(x).volume, rel=1e-12)
    h = 1e-6
    fd = np.zeros_like(x)
    for i in range(len(x)):
        for k in range(3):
            xp, xm = x.copy(), x.copy()
            xp[i, k] += h
            xm[i, k] -= h
            fd[i, k] = -p * (ConvexHull(xp).volume - ConvexHull(xm).volume) / (2 * h)
    np.testing.assert_allclose(f, fd, rtol=1e-5, atol=1e-9 * p)
    # a closed surface: no net force and no net moment
    assert np.abs(f.sum(axis=0)).max() < 1e-12 * p
    assert np.abs(np.cross(x, f).sum(axis=0)).max() < 1e-12 * p


def test_pressurised_shell_satisfies_the_virial_identity():
    """A closed shell of particles tied by springs along its edges, relaxed under external
    pressure p: statics require ``sum_bonds k (l - l0) l = -3 p V`` (the virial of a
    uniform dilation), and the shell shrinks."""
    x0, tri, edges = icosphere(2)
    R = 0.02
    k = 50.0
    w = World(dim=3, dt=1e-5, gravity=(0.0, 0.0, 0.0),
              contact=ContactModel(stiffness=1.0, restitution=0.5, friction=0.0))
    ids = w.add_particles(R * x0, 1e-4, density=1000.0)
    w.set_mass(ids, 1e-4)
    l0 = np.linalg.norm(R * (x0[edges[:, 1]] - x0[edges[:, 0]]), axis=1)
    w.add_bonds(edges, k, 0.0)
    w.add_pressure_surface(tri)
    p = 200.0
    w.pressure = p
    w.damping_rate = 200.0
    from scipy.spatial import ConvexHull

    v0 = w.bonded_energy()["pressure_volume"]
    assert v0 == pytest.approx(ConvexHull(w.positions).volume, rel=1e-12)
    assert v0 == pytest.approx(4 / 3 * math.pi * R**3, rel=0.04)  # 320 flat faces
    w.dt = 0.2 * 2.0 / math.sqrt(4 * 6 * k / 1e-4)
    for _ in range(200):
        w.run(0.01)
        if np.abs(w.velocities).max() < 1e-9:
            break
    x = w.positions
    lv = np.linalg.norm(x[edges[:, 1]] - x[edges[:, 0]], axis=1)
    virial = float((k * (lv - l0) * lv).sum())
    v = w.bonded_energy()["pressure_volume"]
    assert v < 0.99 * v0
    assert virial == pytest.approx(-3 * p * v, rel=1e-4)
    # the batch path integrates the same surface forces
    a = w.get_state()
    w.step(100)
    other = World(dim=3, dt=w.dt, gravity=(0.0, 0.0, 0.0),
                  contact=ContactModel(stiffness=1.0, restitution=0.5, friction=0.0))
    other.set_state(a)
    other.pressure = p
    other.damping_rate = 200.0
    assert step_worlds([other], [100]) == [None]
    np.testing.assert_array_equal(other.positions, w.positions)


def test_add_pressure_surface_errors():
    w2 = World(dim=2)
    w2.add_particles([[0, 0], [1, 0], [0, 1]], 0.1)
    with pytest.raises(ValueError, match="3D"):
        w2.add_pressure_surface([[0, 1, 2]])
    w3 = World(dim=3)
    w3.add_particles([[0, 0, 0], [1, 0, 0], [0, 1, 0]], 0.1)
    with pytest.raises(ValueError, match=r"indices in \[0, 2\]"):
        w3.add_pressure_surface([[0, 1, 3]])
    with pytest.raises(ValueError, match="repeats a vertex"):
        w3.add_pressure_surface([[0, 1, 1]])
