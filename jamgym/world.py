"""`World`: a generic 2D/3D discrete element method engine on Numba kernels.

The class owns flat struct-of-arrays state (three components per vector in 2D too; the z
components stay zero) and calls the compiled kernels in ``jamgym.kernels``. Particles are
reordered internally by cell at neighbour-list rebuilds for memory locality; every public
array and index is in the user's order (the order particles were added).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from . import detmath as _dm
from ._checks import as_indices, as_points, as_vector, check_choice, check_int, check_real
from .config import ContactModel
from .kernels import contact as _ck
from .kernels import integrate as _ik
from .kernels import rod as _rod

__all__ = ["World", "Contacts", "SimulationError", "step_worlds"]


class SimulationError(FloatingPointError):
    """The simulation became non-finite (diverged); ``step`` and ``particle`` say where."""

    def __init__(self, message: str, step: int, particle: int):
        super().__init__(message)
        self.step = step
        self.particle = particle


class Contacts(NamedTuple):
    """Touching pairs. ``pairs[m] = (i, j)`` (user indices; for wall contacts j is the wall
    index), ``overlaps`` (m), ``normals`` unit i->j, ``normal_forces`` (N, > 0 repulsive,
    the magnitude on j along the normal), ``tangential_forces`` (N, on j), ``energies`` (J,
    elastic energy stored in the contact)."""

    pairs: np.ndarray
    overlaps: np.ndarray
    normals: np.ndarray
    normal_forces: np.ndarray
    tangential_forces: np.ndarray
    energies: np.ndarray


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


class World:
    """A DEM world of spheres (or discs) with contacts, walls, gravity and external forces.

    Args:
        dim: 2 (planar; spheres moving in the plane) or 3.
        dt: time step, s. Must not exceed ``dt_safety`` times the critical step of the
            stiffest contact (checked when stepping; see :attr:`critical_dt`).
        gravity: gravitational acceleration vector, m/s^2 (``dim`` components).
        contact: the contact law (:class:`ContactModel`).
        integrator: ``"euler"`` (semi-implicit Euler, the proposal's scheme) or ``"verlet"``.
        skin: Verlet skin, m (default half the largest radius).
        periodic: per axis ``None`` or ``(lo, hi)`` for a periodic box along that axis.
        thickness: in 2D, give a disc thickness (m) to use disc mass ``rho pi r^2 t`` and
            inertia ``m r^2 / 2`` instead of spheres.
        dt_safety: fraction of the critical time step that ``dt`` may reach, in (0, 1].
        sort: reorder particles by cell at each rebuild (faster for large systems).
        max_speed: a particle faster than this (m/s) counts as a diverged simulation
            (:class:`SimulationError`); default: only non-finite values and speeds above
            :attr:`RUNAWAY_SPEED` do.
        parallel: use the multi-core kernels (``prange``; bit-identical results for any
            thread count). ``None`` chooses them when Numba has more than one thread and
            there are at least ``PARALLEL_MIN_PARTICLES`` particles.
    """

    PARALLEL_MIN_PARTICLES = 2000
    #: m/s: the speed of light; a particle faster than this has diverged, whatever
    #: ``max_speed`` says (a runaway stays finite for many steps before it overflows)
    RUNAWAY_SPEED = 299_792_458.0

    def __init__(self, dim: int = 3, dt: float = 1e-5, gravity: Sequence[float] | None = None,
                 contact: ContactModel | None = None, integrator: str = "euler",
                 skin: float | None = None,
                 periodic: Sequence[tuple[float, float] | None] | None = None,
                 thickness: float | None = None, dt_safety: float = 0.5,
                 sort: bool = True, parallel: bool | None = None,
                 max_speed: float | None = None) -> None:
        self._dim = check_int("dim", dim, 2, 3)
        self._dt = check_real("dt", dt, 0.0, None, lo_open=True)
        if gravity is None:
            gravity = (0.0,) * self._dim
        g = as_vector("gravity", gravity, self._dim)
        self._g = np.zeros(3)
        self._g[: self._dim] = g
        if contact is None:
            contact = ContactModel()
        if not isinstance(contact, ContactModel):
            raise TypeError(f"contact must be a ContactModel, got {type(contact).__name__}")
        self._contact = contact
        self._integrator = check_choice("integrator", integrator, ("euler", "verlet"))
        self._skin_arg = None if skin is None else check_real("skin", skin, 0.0, None,
                                                              lo_open=True)
        self._dt_safety = check_real("dt_safety", dt_safety, 0.0, 1.0, lo_open=True)
        self._sort = bool(sort)
        self._parallel = None if parallel is None else bool(parallel)
        self.max_speed = max_speed
        if thickness is not None:
            if self._dim != 2:
                raise ValueError(f"thickness={thickness!r} is only valid for dim=2")
            thickness = check_real("thickness", thickness, 0.0, None, lo_open=True)
        self._thickness = thickness
        self._period = np.zeros(3)
        self._box_lo = np.zeros(3)
        if periodic is not None:
            if len(periodic) != self._dim:
                raise ValueError(f"periodic must have {self._dim} entries (one per axis), "
                                 f"got {len(periodic)}")
            for a, p in enumerate(periodic):
                if p is None:
                    continue
                lo, hi = (check_real(f"periodic[{a}][0]", p[0]),
                          check_real(f"periodic[{a}][1]", p[1]))
                if hi <= lo:
                    raise ValueError(f"periodic[{a}]=({lo}, {hi}) needs hi > lo")
                self._period[a] = hi - lo
                self._box_lo[a] = lo

        n = 0
        self._x = np.zeros((n, 3))
        self._v = np.zeros((n, 3))
        self._w = np.zeros((n, 3))
        self._f = np.zeros((n, 3))
        self._t = np.zeros((n, 3))
        self._fext = np.zeros((n, 3))
        self._xref = np.zeros((n, 3))
        self._rad = np.zeros(n)
        self._inv_m = np.zeros(n)
        self._inv_I = np.zeros(n)
        self._fixed = np.zeros(n, dtype=np.uint8)
        self._ids = np.zeros(n, dtype=np.int64)
        self._mass_by_id = np.zeros(n)
        self._rho_by_id = np.zeros(n)
        self._wp = np.zeros((0, 3))
        self._wn = np.zeros((0, 3))
        self._wv = np.zeros((0, 3))
        self._whist = np.zeros((0, 0, 3))
        self._wrhist = np.zeros((0, 0, 3))
        self._start = np.zeros(1, dtype=np.int64)
        self._nbr = np.zeros(0, dtype=np.int64)
        self._hist = np.zeros((0, 3))
        self._rhist = np.zeros((0, 3))
        self._excl = np.zeros((0, 2), dtype=np.int64)
        # bonded tables (user indices); see kernels/bonded.py
        self._bidx = np.zeros((0, 2), dtype=np.int64)
        self._bpar = np.zeros((0, 4))  # k, c, L0, tension-only flag
        self._tidx = np.zeros((0, 3), dtype=np.int64)
        self._tpar = np.zeros((0, 5))
        self._pidx = np.zeros((0, 2), dtype=np.int64)
        self._pdepth = np.zeros(0)
        self._tnode = np.zeros(0, dtype=np.int64)
        self._tanchor = np.zeros((0, 3))
        self._ttension = np.zeros(0)
        self._bscal = np.zeros(2)  # pressure (Pa), background damping rate (1/s)
        # 3D discrete elastic rods; see kernels/rod.py
        self._redge = np.zeros((0, 2), dtype=np.int64)
        self._rjoint = np.zeros((0, 2), dtype=np.int64)
        self._rstate = np.zeros((0, _rod.N_STATE))
        self._rjpar = np.zeros((0, _rod.N_JPAR))
        self._rods: list[tuple[int, int]] = []  # first edge, edge count
        self._ptri = np.zeros((0, 3), dtype=np.int64)  # 3D pressure surfaces
        self._need_rebuild = True
        self._have_forces = False
        self._inv_cache: np.ndarray | None = None
        self._dt_checked = False
        self._time = 0.0
        self._steps = 0
        self.rebuilds = 0
        self._cp = contact.pair_params()
        self._wcp = contact.wall_params()

    # ------------------------------------------------------------------ properties
    @property
    def dim(self) -> int:
        """Spatial dimension (2 or 3)."""
        return self._dim

    @property
    def dt(self) -> float:
        """Time step, s."""
        return self._dt

    @dt.setter
    def dt(self, value: float) -> None:
        self._dt = check_real("dt", value, 0.0, None, lo_open=True)
        self._dt_checked = False

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return self._time

    @property
    def steps(self) -> int:
        """Number of steps taken."""
        return self._steps

    @property
    def n(self) -> int:
        """Number of particles."""
        return self._rad.shape[0]

    @property
    def n_walls(self) -> int:
        """Number of planar walls."""
        return self._wp.shape[0]

    @property
    def contact(self) -> ContactModel:
        """The contact law."""
        return self._contact

    @contact.setter
    def contact(self, model: ContactModel) -> None:
        if not isinstance(model, ContactModel):
            raise TypeError(f"contact must be a ContactModel, got {type(model).__name__}")
        self._contact = model
        self._cp = model.pair_params()
        self._wcp = model.wall_params()
        self._dt_checked = False

    @property
    def skin(self) -> float:
        """Verlet skin, m."""
        if self._skin_arg is not None:
            return self._skin_arg
        return 0.5 * float(self._rad.max()) if self.n else 1e-3

    @property
    def parallel(self) -> bool:
        """Whether stepping uses the multi-core kernels."""
        if self._parallel is not None:
            return self._parallel
        import numba

        return numba.get_num_threads() > 1 and self.n >= self.PARALLEL_MIN_PARTICLES

    @parallel.setter
    def parallel(self, value: bool | None) -> None:
        self._parallel = None if value is None else bool(value)

    @property
    def max_speed(self) -> float | None:
        """Speed (m/s) above which stepping reports divergence, or None."""
        return self._max_speed

    @max_speed.setter
    def max_speed(self, value: float | None) -> None:
        self._max_speed = None if value is None else check_real("max_speed", value, 0.0, None,
                                                                lo_open=True)

    @property
    def gravity(self) -> np.ndarray:
        """Gravity vector, m/s^2."""
        return _readonly(self._g[: self._dim].copy())

    def _inv(self) -> np.ndarray:
        """user index -> internal index."""
        if self._inv_cache is None:
            inv = np.empty(self.n, dtype=np.int64)
            inv[self._ids] = np.arange(self.n)
            self._inv_cache = inv
        return self._inv_cache

    def _user(self, a: np.ndarray) -> np.ndarray:
        out = np.empty_like(a)
        out[self._ids] = a
        return out

    @property
    def positions(self) -> np.ndarray:
        """Particle centres, m, shape (n, dim) (read-only copy, user order)."""
        return _readonly(self._user(self._x)[:, : self._dim])

    @property
    def velocities(self) -> np.ndarray:
        """Particle velocities, m/s, shape (n, dim)."""
        return _readonly(self._user(self._v)[:, : self._dim])

    @property
    def angular_velocities(self) -> np.ndarray:
        """Angular velocities, rad/s: shape (n, 3) in 3D, (n,) (about z) in 2D."""
        w = self._user(self._w)
        return _readonly(w[:, 2].copy() if self._dim == 2 else w)

    @property
    def forces(self) -> np.ndarray:
        """Net non-gravitational force on each particle at the last evaluation, N."""
        return _readonly(self._user(self._f)[:, : self._dim])

    @property
    def torques(self) -> np.ndarray:
        """Net contact torque on each particle at the last evaluation, N m: shape (n, 3) in
        3D, (n,) (about z) in 2D."""
        t = self._user(self._t)
        return _readonly(t[:, 2].copy() if self._dim == 2 else t)

    @property
    def radii(self) -> np.ndarray:
        """Particle radii, m."""
        return _readonly(self._user(self._rad))

    @property
    def masses(self) -> np.ndarray:
        """Particle masses, kg."""
        return _readonly(self._mass_by_id.copy())

    @property
    def fixed(self) -> np.ndarray:
        """Boolean mask of fixed particles (they move only with their prescribed velocity)."""
        return _readonly(self._user(self._fixed).astype(bool))

    # ------------------------------------------------------------------ building
    def add_particles(self, positions, radii, density: float | Sequence[float] = 2500.0,
                      velocities=None, angular_velocities=None, fixed=False) -> np.ndarray:
        """Add particles; returns their (user) indices.

        Args:
            positions: (k, dim) centres, m.
            radii: scalar or (k,) radii, m (> 0).
            density: scalar or (k,) density, kg/m^3 (> 0).
            velocities: optional (k, dim), m/s.
            angular_velocities: optional, rad/s: (k, 3) in 3D, (k,) in 2D.
            fixed: bool or (k,) bools; fixed particles are not integrated.
        """
        d = self._dim
        x = as_points("positions", positions, d)
        k = x.shape[0]
        r = np.broadcast_to(np.asarray(radii, dtype=np.float64), (k,)).copy() \
            if np.ndim(radii) == 0 else np.asarray(radii, dtype=np.float64)
        if r.shape != (k,):
            raise ValueError(f"radii must be a scalar or have shape ({k},), got {r.shape}")
        bad = ~(np.isfinite(r) & (r > 0))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"radii[{i}]={float(r[i])!r} is outside the valid range (0, inf)")
        rho = np.broadcast_to(np.asarray(density, dtype=np.float64), (k,)).copy() \
            if np.ndim(density) == 0 else np.asarray(density, dtype=np.float64)
        if rho.shape != (k,):
            raise ValueError(f"density must be a scalar or have shape ({k},), got {rho.shape}")
        bad = ~(np.isfinite(rho) & (rho > 0))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"density[{i}]={float(rho[i])!r} is outside the valid range "
                             "(0, inf)")
        v = np.zeros((k, d)) if velocities is None else as_points("velocities", velocities, d, k)
        w3 = np.zeros((k, 3))
        if angular_velocities is not None:
            if d == 2:
                wz = np.asarray(angular_velocities, dtype=np.float64).reshape(-1)
                if wz.shape != (k,) or not np.isfinite(wz).all():
                    raise ValueError(f"angular_velocities must be {k} finite values in 2D")
                w3[:, 2] = wz
            else:
                w3 = as_points("angular_velocities", angular_velocities, 3, k)
        fx = np.asarray(fixed, dtype=bool)
        if fx.shape not in ((), (k,)):
            raise ValueError(f"fixed must be a bool or have shape ({k},), got {fx.shape}")
        fx = np.broadcast_to(fx, (k,)).astype(np.uint8)

        if self._thickness is not None:
            m = rho * math.pi * r**2 * self._thickness
            inertia = 0.5 * m * r**2
        else:
            m = rho * (4.0 / 3.0) * math.pi * r**3
            inertia = 0.4 * m * r**2
        inv_m = np.where(fx > 0, 0.0, 1.0 / m)
        inv_i = np.where(fx > 0, 0.0, 1.0 / inertia)
        x3 = np.zeros((k, 3))
        x3[:, :d] = x
        v3 = np.zeros((k, 3))
        v3[:, :d] = v
        if self._dim == 2:
            w3[:, :2] = 0.0
        n0 = self.n
        ids = np.arange(n0, n0 + k, dtype=np.int64)
        cat = np.concatenate
        self._x = cat([self._x, x3])
        self._v = cat([self._v, v3])
        self._w = cat([self._w, w3])
        self._f = cat([self._f, np.zeros((k, 3))])
        self._t = cat([self._t, np.zeros((k, 3))])
        self._fext = cat([self._fext, np.zeros((k, 3))])
        self._xref = cat([self._xref, x3])
        self._rad = cat([self._rad, r])
        self._inv_m = cat([self._inv_m, inv_m])
        self._inv_I = cat([self._inv_I, inv_i])
        self._fixed = cat([self._fixed, fx])
        self._ids = cat([self._ids, ids])
        self._mass_by_id = cat([self._mass_by_id, m])
        self._rho_by_id = cat([self._rho_by_id, rho])
        nw = self.n_walls
        self._whist = cat([self._whist.reshape(n0, nw, 3), np.zeros((k, nw, 3))])
        self._wrhist = cat([self._wrhist.reshape(n0, nw, 3), np.zeros((k, nw, 3))])
        self._structure_changed()
        return ids

    def add_wall(self, point, normal, velocity=None) -> int:
        """Add an infinite rigid plane through ``point`` whose unit ``normal`` points into
        the domain; optional constant ``velocity`` (m/s). Returns the wall index."""
        d = self._dim
        p = as_vector("point", point, d)
        nrm = as_vector("normal", normal, d)
        ln = float(np.linalg.norm(nrm))
        if ln == 0.0:
            raise ValueError(f"normal={nrm.tolist()} must be a non-zero vector")
        vel = np.zeros(d) if velocity is None else as_vector("velocity", velocity, d)
        p3, n3, v3 = np.zeros(3), np.zeros(3), np.zeros(3)
        p3[:d], n3[:d], v3[:d] = p, nrm / ln, vel
        self._wp = np.concatenate([self._wp, p3[None]])
        self._wn = np.concatenate([self._wn, n3[None]])
        self._wv = np.concatenate([self._wv, v3[None]])
        n = self.n
        nw = self.n_walls - 1
        self._whist = np.concatenate([self._whist.reshape(n, nw, 3), np.zeros((n, 1, 3))], 1)
        self._wrhist = np.concatenate([self._wrhist.reshape(n, nw, 3), np.zeros((n, 1, 3))], 1)
        self._have_forces = False
        return self.n_walls - 1

    @property
    def walls(self) -> tuple[np.ndarray, np.ndarray]:
        """(points, unit normals) of the walls, shape (n_walls, dim) each."""
        d = self._dim
        return _readonly(self._wp[:, :d].copy()), _readonly(self._wn[:, :d].copy())

    def exclude_pairs(self, pairs) -> None:
        """Never let the listed particle pairs (user indices, shape (m, 2)) touch."""
        p = as_indices("pairs", pairs).reshape(-1, 2)
        if p.size and (p.min() < 0 or p.max() >= self.n):
            raise ValueError(f"exclude_pairs: indices must be in [0, {self.n - 1}]")
        if (p[:, 0] == p[:, 1]).any():
            raise ValueError("exclude_pairs: a particle cannot be paired with itself")
        self._excl = np.ascontiguousarray(np.concatenate([self._excl, p]))
        self._need_rebuild = True

    # ------------------------------------------------------------------ bonded interactions
    def add_bonds(self, pairs, stiffness, damping=0.0, rest_length=None,
                  exclude_contact: bool = True, tension_only: bool = False) -> np.ndarray:
        """Add Kelvin-Voigt bonds ``F = (k (l - L0) + c dl/dt) e`` between particle pairs.

        Args:
            pairs: (m, 2) user indices.
            stiffness: k, N/m (scalar or (m,)).
            damping: c, N s/m (scalar or (m,)).
            rest_length: L0, m (default: the current distance).
            exclude_contact: bonded particles do not also touch by contact.
            tension_only: the bond pulls but never pushes (a cable or a slack membrane).
        Returns the bond indices.
        """
        p = self._pairs("pairs", pairs, 2)
        m = len(p)
        k = self._per_item("stiffness", stiffness, m, lo_open=True)
        c = self._per_item("damping", damping, m)
        x = self._user(self._x)
        if rest_length is None:
            l0 = np.linalg.norm(x[p[:, 1]] - x[p[:, 0]], axis=1)
        else:
            l0 = self._per_item("rest_length", rest_length, m, lo_open=True)
        if (l0 <= 0).any():
            raise ValueError("add_bonds: bonded particles must not coincide (rest length 0)")
        b0 = len(self._bidx)
        self._bidx = np.concatenate([self._bidx, p])
        flag = np.full(m, 1.0 if tension_only else 0.0)
        self._bpar = np.concatenate([self._bpar, np.stack([k, c, l0, flag], axis=1)])
        if exclude_contact:
            self.exclude_pairs(p)
        self._have_forces = False
        self._dt_checked = False
        return np.arange(b0, b0 + m)

    def add_bending(self, triplets, bending_stiffness, rest_curvature=0.0,
                    clamp_direction=None) -> np.ndarray:
        """Planar (dim=2) discrete-elastic-rod bending at the middle node of each triplet.

        Energy ``EI (kappa - kappa0)^2 lbar / 2``, ``kappa = 2 tan(phi / 2) / lbar``, with
        ``phi`` the signed turning angle and ``lbar`` the rest Voronoi length (mean of the
        two rest edge lengths). A triplet whose first index is -1 clamps node b: the rod's
        tangent there is held along ``clamp_direction`` and b's Voronoi length is half its
        edge (b is the rod's end).

        Args:
            triplets: (m, 3) user indices (a, b, c); a may be -1 for a clamp.
            bending_stiffness: EI, N m^2 (scalar or (m,)).
            rest_curvature: kappa0, 1/m (scalar or (m,)).
        """
        if self._dim != 2:
            raise ValueError("add_bending is the planar (dim=2) rod; use dim=2")
        t = as_indices("triplets", triplets).reshape(-1, 3)
        if t.size and (t[:, 1:].min() < 0 or t.max() >= self.n or t[:, 0].min() < -1):
            raise ValueError(f"add_bending: indices must be in [0, {self.n - 1}] (-1 for a "
                             "clamped first node)")
        m = len(t)
        ei = self._per_item("bending_stiffness", bending_stiffness, m, lo_open=True)
        k0 = self._per_item("rest_curvature", rest_curvature, m, lo=None)
        x = self._user(self._x)
        l2 = np.linalg.norm(x[t[:, 2]] - x[t[:, 1]], axis=1)
        e1 = np.zeros((m, 2))
        clamp = t[:, 0] < 0
        if clamp.any():
            if clamp_direction is None:
                raise ValueError("add_bending: a triplet with a = -1 needs clamp_direction")
            dvec = as_vector("clamp_direction", clamp_direction, 2)
            dvec = dvec / np.linalg.norm(dvec)
            e1[clamp] = dvec[None, :] * l2[clamp, None]
        free = ~clamp
        e1[free] = (x[t[free, 1]] - x[t[free, 0]])[:, :2]
        l1 = np.linalg.norm(e1, axis=1)
        # a clamped node is the end of the rod: only the half edge after it is its region
        lbar = np.where(clamp, 0.5 * l2, 0.5 * (l1 + l2))
        # kappa0 = 2 tan(phi0 / 2) / lbar
        tpar = np.stack([ei, lbar, 0.5 * k0 * lbar, e1[:, 0], e1[:, 1]], axis=1)
        q0 = len(self._tidx)
        self._tidx = np.concatenate([self._tidx, t])
        self._tpar = np.concatenate([self._tpar, tpar])
        self._have_forces = False
        self._dt_checked = False
        return np.arange(q0, q0 + m)

    def add_pressure_loop(self, nodes, depth: float = 1.0) -> np.ndarray:
        """A closed counter-clockwise loop of particles (dim=2) loaded by :attr:`pressure`.

        Each edge of length l carries ``-p depth l n_out``; ``depth`` (m) is the
        out-of-plane extent. Returns the edge indices.
        """
        if self._dim != 2:
            raise ValueError("add_pressure_loop is planar (dim=2)")
        nd = as_indices("nodes", nodes).reshape(-1)
        if len(nd) < 3 or nd.min() < 0 or nd.max() >= self.n:
            raise ValueError(f"add_pressure_loop: need >= 3 nodes in [0, {self.n - 1}]")
        depth = check_real("depth", depth, 0.0, None, lo_open=True)
        edges = np.stack([nd, np.roll(nd, -1)], axis=1)
        e0 = len(self._pidx)
        self._pidx = np.concatenate([self._pidx, edges])
        self._pdepth = np.concatenate([self._pdepth, np.full(len(edges), depth)])
        self._have_forces = False
        return np.arange(e0, e0 + len(edges))

    def add_pressure_surface(self, triangles) -> np.ndarray:
        """Triangles (a, b, c) of a surface of particles (dim=3) loaded by :attr:`pressure`.

        Each triangle carries ``-p A n`` (its area-weighted normal, ``(b - a) x (c - a) / 2``:
        orient them outward), a third on each vertex. On a closed surface this is the
        pressure of ``p V``, ``V`` the enclosed volume (``bonded_energy()
        ["pressure_volume"]``). Returns the triangle indices.
        """
        if self._dim != 3:
            raise ValueError("add_pressure_surface is 3D (dim=3); use add_pressure_loop in 2D")
        t = as_indices("triangles", triangles).reshape(-1, 3)
        if len(t) == 0 or t.min() < 0 or t.max() >= self.n:
            raise ValueError(f"add_pressure_surface: need >= 1 triangle with indices in "
                             f"[0, {self.n - 1}]")
        if ((t[:, 0] == t[:, 1]) | (t[:, 1] == t[:, 2]) | (t[:, 0] == t[:, 2])).any():
            raise ValueError("add_pressure_surface: a triangle repeats a vertex")
        q0 = len(self._ptri)
        self._ptri = np.concatenate([self._ptri, t])
        self._have_forces = False
        return np.arange(q0, q0 + len(t))

    @property
    def pressure(self) -> float:
        """Pressure difference on the pressure loops (2D) and surfaces (3D), Pa (positive
        squeezes)."""
        return float(self._bscal[0])

    @pressure.setter
    def pressure(self, value: float) -> None:
        self._bscal[0] = check_real("pressure", value)
        self._have_forces = False

    @property
    def damping_rate(self) -> float:
        """Background viscous damping rate (force ``-m rate v``), 1/s."""
        return float(self._bscal[1])

    @damping_rate.setter
    def damping_rate(self, value: float) -> None:
        self._bscal[1] = check_real("damping_rate", value, 0.0, None)
        self._have_forces = False
        self._dt_checked = False

    def add_tendon(self, node: int, anchor) -> int:
        """A tendon pulling particle ``node`` toward the fixed point ``anchor`` (m) with the
        tension set by :meth:`set_tendon_tension`. Returns the tendon index."""
        node = check_int("node", node, 0, self.n - 1)
        a = np.zeros(3)
        a[: self._dim] = as_vector("anchor", anchor, self._dim)
        self._tnode = np.concatenate([self._tnode, [node]])
        self._tanchor = np.concatenate([self._tanchor, a[None]])
        self._ttension = np.concatenate([self._ttension, [0.0]])
        return len(self._tnode) - 1

    def add_rod(self, nodes, bending_stiffness, twist_stiffness: float = 0.0,
                twist_inertia=0.0, clamp_direction=None, clamp_director=None,
                closed: bool = False, closure_twist: float = 0.0) -> int:
        """A 3D discrete elastic rod (Bergou et al. 2008) through ``nodes`` (dim=3).

        Bending ``EI |kb|^2 / (2 lbar)`` at every interior node (or, anisotropic, with two
        principal stiffnesses on the material frame) and twist
        ``GJ m^2 / (2 lbar)`` between consecutive edges, each edge carrying a twist angle
        (a degree of freedom with rotational inertia ``twist_inertia``) on a reference
        frame that is parallel-transported as the edge turns (:mod:`kernels.rod`). The
        rest shape is straight and untwisted. Stretching is not included: add bonds.

        Args:
            nodes: user indices along the rod (>= 2).
            bending_stiffness: EI, N m^2, or a pair (EI1, EI2) of principal stiffnesses:
                EI1 resists deflection along the first material director ``m1`` (bending
                in the plane of the tangent and m1, rotation about ``m2 = t x m1``), EI2
                along m2; the energy ``(EI1 kappa_1^2 + EI2 kappa_2^2) / (2 lbar)`` with
                the material curvature ``(kb . m2, -kb . m1)`` averaged over the joint's
                two edges (:mod:`kernels.rod`). It couples bending to the twist angles:
                give the edges ``twist_inertia`` to let the section turn. At a clamp m1 is
                ``clamp_director``; :meth:`rod_frames` reports m1 of every edge.
            twist_stiffness: GJ, N m^2 (0: no twist energy).
            twist_inertia: rotational inertia of each edge about its tangent, kg m^2
                (``rho J l``; scalar or one per edge; 0 holds that edge's twist fixed).
            clamp_direction: clamp the rod before its first node: the tangent there is
                held along this vector and the material frame at its base is
                ``clamp_director`` (default: any unit vector normal to it). ``None``: a
                free first end.
            closed: a ring: an edge from the last node back to the first, and a joint at
                every node (no clamp).
            closure_twist: a ring's total twist, rad, spread evenly over its joints (the
                ring's link: the closing joint carries it as an offset).

        The rod's bending and twist are not part of :attr:`critical_dt`: choose ``dt``
        below ``2 / omega`` of their stiffest mode. Returns the rod index.
        """
        if self._dim != 3:
            raise ValueError("add_rod is the 3D rod (dim=3); use add_bending in 2D")
        nd = as_indices("nodes", nodes).reshape(-1)
        if len(nd) < 2 or nd.min() < 0 or nd.max() >= self.n:
            raise ValueError(f"add_rod: need >= 2 nodes in [0, {self.n - 1}], got {len(nd)}")
        closed = bool(closed)
        if closed:
            if len(nd) < 3:
                raise ValueError(f"add_rod: a closed rod needs >= 3 nodes, got {len(nd)}")
            if clamp_direction is not None:
                raise ValueError("add_rod: a closed rod cannot be clamped")
            nd = np.concatenate([nd, nd[:1]])
        ne = len(nd) - 1
        closure_twist = check_real("closure_twist", closure_twist)
        ei, ei2 = self._bending_pair(bending_stiffness)
        gj = check_real("twist_stiffness", twist_stiffness, 0.0, None)
        inertia = self._per_item("twist_inertia", twist_inertia, ne)
        x = self._user(self._x)
        e = x[nd[1:]] - x[nd[:-1]]
        ln = np.linalg.norm(e, axis=1)
        if (ln == 0).any():
            raise ValueError("add_rod: consecutive nodes must not coincide")
        t = e / ln[:, None]
        u = np.zeros((ne, 3))
        jpar = []
        joints = []
        e0 = len(self._redge)
        if clamp_direction is not None:
            cd = as_vector("clamp_direction", clamp_direction, 3)
            cd = cd / np.linalg.norm(cd)
            if clamp_director is None:
                cu = _normal_to(cd)
            else:
                cu = as_vector("clamp_director", clamp_director, 3)
                cu = cu - _dm.dot(cu, cd) * cd
            if np.linalg.norm(cu) == 0:
                raise ValueError("add_rod: clamp_director must not be along clamp_direction")
            cu = cu / np.linalg.norm(cu)
            jp = np.zeros(_rod.N_JPAR)
            jp[[_rod.J_EI, _rod.J_EI2, _rod.J_GJ, _rod.J_LBAR]] = ei, ei2, gj, 0.5 * ln[0]
            jp[_rod.J_E:_rod.J_E + 3] = cd * ln[0]
            jp[_rod.J_U:_rod.J_U + 3] = cu
            jpar.append(jp)
            joints.append((-1, e0))
            prev_u, prev_t = cu, cd
        else:
            prev_u = _normal_to(t[0])
            prev_u /= np.linalg.norm(prev_u)
            prev_t = t[0]
        for k in range(ne):  # untwisted: each director is its predecessor transported
            uk = _parallel(prev_u, prev_t, t[k])
            u[k] = uk / np.linalg.norm(uk)
            prev_u, prev_t = u[k], t[k]
        for k in range(1, ne):
            jp = np.zeros(_rod.N_JPAR)
            jp[[_rod.J_EI, _rod.J_EI2, _rod.J_GJ, _rod.J_LBAR]] = (ei, ei2, gj,
                                                                   0.5 * (ln[k - 1] + ln[k]))
            jpar.append(jp)
            joints.append((e0 + k - 1, e0 + k))
        if closed:  # the joint at the first node, from the last edge back to the first
            jp = np.zeros(_rod.N_JPAR)
            jp[[_rod.J_EI, _rod.J_EI2, _rod.J_GJ, _rod.J_LBAR]] = (ei, ei2, gj,
                                                                   0.5 * (ln[-1] + ln[0]))
            # the reference twist there: the holonomy of the transport around the ring
            jp[_rod.J_MREF] = _rod._ref_twist(u[-1], t[-1], u[0], t[0], np.empty(3))
            jp[_rod.J_OFF] = closure_twist - jp[_rod.J_MREF]
            jpar.append(jp)
            joints.append((e0 + ne - 1, e0))
        st = np.zeros((ne, _rod.N_STATE))
        if closed:  # the closure twist spread evenly: every joint twisted by twist / ne
            st[:, _rod.S_TH] = closure_twist * np.arange(ne) / ne
        st[:, _rod.S_I] = inertia
        st[:, _rod.S_U:_rod.S_U + 3] = u
        st[:, _rod.S_T:_rod.S_T + 3] = t
        self._redge = np.concatenate([self._redge, np.stack([nd[:-1], nd[1:]], axis=1)])
        self._rjoint = np.concatenate([self._rjoint,
                                       np.array(joints, dtype=np.int64).reshape(-1, 2)])
        self._rstate = np.concatenate([self._rstate, st])
        self._rjpar = np.concatenate([self._rjpar, np.array(jpar).reshape(-1, _rod.N_JPAR)])
        self._rods.append((e0, ne))
        self._have_forces = False
        return len(self._rods) - 1

    @staticmethod
    def _bending_pair(value) -> tuple[float, float]:
        """(EI1, EI2) from ``bending_stiffness``: a scalar EI (both) or a pair."""
        a = np.asarray(value, dtype=object)
        if a.ndim == 0:
            ei = check_real("bending_stiffness", value, 0.0, None)
            return ei, ei
        if a.shape != (2,):
            raise ValueError("bending_stiffness must be EI or a pair (EI1, EI2), each in "
                             f"[0, inf), got {value!r}")
        return (check_real("bending_stiffness[0]", a[0], 0.0, None),
                check_real("bending_stiffness[1]", a[1], 0.0, None))

    def _rod_edges(self, rod: int) -> slice:
        rod = check_int("rod", rod, 0, len(self._rods) - 1)
        e0, ne = self._rods[rod]
        return slice(e0, e0 + ne)

    def rod_twist(self, rod: int) -> np.ndarray:
        """Twist angle of every edge of ``rod`` relative to its reference frame, rad."""
        return self._rstate[self._rod_edges(rod), _rod.S_TH].copy()

    def rod_twist_rate(self, rod: int) -> np.ndarray:
        """Twist rate of every edge of ``rod``, rad/s."""
        return self._rstate[self._rod_edges(rod), _rod.S_OM].copy()

    def rod_frames(self, rod: int) -> tuple[np.ndarray, np.ndarray]:
        """Material frame of every edge of ``rod``: (tangents, first material directors
        ``cos(theta) u + sin(theta) t x u``), each (n_edges, 3), as of the last step."""
        st = self._rstate[self._rod_edges(rod)]
        u = st[:, _rod.S_U:_rod.S_U + 3]
        t = st[:, _rod.S_T:_rod.S_T + 3]
        th = st[:, _rod.S_TH][:, None]
        return t.copy(), _dm.cos(th) * u + _dm.sin(th) * np.cross(t, u)

    def set_rod_torque(self, rod: int, torque) -> None:
        """External twisting moment on each edge of ``rod`` about its tangent, N m (scalar
        or one per edge)."""
        sl = self._rod_edges(rod)
        n = sl.stop - sl.start
        self._rstate[sl, _rod.S_TEXT] = self._per_item("torque", torque, n, lo=None)
        self._have_forces = False

    def release_clamps(self) -> int:
        """Free every clamped rod end: the planar clamp triplets (first index -1) and the 3D
        rods' clamp joints lose their stiffness (bending and twist), so the end node's
        tangent turns freely (a pinned or free end; fix or free the node itself with
        :meth:`set_fixed`). Returns how many clamps were released."""
        n = 0
        if len(self._tidx):
            c = self._tidx[:, 0] < 0
            self._tpar[c, 0] = 0.0
            n += int(c.sum())
        if len(self._rjoint):
            c = np.nonzero(self._rjoint[:, 0] < 0)[0]
            for col in (_rod.J_EI, _rod.J_EI2, _rod.J_GJ):
                self._rjpar[c, col] = 0.0
            n += len(c)
        self._have_forces = False
        return n

    def set_tendon_tension(self, tendon: int, tension: float) -> None:
        """Set tendon ``tendon``'s tension, N (>= 0)."""
        tendon = check_int("tendon", tendon, 0, len(self._tnode) - 1)
        self._ttension[tendon] = check_real("tension", tension, 0.0, None)
        self._have_forces = False

    def set_mass(self, idx, mass) -> None:
        """Set the mass (kg) of particles ``idx`` (e.g. a payload lumped on a node); the
        moment of inertia scales with it."""
        k = self._index(idx)
        m = self._per_item("mass", mass, len(k), lo_open=True)
        ids = self._ids[k]
        old = self._mass_by_id[ids]
        self._mass_by_id[ids] = m
        free = self._fixed[k] == 0
        self._inv_m[k] = np.where(free, 1.0 / m, 0.0)
        self._inv_I[k] = np.where(free, self._inv_I[k] * old / m, 0.0)
        self._dt_checked = False

    def set_radii(self, idx, radii, keep_mass: bool = False) -> None:
        """Set the radii (m) of particles ``idx`` (user indices), e.g. to grow a packing.

        By default the density stays: masses scale as ``r^3`` (``r^2`` for discs with a
        thickness); ``keep_mass=True`` keeps the masses (the density changes instead). The
        moments of inertia follow (``2/5 m r^2``, discs ``m r^2 / 2``). Contact histories
        are kept; the neighbour list is rebuilt and ``dt`` rechecked at the next step.
        """
        k = self._index(idx)
        r = np.asarray(radii, dtype=np.float64)
        r = np.broadcast_to(r, (len(k),)).copy() if r.ndim == 0 else r.reshape(-1)
        if r.shape != (len(k),):
            raise ValueError(f"radii must be a scalar or have {len(k)} values, got {r.shape}")
        bad = ~(np.isfinite(r) & (r > 0))
        if bad.any():
            q = int(np.flatnonzero(bad)[0])
            raise ValueError(f"radii[{q}]={float(r[q])!r} is outside the valid range (0, inf)")
        ids = self._ids[k]
        power = 2.0 if self._thickness is not None else 3.0
        scale = (r / self._rad[k]) ** power
        if keep_mass:
            self._rho_by_id[ids] /= scale
        else:
            self._mass_by_id[ids] *= scale
        m = self._mass_by_id[ids]
        inertia = (0.5 if self._thickness is not None else 0.4) * m * r**2
        free = self._fixed[k] == 0
        self._rad[k] = r
        self._inv_m[k] = np.where(free, 1.0 / m, 0.0)
        self._inv_I[k] = np.where(free, 1.0 / inertia, 0.0)
        self._need_rebuild = True
        self._have_forces = False
        self._dt_checked = False

    def bonded_energy(self) -> dict:
        """Elastic energy (J) of bonds and bending (3D rods: bending and twist), and the
        pressure loops' enclosed area times depth (m^3; the pressure work is ``-p dV``)."""
        from .kernels.bonded import bend_energy_2d

        x = self._user(self._x)
        d = np.linalg.norm(x[self._bidx[:, 1]] - x[self._bidx[:, 0]], axis=1)
        stretch = d - self._bpar[:, 2]
        stretch = np.where((self._bpar[:, 3] > 0) & (stretch < 0), 0.0, stretch)
        e_bond = float(0.5 * (self._bpar[:, 0] * stretch**2).sum())
        ident = np.arange(self.n, dtype=np.int64)
        e_bend = float(bend_energy_2d(x, ident, self._tidx, self._tpar)) if len(self._tidx) \
            else 0.0
        a, b = x[self._pidx[:, 0]], x[self._pidx[:, 1]]
        vol = float((0.5 * (a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]) * self._pdepth).sum())
        xi = np.ascontiguousarray(x, dtype=float)  # 3D tables exist only in 3D worlds
        if len(self._ptri):
            from .kernels.bonded import surface_volume

            vol += float(surface_volume(xi, ident, self._ptri))
        e_rod = 0.0
        if len(self._redge):
            st = self._rstate.copy()
            _rod.update_frames(xi, ident, self._redge, st)
            e_rod = float(_rod.rod_forces(xi, np.zeros_like(xi), ident, self._redge,
                                          self._rjoint, st, self._rjpar.copy()))
        return {"bond": e_bond, "bending": e_bend + e_rod, "pressure_volume": vol}

    def _pairs(self, name: str, pairs, width: int) -> np.ndarray:
        p = as_indices(name, pairs).reshape(-1, width)
        if p.size and (p.min() < 0 or p.max() >= self.n):
            raise ValueError(f"{name}: indices must be in [0, {self.n - 1}]")
        return p

    @staticmethod
    def _per_item(name: str, value, m: int, lo: float | None = 0.0,
                  lo_open: bool = False) -> np.ndarray:
        a = np.asarray(value, dtype=np.float64)
        a = np.broadcast_to(a, (m,)).copy() if a.ndim == 0 else a.reshape(-1)
        if a.shape != (m,):
            raise ValueError(f"{name} must be a scalar or have {m} values, got {a.shape}")
        for q, val in enumerate(a):
            if lo is None:
                check_real(f"{name}[{q}]", val)
            else:
                check_real(f"{name}[{q}]", val, lo, None, lo_open=lo_open)
        return a

    def _structure_changed(self) -> None:
        self._need_rebuild = True
        self._have_forces = False
        self._inv_cache = None
        self._dt_checked = False

    def _index(self, idx) -> np.ndarray:
        i = np.atleast_1d(as_indices("idx", idx))
        if i.size and (i.min() < 0 or i.max() >= self.n):
            raise IndexError(f"particle index out of range [0, {self.n - 1}]: {idx!r}")
        return self._inv()[i]

    def set_positions(self, idx, positions) -> None:
        """Move particles ``idx`` (user indices) to ``positions`` (m)."""
        k = self._index(idx)
        self._x[k, : self._dim] = as_points("positions", positions, self._dim, len(k))
        self._need_rebuild = True
        self._have_forces = False

    @property
    def box_lengths(self) -> np.ndarray:
        """Length of the periodic box along each axis, m (0 where an axis is not
        periodic); shape (dim,)."""
        return _readonly(self._period[: self._dim].copy())

    def scale_box(self, factors) -> None:
        """Deform the periodic box affinely: along each axis ``a`` its length and every
        particle's coordinate about the box's lower corner scale by ``factors[a]``.

        For stress-controlled (e.g. triaxial) compression. Non-periodic axes need a factor
        of 1. Velocities and contact histories stay; the neighbour list is rebuilt and
        ``dt`` rechecked at the next step.
        """
        f = as_vector("factors", factors, self._dim)
        for a in range(self._dim):
            if not (math.isfinite(f[a]) and f[a] > 0.0):
                raise ValueError(f"factors[{a}]={float(f[a])!r} is outside the valid range "
                                 "(0, inf)")
            if self._period[a] == 0.0 and f[a] != 1.0:
                raise ValueError(f"factors[{a}]={float(f[a])!r}: axis {a} is not periodic, "
                                 "its factor must be 1")
        lo = self._box_lo[: self._dim]
        self._x[:, : self._dim] = lo + (self._x[:, : self._dim] - lo) * f
        self._period[: self._dim] *= f
        self._need_rebuild = True
        self._have_forces = False
        self._dt_checked = False

    def set_velocities(self, idx, velocities) -> None:
        """Set the velocities (m/s) of particles ``idx``."""
        k = self._index(idx)
        self._v[k, : self._dim] = as_points("velocities", velocities, self._dim, len(k))

    def set_angular_velocities(self, idx, omega) -> None:
        """Set angular velocities (rad/s): (k, 3) in 3D, (k,) about z in 2D."""
        k = self._index(idx)
        if self._dim == 2:
            wz = np.asarray(omega, dtype=np.float64).reshape(-1)
            if wz.shape != (len(k),) or not np.isfinite(wz).all():
                raise ValueError(f"omega must be {len(k)} finite values in 2D")
            self._w[k, 2] = wz
        else:
            self._w[k] = as_points("omega", omega, 3, len(k))

    def set_external_force(self, idx, force) -> None:
        """Set a constant external force (N) on particles ``idx`` (replaces the previous)."""
        k = self._index(idx)
        f = np.asarray(force, dtype=np.float64)
        if f.shape == (self._dim,):
            f = np.broadcast_to(f, (len(k), self._dim))
        new = as_points("force", f, self._dim, len(k))
        # the stored force (used by Verlet's first half kick) includes the external force
        self._f[k, : self._dim] += new - self._fext[k, : self._dim]
        self._fext[k, : self._dim] = new

    def set_fixed(self, idx, fixed: bool = True) -> None:
        """Fix (or free) particles ``idx``; fixed ones move only with their velocity."""
        k = self._index(idx)
        self._fixed[k] = 1 if fixed else 0
        ids = self._ids[k]
        m = self._mass_by_id[ids]
        r = self._rad[k]
        inertia = (0.5 if self._thickness is not None else 0.4) * m * r**2
        self._inv_m[k] = 0.0 if fixed else 1.0 / m
        self._inv_I[k] = 0.0 if fixed else 1.0 / inertia
        self._dt_checked = False

    # ------------------------------------------------------------------ time step
    @property
    def critical_dt(self) -> float:
        """Critical (stability) time step of the stiffest contact, s.

        Linear model: ``2/omega (sqrt(1 + zeta^2) - zeta)`` with ``omega^2`` the larger of
        ``k_n/m*`` and ``k_t (1 + m r^2/I)/m*`` for the lightest free pair (``m* = m/2``),
        the bound of symplectic Euler on a damped oscillator. Hertz model: the Rayleigh
        time ``pi r sqrt(rho/G)/(0.1631 nu + 0.8766)`` of the smallest free particle.
        """
        free = self._fixed == 0
        if not free.any():
            return math.inf
        c = self._contact
        if c.model == "hertz":
            rho = self._rho_by_id[self._ids[free]]
            r = self._rad[free]
            g = c.shear_modulus
            return float(np.min(math.pi * r * np.sqrt(rho / g))
                         / (0.1631 * c.poisson_ratio + 0.8766))
        # _mass is not permuted by the cell sort: take masses by id (internal order)
        m_star = 0.5 * float(self._mass_by_id[self._ids][free].min())
        rot = 3.0 if self._thickness is not None else 3.5
        k = max(c.stiffness, c.kt * rot)
        omega = math.sqrt(k / m_star)
        if c.effective_restitution is not None:
            zeta = c.damping_ratio
        else:
            zeta = 0.5 * c.damping_rate * math.sqrt(m_star / c.stiffness)
        return 2.0 / omega * (math.sqrt(1.0 + zeta * zeta) - zeta)

    @property
    def stable_dt(self) -> float:
        """Largest allowed time step: ``dt_safety * critical_dt``, s."""
        return self._dt_safety * self.critical_dt

    def _check_dt(self) -> None:
        if self._dt_checked:
            return
        cut = 2.0 * float(self._rad.max()) + self.skin if self.n else 0.0
        for a in range(self._dim):
            if 0.0 < self._period[a] < 2.0 * cut:
                raise ValueError(
                    f"periodic[{a}] box length {self._period[a]:g} m is below twice the pair "
                    f"cutoff 2 r_max + skin = {cut:g} m (minimum image needs >= {2 * cut:g})")
        rate = self.damping_rate
        if rate * self._dt > 2.0:  # explicit damping: v <- v (1 - rate dt) diverges
            raise ValueError(
                f"damping_rate={rate:g} 1/s with dt={self._dt:g} s is unstable: "
                f"damping_rate * dt = {rate * self._dt:.4g} must be <= 2, i.e. "
                f"dt <= 2 / damping_rate = {2.0 / rate:.4g} s")
        bound = self.stable_dt
        if self._dt > bound:
            raise ValueError(
                f"dt={self._dt:g} s exceeds the stable bound {bound:.4g} s "
                f"(dt_safety={self._dt_safety:g} x critical dt {self.critical_dt:.4g} s of the "
                f"stiffest contact); use dt <= {bound:.4g}"
            )
        self._dt_checked = True

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1) -> None:
        """Advance ``n`` time steps. Raises :class:`SimulationError` if the state becomes
        non-finite (naming the step and the particle)."""
        n = check_int("n", n, 0, None)
        if n == 0 or self.n == 0:
            self._time += n * self._dt
            self._steps += n
            return
        self._check_dt()
        self._loop_done(*_ik.run_loop(n, *self._loop_args()))

    def _loop_args(self, parallel: bool | None = None) -> tuple:
        """Arguments of :func:`kernels.integrate.run_loop` after ``nsteps``: this world's
        state and tables (views, updated in place by the kernel)."""
        nw = self.n_walls
        n_p = self.n
        whist3 = self._whist.reshape(n_p, nw, 3)
        wrhist3 = self._wrhist.reshape(n_p, nw, 3)
        whist2 = whist3.reshape(n_p, 3 * nw)
        wrhist2 = wrhist3.reshape(n_p, 3 * nw)
        integ = _ik.VERLET if self._integrator == "verlet" else _ik.EULER
        return (
            integ, self._dim == 2, self._dt, self._g, self._x, self._v, self._w, self._f,
            self._t, self._fext, self._xref, self._rad, self._inv_m, self._inv_I, self._fixed,
            self._ids, whist2, wrhist2, self._start, self._nbr, self._hist, self._rhist,
            self.skin, self._period, self._box_lo, self._sort, self._excl,
            max(4 * n_p, 64), self._wp, self._wn, self._wv, whist3, wrhist3, self._cp,
            self._wcp, self._need_rebuild, self._have_forces,
            self.parallel if parallel is None else parallel,
            (self._bidx, self._bpar, self._tidx, self._tpar, self._pidx, self._pdepth,
             self._tnode, self._tanchor, self._ttension, self._redge, self._rjoint,
             self._rstate, self._rjpar, self._ptri), self._bscal,
            min(self.RUNAWAY_SPEED, math.inf if self._max_speed is None
                else self._max_speed)**2)

    def _loop_done(self, status, done, bad, nreb, need, start, nbr, hist, rhist,
                   raise_error: bool = True) -> SimulationError | None:
        """Take back what :func:`run_loop` returned; a divergence raises (or is returned,
        with ``raise_error=False``) as :class:`SimulationError`."""
        self._start, self._nbr, self._hist, self._rhist = start, nbr, hist, rhist
        self._need_rebuild = bool(need)
        self._have_forces = True
        self.rebuilds += int(nreb)
        if nreb and self._sort:
            self._inv_cache = None
        self._steps += int(done)
        self._time += int(done) * self._dt
        if status == _ik.NONFINITE:
            self._have_forces = False
            uid = int(self._ids[bad])
            cap = min(self.RUNAWAY_SPEED, math.inf if self._max_speed is None
                      else self._max_speed)
            what = "became non-finite or faster than " + (
                f"max_speed={cap:g} m/s" if cap < self.RUNAWAY_SPEED
                else f"light ({cap:g} m/s: a runaway)")
            err = SimulationError(
                f"simulation diverged: particle {uid} {what} at step "
                f"{self._steps} (t = {self._time:.6g} s); reduce dt (now {self._dt:g} s, "
                f"stable bound {self.stable_dt:.4g} s) or check the loads",
                step=self._steps, particle=uid)
            if raise_error:
                raise err
            return err
        return None

    def run(self, duration: float) -> None:
        """Advance by ``duration`` seconds (rounded to whole steps)."""
        duration = check_real("duration", duration, 0.0, None)
        self.step(int(round(duration / self._dt)))

    # ------------------------------------------------------------------ diagnostics
    def kinetic_energy(self) -> float:
        """Translational plus rotational kinetic energy of free particles, J."""
        free = self._fixed == 0
        m = self._mass_by_id[self._ids][free]  # internal order (_mass is not sorted)
        v2 = (self._v[free] ** 2).sum(axis=1)
        inertia = np.where(self._inv_I[free] > 0, 1.0 / np.where(self._inv_I[free] > 0,
                                                                 self._inv_I[free], 1.0), 0.0)
        w2 = (self._w[free] ** 2).sum(axis=1)
        return float(0.5 * (m * v2).sum() + 0.5 * (inertia * w2).sum())

    def _ensure_list(self) -> None:
        if self._need_rebuild and self.n:
            nw = self.n_walls
            w2 = self._whist.reshape(self.n, 3 * nw)
            r2 = self._wrhist.reshape(self.n, 3 * nw)
            self._start, self._nbr, self._hist, self._rhist = _ik.rebuild(
                self._x, self._v, self._w, self._f, self._t, self._fext, self._xref,
                self._rad, self._inv_m, self._inv_I, self._fixed, self._ids, w2, r2,
                self._start, self._nbr, self._hist, self._rhist, self.skin, self._period,
                self._box_lo, self._dim == 2, self._sort, self._excl, max(4 * self.n, 64))
            self._need_rebuild = False
            self._inv_cache = None
            self.rebuilds += 1

    def _report(self, walls: bool) -> Contacts:
        self._ensure_list()
        d = self._dim
        if walls:
            cap = self.n * max(self.n_walls, 1)
            ij = np.zeros((cap, 2), dtype=np.int64)
            out = np.zeros((cap, 9))
            nw = self.n_walls
            m = _ck.wall_report(self._x, self._v, self._w, self._rad, self._inv_m,
                                self._fixed, self._wp, self._wn, self._wv,
                                self._whist.reshape(self.n, nw, 3),
                                self._wrhist.reshape(self.n, nw, 3), self._wcp, self._dt,
                                ij, out)
            ij = ij[:m].copy()
            ij[:, 0] = self._ids[ij[:, 0]]
        else:
            cap = max(int(self._start[-1]), 1)
            ij = np.zeros((cap, 2), dtype=np.int64)
            out = np.zeros((cap, 9))
            m = _ck.pair_report(self._x, self._v, self._w, self._rad, self._inv_m,
                                self._start, self._nbr, self._hist, self._rhist, self._period,
                                self._cp, self._dt, ij, out)
            ij = self._ids[ij[:m]]
            out_sign = ij[:, 0] > ij[:, 1]
            ij = np.sort(ij, axis=1)
        out = out[:m]
        normals = out[:, 2:5].copy()
        ft = out[:, 5:8].copy()
        if not walls:
            # report every pair as (i < j) in user indices: swap roles where needed
            normals[out_sign] *= -1.0
            ft[out_sign] *= -1.0
        return Contacts(ij, out[:, 0].copy(), normals[:, :d], out[:, 1].copy(), ft[:, :d],
                        out[:, 8].copy())

    def contacts(self) -> Contacts:
        """Touching particle pairs (i < j, user indices) with overlaps and forces."""
        return self._report(walls=False)

    def wall_contacts(self) -> Contacts:
        """Particle-wall contacts: ``pairs[m] = (particle, wall)``."""
        return self._report(walls=True)

    def potential_energy(self) -> float:
        """Elastic energy stored in all contacts (pairs and walls), J."""
        return float(self.contacts().energies.sum() + self.wall_contacts().energies.sum())

    def momentum(self) -> np.ndarray:
        """Total linear momentum of free particles, kg m/s."""
        free = self._fixed == 0
        m = self._mass_by_id[self._ids][free]  # internal order (_mass is not sorted)
        return (m[:, None] * self._v[free]).sum(axis=0)[: self._dim]

    # ------------------------------------------------------------------ state
    _STATE = ("_x", "_v", "_w", "_f", "_t", "_fext", "_xref", "_rad", "_inv_m", "_inv_I",
              "_fixed", "_ids", "_wp", "_wn", "_wv", "_whist", "_wrhist", "_start",
              "_nbr", "_hist", "_rhist", "_excl", "_mass_by_id", "_rho_by_id", "_bidx", "_bpar",
              "_tidx", "_tpar", "_pidx", "_pdepth", "_tnode", "_tanchor", "_ttension", "_bscal",
              "_redge", "_rjoint", "_rstate", "_rjpar", "_ptri")

    #: per-particle arrays of the state: (n, 3) and (n,)
    _PER_PARTICLE = ("_x", "_v", "_w", "_f", "_t", "_fext", "_xref", "_rad", "_inv_m",
                     "_inv_I", "_fixed", "_ids", "_mass_by_id", "_rho_by_id")
    #: arrays of particle indices in the state
    _INDEX_ARRAYS = ("_excl", "_bidx", "_tidx", "_pidx", "_tnode", "_redge", "_ptri")
    _SCALARS = ("time", "steps", "need_rebuild", "have_forces", "dt", "contact", "dim",
                "thickness", "periodic", "rods")

    def get_state(self) -> dict:
        """A deep copy of the full dynamic state (restoring it replays bit for bit)."""
        s = {k: getattr(self, k).copy() for k in self._STATE}
        s.update(time=self._time, steps=self._steps, need_rebuild=self._need_rebuild,
                 have_forces=self._have_forces, dt=self._dt, contact=self._contact,
                 dim=self._dim, thickness=self._thickness,
                 periodic=tuple(bool(p > 0.0) for p in self._period), rods=list(self._rods))
        return s

    def check_state(self, state: dict) -> None:
        """Raise (``TypeError``/``ValueError``, naming what differs) unless ``state`` is a
        :meth:`get_state` of a world this one can take: same dim, disc thickness and
        periodic axes, and arrays whose shapes, dtypes and indices are consistent with its
        particle, wall and rod counts. Changes nothing."""
        if not isinstance(state, dict):
            raise TypeError(f"state must be a dict from World.get_state(), got "
                            f"{type(state).__name__}")
        missing = [k for k in self._STATE + self._SCALARS if k not in state]
        if missing:
            raise ValueError(f"state lacks {missing}: not a World.get_state() of this jamgym")
        if state["dim"] != self._dim:
            raise ValueError(f"state['dim']={state['dim']!r} does not match this world's "
                             f"dim={self._dim}")
        if state["thickness"] != self._thickness:
            raise ValueError(f"state['thickness']={state['thickness']!r} does not match this "
                             f"world's thickness={self._thickness!r}")
        periodic = tuple(bool(p > 0.0) for p in self._period)
        if tuple(state["periodic"]) != periodic:
            raise ValueError(f"state['periodic']={tuple(state['periodic'])!r} (periodic axes) "
                             f"does not match this world's {periodic!r}")
        if not isinstance(state["contact"], ContactModel):
            raise TypeError(f"state['contact'] must be a ContactModel, got "
                            f"{type(state['contact']).__name__}")
        check_real("state['dt']", state["dt"], 0.0, None, lo_open=True)
        for k in self._STATE:
            a, mine = state[k], getattr(self, k)
            if not isinstance(a, np.ndarray) or a.dtype != mine.dtype or a.ndim != mine.ndim:
                got = f"{a.dtype} array of shape {a.shape}" if isinstance(a, np.ndarray) \
                    else type(a).__name__
                raise ValueError(f"state[{k!r}] must be a {mine.dtype} array with {mine.ndim} "
                                 f"dimensions, got {got}")
            if k not in ("_whist", "_wrhist") and a.shape[1:] != mine.shape[1:]:
                raise ValueError(f"state[{k!r}] has shape {a.shape}, expected (m, "
                                 + ", ".join(map(str, mine.shape[1:])) + ")")
        n, nw = len(state["_x"]), len(state["_wp"])
        for k in self._PER_PARTICLE:
            if len(state[k]) != n:
                raise ValueError(f"state[{k!r}] has {len(state[k])} rows for {n} particles")
        for k, shape in (("_start", (n + 1,)), ("_wn", (nw, 3)), ("_wv", (nw, 3)),
                         ("_whist", (n, nw, 3)), ("_wrhist", (n, nw, 3))):
            if state[k].shape != shape:
                raise ValueError(f"state[{k!r}] has shape {state[k].shape}, expected {shape} "
                                 f"({n} particles, {nw} walls)")
        if not np.array_equal(np.sort(state["_ids"]), np.arange(n)):
            raise ValueError(f"state['_ids'] is not a permutation of the {n} particles")
        for k in self._INDEX_ARRAYS:
            a = state[k]
            lo = -1 if k == "_tidx" else 0  # -1: a clamped bending triplet's first node
            if a.size and (a.min() < lo or a.max() >= n):
                raise ValueError(f"state[{k!r}] holds particle indices outside [{lo}, "
                                 f"{n - 1}]")
        ne = len(state["_redge"])
        for e0, m in state["rods"]:
            if e0 < 0 or m < 0 or e0 + m > ne:
                raise ValueError(f"state['rods'] has a rod (edges {e0}..{e0 + m - 1}) beyond "
                                 f"its {ne} rod edges")

    def set_state(self, state: dict) -> None:
        """Restore a state from :meth:`get_state` (checked first by :meth:`check_state`:
        a refused state leaves the world unchanged)."""
        self.check_state(state)
        for k in self._STATE:
            setattr(self, k, state[k].copy())
        self._time = state["time"]
        self._steps = state["steps"]
        self._need_rebuild = state["need_rebuild"]
        self._have_forces = state["have_forces"]
        self._dt = state["dt"]
        self.contact = state["contact"]
        self._rods = list(state["rods"])
        self._inv_cache = None
        self._dt_checked = False


def _normal_to(v: np.ndarray) -> np.ndarray:
    """A vector normal to ``v`` (not normalised): v x the axis least aligned with it."""
    return np.cross(v, np.eye(3)[int(np.argmin(np.abs(v)))])


def _parallel(v: np.ndarray, t1: np.ndarray, t2: np.ndarray) -> np.ndarray:
    out = np.empty(3)
    _rod.transport(np.ascontiguousarray(v, dtype=float), np.ascontiguousarray(t1, dtype=float),
                   np.ascontiguousarray(t2, dtype=float), out)
    return out


# positions in World._loop_args() of the scalar arguments (batched as 1-D arrays) and of
# the bonded tuple (batched as one typed list per table)
_SCALAR_ARGS = {0: np.int64, 1: np.bool_, 2: np.float64, 22: np.float64, 25: np.bool_,
                27: np.int64, 35: np.bool_, 36: np.bool_, 40: np.float64}
_PARALLEL_ARG, _BONDED_ARG = 37, 38


def step_worlds(worlds: Sequence[World], chunks: Sequence[int] | int,
                pressure: np.ndarray | None = None) -> list[SimulationError | None]:
    """Advance several independent worlds in one compiled call, in parallel over worlds.

    Each world advances ``sum(chunks)`` steps, exactly as ``world.step(c)`` for each ``c``
    in ``chunks`` would (same trajectory, bit for bit: each world runs the serial kernels on
    one thread). ``pressure`` (n_worlds, n_chunks), Pa, optionally sets each world's
    :attr:`World.pressure` before each chunk (as ``world.pressure = ...; world.step(c)``).

    Returns one entry per world: ``None``, or the :class:`SimulationError` that stopped it
    (a diverged world stops at that step, as :meth:`World.step` would; the others go on).
    """
    from numba.typed import List

    from .kernels.batch import run_batch

    worlds = list(worlds)
    if not worlds:
        return []
    for k, wd in enumerate(worlds):
        if not isinstance(wd, World):
            raise TypeError(f"worlds[{k}] must be a jamgym.World, got {type(wd).__name__}")
    if len({id(wd) for wd in worlds}) != len(worlds):
        raise ValueError("worlds must be distinct World objects (one appears twice)")
    ch = np.atleast_1d(np.asarray(chunks))
    if ch.ndim != 1 or ch.size == 0 or not np.issubdtype(ch.dtype, np.integer) \
            or (ch < 0).any():
        raise ValueError(f"chunks={chunks!r} must be one or more step counts >= 0")
    ch = ch.astype(np.int64)
    if pressure is None:
        pr = np.zeros((len(worlds), 0))
    else:
        pr = np.asarray(pressure, dtype=np.float64)
        if pr.shape != (len(worlds), ch.size) or not np.isfinite(pr).all():
            raise ValueError(f"pressure must be a finite ({len(worlds)}, {ch.size}) array "
                             f"(worlds x chunks), got shape {pr.shape}")
    out: list[SimulationError | None] = [None] * len(worlds)
    live = [k for k, wd in enumerate(worlds) if wd.n > 0]
    for k, wd in enumerate(worlds):
        if wd.n == 0:  # nothing to integrate: only the clock moves (as World.step)
            if pr.shape[1]:
                wd.pressure = float(pr[k, -1])
            wd._time += int(ch.sum()) * wd._dt
            wd._steps += int(ch.sum())
        else:
            wd._check_dt()
    if not live:
        return out
    args = [worlds[k]._loop_args(parallel=False) for k in live]
    lists = []
    for pos in range(len(args[0])):
        if pos == _PARALLEL_ARG:
            continue
        if pos == _BONDED_ARG:
            lists.extend(List([a[pos][q] for a in args]) for q in range(len(args[0][pos])))
        elif pos in _SCALAR_ARGS:
            lists.append(np.array([a[pos] for a in args], dtype=_SCALAR_ARGS[pos]))
        else:
            lists.append(List([a[pos] for a in args]))
    res = np.zeros((len(live), 6), dtype=np.int64)
    run_batch(ch, pr[live], *lists, res)
    start, nbr, hist, rhist = lists[18], lists[19], lists[20], lists[21]
    for q, k in enumerate(live):
        status, done, bad, nreb, need, _ = (int(r) for r in res[q])
        out[k] = worlds[k]._loop_done(status, done, bad, nreb, need, start[q], nbr[q],
                                      hist[q], rhist[q], raise_error=False)
    return out
