"""Packing generation: the jamming point of soft spheres, and random overlap-free packings.

:func:`jamming_point` follows O'Hern, Silbert, Liu & Nagel, PRE 68, 011306 (2003):
frictionless discs/spheres with the harmonic repulsion ``V = eps/2 (1 - r_ij/sigma_ij)^2``
(``r_ij < sigma_ij``) in a periodic box start from random positions (an infinitely fast
quench) and are energy-minimised (FIRE); the packing fraction is then stepped up when the
minimised energy per particle is below ``energy_tol`` and down when it is above, the step
halving at every reversal, until a compression by at most ``tol`` jams an unjammed state.
The result is that force-balanced jammed state just above the transition.

:func:`frictional_jamming_point` is the frictional counterpart on the DEM engine
(:class:`jamgym.World`: Coulomb friction with tangential history, rotations): a granular gas
compressed under pressure control at a small inertial number (Agnolin & Roux, PRE 76,
061302, 2007; Makse, Johnson & Schwartz, PRL 84, 4160, 2000), relaxed to static packings at
a few small pressures and extrapolated to zero pressure; friction 0 runs the same path as a
cross-check against O'Hern et al.

:func:`random_packing` fills a :class:`Region` with non-overlapping particles at a given
packing fraction below jamming: random centres, then the same minimiser with the radii
inflated by a small clearance until no inflated pair overlaps (inflate-and-relax).

Regions expose a signed-distance function and a wall code for the kernels, so new shapes
(e.g. an annular sleeve) only need a subclass and a kernel branch.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from . import detmath as _dm
from ._checks import as_points, check_choice, check_int, check_real
from .kernels import packing as _pk

__all__ = [
    "Bidisperse",
    "Box",
    "CylindricalShell",
    "FireSettings",
    "FrictionalJammingResult",
    "JammingResult",
    "PackingError",
    "PackingResult",
    "Region",
    "bond_order_q6",
    "frictional_jamming_point",
    "jamming_point",
    "random_packing",
    "remove_rattlers",
]


class PackingError(RuntimeError):
    """The minimiser could not reach the requested state (e.g. a fraction above jamming)."""


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


def _ball_volume(r: np.ndarray, dim: int) -> np.ndarray:
    return math.pi * r**2 if dim == 2 else (4.0 / 3.0) * math.pi * r**3


# ---------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class FireSettings:
    """FIRE 2.0 minimiser settings (reduced units: lengths in smallest particle diameters,
    energies in eps, unit masses; no pair is stiffer than 1).

    Attributes:
        dt_max: largest time step (Euler is unstable above ~2 / sqrt(2 z_max) ~ 0.5).
        dt_start: initial time step.
        dt_min: smallest time step after uphill restarts.
        n_delay: downhill steps before the time step may grow (also the initial steps
            without time-step cuts).
        alpha_start: initial velocity-mixing parameter (reset on every restart).
        ftol: absolute net-force tolerance of a converged (force-balanced) minimum.
        rtol: the same relative to the typical contact force sqrt(2 E / n).
        max_iter: iteration budget of one minimisation.
        skin: Verlet skin (in smallest diameters).
    """

    dt_max: float = 0.4
    dt_start: float = 0.05
    dt_min: float = 1e-4
    n_delay: int = 20
    alpha_start: float = 0.1
    ftol: float = 1e-14
    rtol: float = 1e-6
    max_iter: int = 200_000
    skin: float = 0.3

    def __post_init__(self) -> None:
        check_real("FireSettings.dt_max", self.dt_max, 0.0, 2.0, lo_open=True)
        check_real("FireSettings.dt_start", self.dt_start, 0.0, self.dt_max, lo_open=True)
        check_real("FireSettings.dt_min", self.dt_min, 0.0, self.dt_start, lo_open=True)
        check_int("FireSettings.n_delay", self.n_delay, 0, None)
        check_real("FireSettings.alpha_start", self.alpha_start, 0.0, 1.0, lo_open=True,
                   hi_open=True)
        check_real("FireSettings.ftol", self.ftol, 0.0, None)
        check_real("FireSettings.rtol", self.rtol, 0.0, 1.0)
        check_int("FireSettings.max_iter", self.max_iter, 1, None)
        check_real("FireSettings.skin", self.skin, 0.0, 2.0, lo_open=True)


@dataclass(frozen=True)
class Bidisperse:
    """Two sizes: a fraction ``fraction_small`` (by number, exactly rounded) of radius
    ``radius`` and the rest of radius ``size_ratio * radius``, in random order.

    Call it as ``dist(rng, n)`` to draw ``n`` radii (the ``radii`` argument of
    :func:`random_packing` accepts it).
    """

    radius: float = 0.5
    size_ratio: float = 1.4
    fraction_small: float = 0.5

    def __post_init__(self) -> None:
        check_real("Bidisperse.radius", self.radius, 0.0, None, lo_open=True)
        check_real("Bidisperse.size_ratio", self.size_ratio, 1.0, 100.0)
        check_real("Bidisperse.fraction_small", self.fraction_small, 0.0, 1.0)

    def __call__(self, rng: np.random.Generator, n: int) -> np.ndarray:
        n_small = int(round(self.fraction_small * n))
        r = np.full(n, self.radius * self.size_ratio)
        r[:n_small] = self.radius
        return rng.permutation(r)


# ---------------------------------------------------------------------------- regions
class Region(ABC):
    """A container for particles: a bounding box ``[lo, hi]`` (periodic on some axes) plus
    hard walls described by a signed distance (negative inside, distance to the nearest
    wall). Subclasses give the volume, uniform sampling of centres and the kernel's wall
    code and parameters (``jamgym.kernels.packing.wall_forces``)."""

    @property
    @abstractmethod
    def dim(self) -> int:
        """Spatial dimension."""

    @property
    @abstractmethod
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) of the bounding box; on periodic axes these are the period bounds."""

    @property
    @abstractmethod
    def periodic(self) -> tuple[bool, ...]:
        """Per axis, whether it is periodic."""

    @property
    @abstractmethod
    def volume(self) -> float:
        """Volume (area in 2D) available to the particles' material."""

    @abstractmethod
    def signed_distance(self, points) -> np.ndarray:
        """Signed distance of each point to the walls (< 0 inside; -inf without walls)."""

    @abstractmethod
    def sample(self, rng: np.random.Generator, radii: np.ndarray) -> np.ndarray:
        """Uniform random centres, each at least its radius away from every wall."""

    @abstractmethod
    def wall_code(self) -> tuple[int, np.ndarray]:
        """(code, flat float64 parameters) for the wall kernel, in the region's units."""

    def wall_overlaps(self, positions, radii) -> np.ndarray:
        """Overlap of each particle with the walls, ``r_i + sdf(x_i)`` (> 0 overlapping)."""
        return np.asarray(radii, dtype=np.float64) + self.signed_distance(positions)


@dataclass(frozen=True)
class Box(Region):
    """Axis-aligned box ``[lo, hi]`` in 2D or 3D; each axis is periodic or bounded by two
    hard plane walls (``periodic``: one bool for all axes or one per axis).

    ``Box((0, 0), (L, L), periodic=True)`` is a periodic square; ``Box((0,) * 3, (a, b, c))``
    a closed box.
    """

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    periodic_axes: bool | tuple[bool, ...] = field(default=False)

    def __init__(self, lo: Sequence[float], hi: Sequence[float],
                 periodic: bool | Sequence[bool] = False) -> None:
        lo_t = tuple(check_real(f"Box.lo[{a}]", v) for a, v in enumerate(np.atleast_1d(lo)))
        hi_t = tuple(check_real(f"Box.hi[{a}]", v) for a, v in enumerate(np.atleast_1d(hi)))
        d = len(lo_t)
        if d not in (2, 3):
            raise ValueError(f"Box.lo must have 2 or 3 components, got {len(lo_t)}")
        if len(hi_t) != d:
            raise ValueError(f"Box.hi must have {d} components like Box.lo, got {len(hi_t)}")
        for a in range(d):
            check_real(f"Box.lo[{a}]", lo_t[a])
            check_real(f"Box.hi[{a}]", hi_t[a], lo_t[a], None, lo_open=True)
        if isinstance(periodic, (bool, np.bool_)):
            per = (bool(periodic),) * d
        else:
            per = tuple(bool(p) for p in periodic)
            if len(per) != d:
                raise ValueError(f"Box.periodic must be a bool or have {d} entries, "
                                 f"got {len(per)}")
        object.__setattr__(self, "lo", lo_t)
        object.__setattr__(self, "hi", hi_t)
        object.__setattr__(self, "periodic_axes", per)

    @property
    def dim(self) -> int:
        return len(self.lo)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self.lo), np.array(self.hi)

    @property
    def periodic(self) -> tuple[bool, ...]:
        return self.periodic_axes  # type: ignore[return-value]

    @property
    def lengths(self) -> np.ndarray:
        """Edge lengths hi - lo."""
        return np.array(self.hi) - np.array(self.lo)

    @property
    def volume(self) -> float:
        return float(np.prod(self.lengths))

    def signed_distance(self, points) -> np.ndarray:
        x = as_points("points", points, self.dim)
        walls = [a for a in range(self.dim) if not self.periodic[a]]
        if not walls:
            return np.full(x.shape[0], -np.inf)
        lo, hi = self.bounds
        c = 0.5 * (lo + hi)[walls]
        h = 0.5 * (hi - lo)[walls]
        q = np.abs(x[:, walls] - c) - h
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        return outside + np.minimum(q.max(axis=1), 0.0)

    def sample(self, rng: np.random.Generator, radii: np.ndarray) -> np.ndarray:
        r = np.asarray(radii, dtype=np.float64)
        lo, hi = self.bounds
        x = np.empty((r.shape[0], self.dim))
        for a in range(self.dim):
            if self.periodic[a]:
                x[:, a] = rng.uniform(lo[a], hi[a], r.shape[0])
            else:
                room = hi[a] - lo[a] - 2.0 * r
                if (room < 0).any():
                    raise ValueError(f"Box is {hi[a] - lo[a]:g} wide on axis {a}, narrower "
                                     f"than a particle diameter {2 * r.max():g}")
                x[:, a] = lo[a] + r + room * rng.random(r.shape[0])
        return x

    def wall_code(self) -> tuple[int, np.ndarray]:
        wp = np.zeros(9)
        lo, hi = self.bounds
        wp[: self.dim] = lo
        wp[3: 3 + self.dim] = hi
        for a in range(self.dim):
            wp[6 + a] = 0.0 if self.periodic[a] else 1.0
        code = _pk.WALLS_NONE if all(self.periodic) else _pk.WALLS_BOX
        return code, wp


@dataclass(frozen=True)
class CylindricalShell(Region):
    """The annular volume around the x axis between ``inner_radius`` and ``outer_radius``,
    from ``x = x0`` to ``x = x0 + length``, closed by end planes (3D): the bead sleeve
    between a segment's core and its membrane. Lengths in m (or any unit)."""

    length: float
    inner_radius: float
    outer_radius: float
    x0: float = 0.0

    def __post_init__(self) -> None:
        check_real("CylindricalShell.length", self.length, 0.0, None, lo_open=True)
        check_real("CylindricalShell.inner_radius", self.inner_radius, 0.0, None)
        check_real("CylindricalShell.outer_radius", self.outer_radius, self.inner_radius,
                   None, lo_open=True)
        check_real("CylindricalShell.x0", self.x0)

    @property
    def dim(self) -> int:
        return 3

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        r = self.outer_radius
        return np.array([self.x0, -r, -r]), np.array([self.x0 + self.length, r, r])

    @property
    def periodic(self) -> tuple[bool, ...]:
        return (False, False, False)

    @property
    def volume(self) -> float:
        return math.pi * (self.outer_radius**2 - self.inner_radius**2) * self.length

    def signed_distance(self, points) -> np.ndarray:
        x = as_points("points", points, 3)
        rho = np.hypot(x[:, 1], x[:, 2])
        return np.max(np.stack([self.x0 - x[:, 0], x[:, 0] - self.x0 - self.length,
                                self.inner_radius - rho, rho - self.outer_radius]), axis=0)

    def sample(self, rng: np.random.Generator, radii: np.ndarray) -> np.ndarray:
        r = np.asarray(radii, dtype=np.float64)
        lo_r, hi_r = self.inner_radius + r, self.outer_radius - r
        room = self.length - 2.0 * r
        if (hi_r < lo_r).any() or (room < 0).any():
            raise ValueError(f"CylindricalShell ({self.outer_radius - self.inner_radius:g} "
                             f"thick, {self.length:g} long) is thinner than a particle "
                             f"diameter {2 * r.max():g}")
        rho = np.sqrt(rng.uniform(lo_r**2, hi_r**2))  # uniform in the annulus' area
        ang = rng.uniform(0.0, 2.0 * math.pi, r.shape[0])
        xs = self.x0 + r + room * rng.random(r.shape[0])
        return np.stack([xs, rho * _dm.cos(ang), rho * _dm.sin(ang)], axis=1)

    def wall_code(self) -> tuple[int, np.ndarray]:
        wp = np.zeros(9)
        wp[:4] = self.x0, self.x0 + self.length, self.inner_radius, self.outer_radius
        return _pk.WALLS_SHELL, wp


# ---------------------------------------------------------------------------- internals
class _System:
    """Reduced-unit state (lengths / ``unit``) handed to the kernels."""

    def __init__(self, region: Region, radii: np.ndarray, unit: float) -> None:
        self.dim = region.dim
        self.unit = unit
        lo, hi = region.bounds
        self.lo = np.zeros(3)
        self.hi = np.zeros(3)
        self.lo[: self.dim] = lo / unit
        self.hi[: self.dim] = hi / unit
        self.period = np.zeros(3)
        for a in range(self.dim):
            if region.periodic[a]:
                self.period[a] = self.hi[a] - self.lo[a]
        code, wp = region.wall_code()
        self.code = code
        self.wp = wp / unit
        self.wp[6:] = wp[6:]
        self.rad = np.ascontiguousarray(radii / unit)
        per = self.period[self.period > 0]
        if per.size and per.min() <= 4.0 * self.rad.max():
            raise ValueError(f"a periodic length of the region ({per.min() * unit:g}) must "
                             f"exceed two largest diameters ({4 * self.rad.max() * unit:g})")

    def minimize(self, x3: np.ndarray, fire: FireSettings, energy_stop: float,
                 overlap_stop: float, rad: np.ndarray | None = None):
        r = self.rad if rad is None else rad
        return _pk.fire_minimize(x3, r, self.lo, self.hi, self.period, self.code, self.wp,
                                 fire.skin, fire.dt_start, fire.dt_max, fire.dt_min,
                                 energy_stop, overlap_stop, fire.ftol, fire.rtol,
                                 fire.max_iter, fire.n_delay, fire.alpha_start)

    def contacts(self, x3: np.ndarray, rad: np.ndarray | None = None):
        r = self.rad if rad is None else rad
        return _pk.contacts(x3, r, self.lo, self.hi, self.period, self.code, self.wp)


def remove_rattlers(pairs: np.ndarray, n: int, dim: int,
                    wall_contacts: np.ndarray | None = None,
                    min_contacts: int | None = None) -> np.ndarray:
    """Boolean mask of the non-rattlers: particles are removed recursively while they have
    fewer than ``min_contacts`` contacts (walls counted) with the remaining ones.

    The default ``dim + 1`` is the frictionless rule (central forces balance only on
    ``dim + 1`` contacts not in one hemisphere). With friction two contacts suffice (forces
    along their chord, inside both friction cones): pass ``min_contacts=2``.
    """
    min_contacts = dim + 1 if min_contacts is None else check_int("min_contacts",
                                                                  min_contacts, 1, None)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    keep = np.ones(n, dtype=bool)
    extra = np.zeros(n, dtype=np.int64) if wall_contacts is None else wall_contacts
    while True:
        live = keep[pairs[:, 0]] & keep[pairs[:, 1]]
        p = pairs[live]
        z = np.bincount(p.ravel(), minlength=n) + extra
        drop = keep & (z < min_contacts)
        if not drop.any():
            return keep
        keep &= ~drop


def _progress(progress: bool, desc: str):
    if not progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(desc=desc, unit="min", leave=False)


# ---------------------------------------------------------------------------- jamming
@dataclass(frozen=True)
class JammingResult:
    """The jammed state found by :func:`jamming_point` (lengths in units of the small
    particle diameter, energies in eps).

    Attributes:
        phi_j: packing fraction of the returned jammed state (the upper end of the final
            bracket; within ``tol`` of the transition for this configuration).
        phi_unjammed: the nearest packing fraction below it whose minimum had zero energy.
        positions: (n, dim) centres in ``[0, box)``.
        radii: (n,) radii (0.5 small, 0.5 size_ratio large).
        box: (dim,) periodic box lengths.
        energy: minimised energy per particle at ``phi_j`` (> energy_tol).
        energy_tol: the jammed/unjammed energy threshold used.
        pressure: virial pressure at ``phi_j``, eps / sigma_small^dim.
        z: mean contacts per particle with rattlers removed (isostatic value 2 dim).
        n_rattlers: number of rattlers (fewer than dim + 1 contacts, recursively).
        contacts: (m, 2) touching pairs at ``phi_j``.
        iterations: total FIRE iterations.
        minimizations: number of minimisations (compress/decompress steps).
        marginal: minimisations that were still relaxing after ``fire.max_iter`` iterations
            with ``energy_tol < E/n <= 10 energy_tol`` (critical slowing down right at the
            transition) and were counted as unjammed.
    """

    phi_j: float
    phi_unjammed: float
    positions: np.ndarray
    radii: np.ndarray
    box: np.ndarray
    energy: float
    energy_tol: float
    pressure: float
    z: float
    n_rattlers: int
    contacts: np.ndarray
    iterations: int
    minimizations: int
    marginal: int


def jamming_point(n: int, dim: int = 2, size_ratio: float = 1.4, fraction_small: float = 0.5,
                  seed: int = 0, tol: float = 1e-4, phi_start: float | None = None,
                  dphi: float = 1e-2, energy_tol: float | None = None,
                  fire: FireSettings | None = None, max_minimizations: int = 500,
                  progress: bool = False) -> JammingResult:
    """Find the jamming packing fraction of frictionless harmonic soft discs/spheres.

    O'Hern et al. (2003) protocol: ``n`` particles (a number fraction ``fraction_small`` of
    diameter 1, the rest of diameter ``size_ratio``) at random positions in a periodic box
    at ``phi_start`` (default 0.80 in 2D, 0.60 in 3D) are relaxed by FIRE; then the box is
    rescaled affinely, compressing by ``dphi`` while the minimised energy per particle E/n is
    <= ``energy_tol`` and decompressing while it is above, halving ``dphi`` at every
    reversal, until a compression by at most ``tol`` turns an unjammed minimum into a
    jammed one: ``phi_unjammed < phi_J <= phi_j`` with ``phi_j - phi_unjammed <= tol`` (for
    this configuration's history).

    Args:
        n: number of particles (>= 8).
        dim: 2 or 3.
        size_ratio: large/small diameter ratio (>= 1; 1 is monodisperse).
        fraction_small: number fraction of small particles in [0, 1].
        seed: seed of the random initial positions (and the size order).
        tol: resolution in packing fraction, in (0, 0.05].
        phi_start: packing fraction of the random initial state.
        dphi: initial compression step, in [tol, 0.1].
        energy_tol: energy per particle (eps) at or below which a state counts as unjammed.
            Default ``max(1e-16, 1e-3 tol^2)`` (1e-11 for tol = 1e-4): above jamming
            E/n ~ (phi - phi_J)^2, so a state relaxing below that is unjammed or within
            ~0.03 tol of its transition, and minimisations stop there instead of creeping
            to O'Hern's literal 1e-16 (pass ``energy_tol=1e-16`` for that; slower).
        fire: minimiser settings.
        max_minimizations: budget of compress/decompress steps.
        progress: show a tqdm progress bar.

    A minimisation ends as soon as E/n <= ``energy_tol`` (unjammed) or at force balance
    (jammed if E/n > ``energy_tol``). One still relaxing after ``fire.max_iter`` iterations
    with E/n <= 10 ``energy_tol`` is marginal and counted unjammed (see
    :attr:`JammingResult.marginal`); the returned state is always a force-balanced minimum.

    Raises:
        PackingError: if a minimisation neither reaches zero energy nor force balance (and
            is not marginal), or no bracket is found within ``max_minimizations``.
    """
    n = check_int("n", n, 8, None)
    dim = check_int("dim", dim, 2, 3)
    size_ratio = check_real("size_ratio", size_ratio, 1.0, 100.0)
    fraction_small = check_real("fraction_small", fraction_small, 0.0, 1.0)
    seed = check_int("seed", seed, 0, None)
    tol = check_real("tol", tol, 0.0, 0.05, lo_open=True)
    if phi_start is None:
        phi_start = 0.80 if dim == 2 else 0.60
    phi = check_real("phi_start", phi_start, 0.0, 1.0, lo_open=True, hi_open=True)
    dphi = check_real("dphi", dphi, tol, 0.1)
    if energy_tol is None:
        energy_tol = max(1e-16, 1e-3 * tol * tol)
    energy_tol = check_real("energy_tol", energy_tol, 0.0, None, lo_open=True)
    max_minimizations = check_int("max_minimizations", max_minimizations, 2, None)
    fire = FireSettings() if fire is None else fire
    if not isinstance(fire, FireSettings):
        raise TypeError(f"fire must be a FireSettings, got {type(fire).__name__}")

    rng = np.random.default_rng(seed)
    radii = Bidisperse(0.5, size_ratio, fraction_small)(rng, n)
    vp = float(_ball_volume(radii, dim).sum())

    def box_at(p: float) -> float:
        return (vp / p) ** (1.0 / dim)

    if box_at(0.95) <= 4.0 * float(radii.max()):
        raise ValueError(f"n={n} is too small for dim={dim}: the periodic box must stay wider "
                         "than two large diameters up to phi = 0.95")
    length = box_at(phi)
    x3 = np.zeros((n, 3))
    x3[:, :dim] = rng.random((n, dim)) * length
    # Reduced unit: the smallest diameter, so that no pair is stiffer than 1 (FIRE's dt).
    unit = float(2.0 * radii.min())

    def relax(p: float, x: np.ndarray):
        box = Box((0.0,) * dim, (box_at(p),) * dim, periodic=True)
        sys_ = _System(box, radii, unit)
        xr = x / unit
        e, _, fm, it, why = sys_.minimize(xr, fire, energy_tol * n, -1.0)
        e /= n
        marginal = why == _pk.STOP_MAX_ITER and e > energy_tol
        if marginal and e > e_marginal:
            raise PackingError(f"FIRE did not converge at phi={p:.6f} within "
                               f"max_iter={fire.max_iter} (E/n={e:.3e}, max|F|={fm:.3e})")
        # A marginal state (still relaxing at the budget with E/n <= 10 energy_tol) counts
        # as unjammed (critical slowing down right at the transition).
        return xr * unit, e, it, sys_, e > energy_tol and not marginal, marginal

    bar = _progress(progress, f"jamming n={n} d={dim}")
    e_marginal = 10.0 * energy_tol
    x3, e, iters, sys_, jammed, marg = relax(phi, x3)
    mins = 1
    n_marginal = int(marg)
    phi_unjammed = math.nan if jammed else phi
    direction = -1.0 if jammed else 1.0
    while True:
        p_new = phi + direction * dphi
        if not 0.0 < p_new < 1.0:
            raise PackingError(f"packing fraction left (0, 1) at phi={p_new:.6f}")
        if mins >= max_minimizations:
            raise PackingError(f"no bracket of width tol={tol:g} after {mins} "
                               f"minimisations (phi={phi:.6f}, dphi={dphi:.2e})")
        x3 = x3 * (box_at(p_new) / box_at(phi))
        phi = p_new
        x3, e, it, sys_, jammed, marg = relax(phi, x3)
        iters += it
        mins += 1
        n_marginal += int(marg)
        step, compressed = dphi, direction > 0
        if not jammed:
            phi_unjammed = phi
        new_dir = -1.0 if jammed else 1.0
        if new_dir != direction:
            dphi *= 0.5
            direction = new_dir
        if bar is not None:
            bar.update(1)
            bar.set_postfix(phi=f"{phi:.5f}", dphi=f"{dphi:.1e}", E=f"{e:.1e}")
        # Done once a compression by <= tol took an unjammed state to a jammed one.
        if jammed and compressed and step <= tol:
            break
    if bar is not None:
        bar.close()
    phi_j, xj, ej = phi, x3, e
    xr = xj / unit
    pairs, _, _, _, virial = sys_.contacts(xr)
    keep = remove_rattlers(pairs, n, dim)
    live = keep[pairs[:, 0]] & keep[pairs[:, 1]]
    n_keep = int(keep.sum())
    z = 2.0 * int(live.sum()) / n_keep if n_keep else 0.0
    # Virial pressure in eps / unit^dim, converted to eps / sigma_small^dim (sigma_small = 1).
    vol = box_at(phi_j) ** dim
    pressure = virial / (dim * vol / unit**dim) / unit**dim
    return JammingResult(
        phi_j=float(phi_j), phi_unjammed=float(phi_unjammed),
        positions=_readonly(xj[:, :dim].copy()), radii=_readonly(radii),
        box=_readonly(np.full(dim, box_at(phi_j))), energy=float(ej),
        energy_tol=float(energy_tol),
        pressure=float(pressure), z=float(z), n_rattlers=int(n - n_keep),
        contacts=_readonly(pairs), iterations=int(iters), minimizations=int(mins),
        marginal=n_marginal,
    )


# ---------------------------------------------------------------------------- frictional
@dataclass(frozen=True)
class FrictionalJammingResult:
    """The static packings of :func:`frictional_jamming_point` and their p -> 0 limit.

    Units: lengths in small-particle diameters d, masses in the small particle's mass m,
    stiffness in k_n, time in ``tau = sqrt(m / k_n)``; pressures reduced as
    ``p d^(dim-2) / k_n`` (3D: ``p d / k_n``, about the relative overlap of a contact).
    Hertz contacts: stiffness in E* (``k_n = E* d``), pressures ``p d^(dim-3) / E*``.

    Attributes:
        phi_j: jamming packing fraction, the intercept of the least-squares line
            ``phi = phi_j + p / modulus`` (Hertz: ``p^(2/3) / modulus``) through the
            equilibrated states (with one state, its packing fraction).
        phi_j_err: standard error of that intercept (nan with fewer than three states).
        modulus: ``dp/dphi`` of that line (Hertz: ``d(p^(2/3))/dphi``).
        friction: Coulomb friction coefficient mu.
        pressures: (k,) measured reduced pressure of each equilibrated state (ascending).
        fractions: (k,) their packing fractions.
        z: (k,) their mean contact numbers with rattlers removed.
        z_j: contact number at jamming, the intercept of ``z = z_j + b sqrt(p)`` (Hertz:
            ``b p^(1/3)``; least squares; nan with one state): 2 dim (isostatic) without
            friction.
        n_rattlers: (k,) their rattler counts.
        min_contacts: the rattler rule used for ``z``: fewer than ``min_contacts`` contacts,
            removed recursively (2 with friction, dim + 1 without; see
            :func:`remove_rattlers`).
        q6: global bond-orientational order Q6 of the contact bonds at the lowest pressure
            (:func:`bond_order_q6`; about 0.575 for fcc, ~N_bonds^-1/2 when disordered; nan
            in 2D).
        positions: (n, dim) centres at the lowest pressure, in ``[0, box)``.
        radii: (n,) radii (0.5 small, 0.5 size_ratio large).
        box: (dim,) periodic box lengths at the lowest pressure.
        contacts: (m, 2) touching pairs at the lowest pressure.
        inertial_number: ``I = rate sqrt(m / (p d^(dim-2)))`` of the compression at each
            target pressure (the servo's largest strain rate).
        phi_start: packing fraction of the initial gas.
        restitution: normal coefficient of restitution of the contacts.
        damping: background viscous damping rate, 1 / tau.
        dt: time step, tau.
        steps: DEM steps taken (the gas's equilibration included).
        contact_model: ``"linear"`` or ``"hertz"``.
        boundary: ``"isotropic"`` or ``"stress"`` (see :func:`frictional_jamming_point`).
    """

    phi_j: float
    phi_j_err: float
    modulus: float
    friction: float
    pressures: np.ndarray
    fractions: np.ndarray
    z: np.ndarray
    z_j: float
    n_rattlers: np.ndarray
    min_contacts: int
    q6: float
    positions: np.ndarray
    radii: np.ndarray
    box: np.ndarray
    contacts: np.ndarray
    inertial_number: float
    phi_start: float
    restitution: float
    damping: float
    dt: float
    steps: int
    contact_model: str = "linear"
    boundary: str = "isotropic"


def bond_order_q6(positions, pairs, box) -> float:
    """Global bond-orientational order ``Q6 = sqrt(4 pi / 13 sum_m |<Y6m>|^2)`` of the
    bonds ``pairs`` (m, 2) between 3D ``positions`` in a periodic ``box`` (minimum image).

    Computed exactly from the addition theorem, ``Q6^2 = <P6(u_a . u_b)>`` over all bond
    pairs. Crystals give 0.575 (fcc), 0.485 (hcp), 0.511 (bcc); disordered packings about
    ``N_bonds^-1/2`` (Steinhardt, Nelson & Ronchetti, PRB 28, 784, 1983).
    """
    x = as_points("positions", positions, 3)
    p = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if len(p) == 0:
        return math.nan
    period = np.asarray(box, dtype=np.float64).reshape(-1)
    if period.shape != (3,):
        raise ValueError(f"box must have 3 lengths, got shape {period.shape}")
    d = x[p[:, 1]] - x[p[:, 0]]
    d -= period * np.rint(d / period)
    u = d / np.linalg.norm(d, axis=1)[:, None]
    total = 0.0
    for a in range(0, len(u), 1024):
        c2 = (u[a: a + 1024] @ u.T) ** 2
        total += float((((231.0 * c2 - 315.0) * c2 + 105.0) * c2 - 5.0).sum()) / 16.0
    return math.sqrt(max(total, 0.0)) / len(u)


def frictional_jamming_point(
        n: int, dim: int = 3, friction: float = 0.3, seed: int = 0,
        pressures: Sequence[float] | None = None, inertial_number: float = 1e-3,
        phi_start: float = 0.45, size_ratio: float = 1.0, fraction_small: float = 0.5,
        restitution: float = 1e-4, damping: float = 0.02, dt_fraction: float = 0.04,
        pressure_tol: float = 0.01, energy_tol: float = 1e-8, force_tol: float = 1e-3,
        max_steps: int = 20_000_000, progress: bool = False,
        tangential_ratio: float | None = None, contact_model: str = "linear",
        poisson_ratio: float = 0.3, angular_damping: float | None = None,
        boundary: str = "isotropic", equilibrate: float = 20.0,
        gas_overlap: float = 0.01) -> FrictionalJammingResult:
    """Jamming packing fraction of frictional soft spheres by pressure-controlled
    compression of a granular gas (DEM with Coulomb friction and tangential history).

    Protocol (Agnolin & Roux, PRE 76, 061302, 2007, procedure A; Makse, Johnson & Schwartz,
    PRL 84, 4160, 2000): ``n`` spheres (diameter 1, a fraction ``fraction_small`` by number,
    the rest ``size_ratio``) at random non-overlapping positions at ``phi_start`` in a
    periodic box, equilibrated as an elastic, frictionless fluid (``equilibrate``; the
    granular gas of Agnolin & Roux), are compressed by growing all radii by one factor,
    i.e. isotropic strain
    at the rate ``rate = I sqrt(p_t) (1 - p / p_t)`` (reduced units; clipped to
    ``+-I sqrt(p_t)``), a servo on the contact virial pressure p that holds the inertial
    number at most ``inertial_number`` and stops at the target ``p_t``. A state counts as
    static when ``|p / p_t - 1| <= pressure_tol``, the kinetic energy per non-rattler is at
    most ``energy_tol p d^dim`` and every non-rattler's net force (torque) is at most
    ``force_tol`` times the mean normal contact force (times d / 2). The gas is compressed
    to the largest target and then decompressed through the smaller ones in turn (the
    servo unloads 10x slower than it loads), approaching jamming from above as Silbert
    (Soft Matter 6, 2918, 2010) does; ``phi(p)``, linear in p for linear contacts, is
    extrapolated to ``p -> 0``.

    Contacts (``contact_model``): ``"linear"`` spring-dashpot, ``k_n = 1``, ``k_t = 2/7 k_n``
    (``tangential_ratio``), damping of both set by ``restitution`` (default 1e-4, damping
    ratio 0.95; Agnolin & Roux use 0.98); or ``"hertz"``, Hertz-Mindlin as Agnolin & Roux
    use it: ``F_n = 4/3 E* sqrt(R* delta) delta`` with ``E* = 1``, Mindlin's tangential
    stiffness ``8 G* sqrt(R* delta)`` (``k_t / k_n = 2 (1 - nu) / (2 - nu)``, 0.82 for
    ``poisson_ratio`` 0.3), Tsuji damping from ``restitution``. Both have the Coulomb cap
    ``friction |F_n|`` and background damping ``damping`` (1/tau) on velocities
    (``angular_damping`` on rotations). Masses
    stay fixed while the radii grow (the box shrinks in units of d). ``friction=0`` runs the
    same path frictionless: the cross-check against O'Hern et al. (2003).

    Hertz contacts reduce pressures as ``p d^(dim-3) / E*`` (A&R's stiffness level is
    ``kappa = (2 / p)^(2/3)``); overlaps grow as ``p^(2/3)``, so ``phi`` is fitted against
    ``p^(2/3)`` and ``z`` against ``p^(1/3)``.

    Args:
        n: number of particles (>= 16).
        dim: 2 (spheres moving in a plane; use a bidisperse ``size_ratio``) or 3.
        friction: mu >= 0.
        seed: seed of the initial gas (and the size order).
        pressures: target reduced pressures, each in (0, 0.05): ``p d^(dim-2) / k_n``
            (default 1e-3, 2e-3, 4e-3) or, for Hertz, ``p d^(dim-3) / E*`` (default
            6.25e-5, 1.25e-4, 2.5e-4: kappa = 400-1000, overlaps about those of the linear
            default).
        inertial_number: I of the compression at each target, in (0, 0.1].
        phi_start: packing fraction of the initial gas, in [0.05, 0.55] (3D) or
            [0.05, 0.75] (2D).
        size_ratio, fraction_small: as :func:`jamming_point`.
        restitution: normal restitution in (0, 1].
        damping: background damping rate, 1/tau (>= 0).
        dt_fraction: time step as a fraction of the binary contact time
            ``pi sqrt(m / (2 k_n))`` (Hertz: of the stiffest contact expected at the
            largest target), in (0, 0.2]; times ``sqrt((2/7) / (k_t / k_n))`` where
            ``k_t / k_n > 2/7``.
        pressure_tol, energy_tol, force_tol: the static-state criteria above.
        max_steps: budget of DEM steps (the equilibration included).
        progress: show a tqdm progress bar.
        tangential_ratio: linear ``k_t / k_n``, in (0, 1] (default 2/7, Silbert et al.
            2001; Mindlin's ratio ``2 (1 - nu) / (2 - nu)`` is 0.82 for nu = 0.3). Hertz
            contacts take Mindlin's ratio from ``poisson_ratio`` instead.
        contact_model: ``"linear"`` or ``"hertz"`` (Hertz-Mindlin).
        poisson_ratio: nu of the Hertz-Mindlin contacts, in [0, 0.5).
        angular_damping: background damping rate of the angular velocities, 1/tau (>= 0;
            default ``damping``). Without it a particle held by two contacts can spin
            about their chord for ever (no contact resists that spin), and its kinetic
            energy never meets ``energy_tol``.
        boundary: ``"isotropic"`` (isotropic strain: the box keeps its shape) or
            ``"stress"``: each periodic box length also adjusts, at constant volume, until
            every normal stress ``sigma_aa`` equals the pressure (a stress-controlled cell,
            as Agnolin & Roux's); a static state then also needs every ``sigma_aa`` within
            ``pressure_tol`` of the target.
        equilibrate: length of the equilibration of the initial gas, in free-flight
            diameters ``d / v_rms`` (>= 0; 0 compresses random_packing's positions as
            they are). The gas runs elastic and frictionless, without background damping,
            from Maxwellian velocities; then its velocities are zeroed and compression
            starts. random_packing's positions are not an equilibrium fluid: relaxing the
            random overlaps leaves a network of pairs at the clearance gap, and with
            friction they lock as soon as they close (mu = 0.3, N = 500: phi_J
            0.5710 +- 0.0032 from those positions, 0.5903 +- 0.0022 from the fluid).
        gas_overlap: the gas's ``v_rms`` is the relative speed whose head-on collision
            overlaps by ``gas_overlap d``: the smaller, the nearer the fluid is to hard
            spheres at ``phi_start``; in (0, 0.1].

    Raises:
        PackingError: when the budget ends before every target is a static state.
    """
    from .config import ContactModel
    from .world import World

    n = check_int("n", n, 16, None)
    dim = check_int("dim", dim, 2, 3)
    friction = check_real("friction", friction, 0.0, None)
    seed = check_int("seed", seed, 0, None)
    contact_model = check_choice("contact_model", contact_model, ("linear", "hertz"))
    hertz = contact_model == "hertz"
    if pressures is None:
        pressures = (6.25e-5, 1.25e-4, 2.5e-4) if hertz else (1e-3, 2e-3, 4e-3)
    targets = np.asarray(pressures, dtype=np.float64).reshape(-1)
    if targets.size == 0:
        raise ValueError("pressures must hold at least one target pressure")
    for q, pt in enumerate(targets):
        check_real(f"pressures[{q}]", float(pt), 0.0, 0.05, lo_open=True, hi_open=True)
    targets = np.sort(targets)[::-1]  # compress to the largest, then decompress
    inertial_number = check_real("inertial_number", inertial_number, 0.0, 0.1, lo_open=True)
    phi_start = check_real("phi_start", phi_start, 0.05, 0.55 if dim == 3 else 0.75)
    size_ratio = check_real("size_ratio", size_ratio, 1.0, 10.0)
    fraction_small = check_real("fraction_small", fraction_small, 0.0, 1.0)
    restitution = check_real("restitution", restitution, 0.0, 1.0, lo_open=True)
    damping = check_real("damping", damping, 0.0, None)
    dt_fraction = check_real("dt_fraction", dt_fraction, 0.0, 0.2, lo_open=True)
    pressure_tol = check_real("pressure_tol", pressure_tol, 0.0, 0.5, lo_open=True)
    energy_tol = check_real("energy_tol", energy_tol, 0.0, None, lo_open=True)
    force_tol = check_real("force_tol", force_tol, 0.0, 1.0, lo_open=True)
    max_steps = check_int("max_steps", max_steps, 1, None)
    if tangential_ratio is None:
        tangential_ratio = 2.0 / 7.0
    elif hertz:
        raise ValueError(f"tangential_ratio={tangential_ratio!r} is for linear contacts; "
                         "Hertz-Mindlin contacts take k_t / k_n from poisson_ratio")
    tangential_ratio = check_real("tangential_ratio", tangential_ratio, 0.0, 1.0, lo_open=True)
    poisson_ratio = check_real("poisson_ratio", poisson_ratio, 0.0, 0.5, hi_open=True)
    angular_damping = damping if angular_damping is None else \
        check_real("angular_damping", angular_damping, 0.0, None)
    stress = check_choice("boundary", boundary, ("isotropic", "stress")) == "stress"
    equilibrate = check_real("equilibrate", equilibrate, 0.0, None)
    gas_overlap = check_real("gas_overlap", gas_overlap, 0.0, 0.1, lo_open=True)

    rng = np.random.default_rng(seed)
    r0 = Bidisperse(0.5, size_ratio, fraction_small)(rng, n)
    vp = float(_ball_volume(r0, dim).sum())
    length = (vp / phi_start) ** (1.0 / dim)
    # the periodic box must stay wider than twice the World's pair cutoff (2.5 r_max)
    # up to a packing fraction of 0.9
    grow = (0.9 / phi_start) ** (1.0 / dim)
    if length <= 5.0 * float(r0.max()) * grow:
        raise ValueError(f"n={n} is too small for dim={dim} and size_ratio={size_ratio}: "
                         "the periodic box must stay wider than 2.5 large diameters")
    gas = random_packing(Box((0.0,) * dim, (length,) * dim, periodic=True),
                         fraction=phi_start, radii=r0, seed=seed)
    r0 = np.asarray(gas.radii, dtype=np.float64)

    le = math.log(restitution)
    zeta = -le / math.sqrt(math.pi**2 + le**2)
    if hertz:
        # E* = 1; the time step resolves the stiffest contact expected at the largest
        # target (mean force ~ p d^2, the strongest ~ 5x; R* = d / 4, m* = m / 2)
        contact = ContactModel(model="hertz", restitution=restitution, friction=friction,
                               youngs_modulus=2.0 * (1.0 - poisson_ratio**2),
                               poisson_ratio=poisson_ratio, limit_damping=True)
        k_max = 2.0 * math.sqrt(0.25 * (7.5 * float(targets.max())) ** (2.0 / 3.0))
        ratio = 2.0 * (1.0 - poisson_ratio) / (2.0 - poisson_ratio)
    else:
        kt = tangential_ratio
        contact = ContactModel(stiffness=1.0, restitution=restitution, friction=friction,
                               tangential_stiffness=kt, limit_damping=True,
                               tangential_damping_rate=2.0 * zeta * math.sqrt(kt / 0.5))
        k_max, ratio = 1.0, kt
    # the tangential dashpot (c_t ~ sqrt(k_t)) acts on the stiff tangential-rotational
    # mode, and an explicit step is stable only for dt below ~2 / (its damping rate): keep
    # the margin of k_t = 2/7 k_n for stiffer springs (at 0.8 and dt_fraction 0.04 a
    # packing never settles: measured, N = 64, mu = 0.5)
    dt = dt_fraction * math.pi * math.sqrt(0.5 / k_max) * min(1.0, math.sqrt(2.0 / 7.0 / ratio))
    world = World(dim=dim, dt=dt, contact=contact, periodic=[(0.0, length)] * dim,
                  dt_safety=1.0)
    # density: the small particle's mass is 1 (World masses are spheres in 2D too)
    idx = world.add_particles(gas.positions, r0, density=1.0 / ((4.0 / 3.0) * math.pi / 8.0))
    if equilibrate > 0.0:
        # head-on at relative speed u, reduced mass 1/2: linear delta = u sqrt(m* / k_n);
        # Hertz m* u^2 / 2 = 8/15 E* sqrt(R*) delta^(5/2), R* = 1/4
        v_rms = (gas_overlap * math.sqrt(2.0) if not hertz
                 else math.sqrt(16.0 / 15.0 * 0.5 * gas_overlap**2.5 / 0.5))
        world.contact = contact.with_(friction=0.0, restitution=1.0,
                                      tangential_damping_rate=0.0)
        v = np.random.default_rng([seed, 1]).normal(0.0, v_rms / math.sqrt(dim), (n, dim))
        world.set_velocities(idx, v - v.mean(axis=0))
        eq_steps = int(math.ceil(equilibrate / v_rms / dt))
        world.step(eq_steps)
        world.contact = contact
        world.set_velocities(idx, np.zeros((n, dim)))
    else:
        eq_steps = 0
    world.damping_rate = damping
    mass = world.masses.copy()
    inertia = 0.4 * mass * r0**2  # times s^2 as the radii grow
    vol = length**dim
    mc = dim + 1 if friction == 0.0 else 2

    def unit(s: float) -> float:  # World pressure per reduced pressure (k_n = E* = 1)
        return s ** ((3 if hertz else 2) - dim)

    def state(s: float):
        """Contacts, reduced pressure and reduced normal stresses sigma_aa (dim,)."""
        c = world.contacts()
        rad = r0 * s
        pr, fn = c.pairs, c.normal_forces
        arm = rad[pr[:, 0]] + rad[pr[:, 1]] - c.overlaps
        p = float((fn * arm).sum()) / (dim * vol) / unit(s)
        if not stress:
            return c, p, None
        nrm = c.normals[:, :dim]
        force = fn[:, None] * nrm + c.tangential_forces[:, :dim]  # on j
        return c, p, (arm[:, None] * nrm * force).sum(axis=0) / vol / unit(s)

    def static(c, p_red: float, s: float) -> tuple[bool, np.ndarray, str]:
        """Whether the state is static, the non-rattlers, and each criterion's residual
        as a multiple of its tolerance (<= 1 passes)."""
        keep = remove_rattlers(c.pairs, n, dim, min_contacts=mc)
        if not keep.any() or len(c.normal_forces) == 0:
            return False, keep, "no force-carrying contacts"
        fmean = float(c.normal_forces.mean())
        v = world.velocities[keep]
        w = world.angular_velocities[keep]
        w2 = w**2 if dim == 2 else (w**2).sum(axis=1)
        ke = 0.5 * float((mass[keep] * (v**2).sum(axis=1)).sum()
                         + (inertia[keep] * s**2 * w2).sum()) / int(keep.sum())
        ke_r = ke / (energy_tol * p_red * unit(s) * s**dim)  # p d^dim in World units
        fmax = float(np.linalg.norm(world.forces[keep], axis=1).max())
        tq = world.torques[keep]
        tmax = float(np.abs(tq).max() if dim == 2 else np.linalg.norm(tq, axis=1).max())
        f_r = fmax / (force_tol * fmean)
        t_r = tmax / (force_tol * fmean * 0.5 * s)
        info = (f"residuals in units of their tolerances: kinetic energy {ke_r:.3g}, "
                f"net force {f_r:.3g}, net torque {t_r:.3g}")
        return max(ke_r, f_r, t_r) <= 1.0, keep, info

    bar = _progress(progress, f"frictional jamming n={n} d={dim} mu={friction:g}")
    if bar is not None:
        bar.unit = "step"
    s, steps = 1.0, eq_steps
    recs: list[tuple[float, float, float, int]] = []
    info = ""
    for pt in targets:
        rate_max = inertial_number * math.sqrt(pt)
        # chunk: one radius update changes overlaps by <= 5 % of the target's (mean
        # overlap ~ p d (linear) or (1.5 p)^(2/3) d (Hertz))
        overlap = (1.5 * pt) ** (2.0 / 3.0) if hertz else pt
        chunk = int(min(100, max(5, 0.05 * overlap / (rate_max * dt))))
        while True:
            c, p, sig = state(s)
            err = 1.0 - p / pt
            dev = float(np.abs(sig - p).max()) / pt if stress else 0.0
            if abs(err) <= pressure_tol and dev <= pressure_tol:
                ok, keep, info = static(c, p, s)
                if ok:
                    break
            else:
                apart = f", normal stresses {100 * dev:.3g} % apart" if stress else ""
                info = (f"pressure {100 * abs(err):.3g} % off its target{apart}, "
                        f"pressure_tol {100 * pressure_tol:g} %")
            if steps >= max_steps:
                if bar is not None:
                    bar.close()
                raise PackingError(
                    f"no static state at p={pt:g} within max_steps={max_steps} (now "
                    f"p={p:.4g}, phi={float(_ball_volume(r0 * s, dim).sum()) / vol:.5f}; "
                    f"{info})")
            # decompress 10x slower: the servo lags the packing's response, and an
            # overshoot while unloading would unjam it
            s *= math.exp(rate_max * (min(1.0, err) if err > 0.0 else 0.1 * max(-1.0, err))
                          * chunk * dt)
            world.set_radii(idx, r0 * s, keep_mass=True)
            if stress:  # stretch the axes that carry more than the mean, at constant volume
                e = rate_max * chunk * dt * np.clip((sig - p) / pt, -1.0, 1.0)
                world.scale_box(np.exp(e - e.mean()))
            world.step(chunk)
            if angular_damping > 0.0:
                world.set_angular_velocities(idx, world.angular_velocities
                                             * math.exp(-angular_damping * chunk * dt))
            steps += chunk
            if bar is not None and steps % (200 * chunk) < chunk:
                bar.update(200 * chunk)
                bar.set_postfix(p=f"{p:.2e}", target=f"{pt:.1e}")
        live = keep[c.pairs[:, 0]] & keep[c.pairs[:, 1]]
        n_keep = int(keep.sum())
        phi = float(_ball_volume(r0 * s, dim).sum()) / vol
        recs.append((p, phi, 2.0 * int(live.sum()) / n_keep, n - n_keep))
    if bar is not None:
        bar.close()
    lengths = world.box_lengths
    x = np.mod(world.positions, lengths)  # the lowest pressure's state
    x = np.where(x >= lengths, x - lengths, x) / s
    box, pairs = lengths / s, c.pairs.copy()
    recs.reverse()
    pr = np.array([r[0] for r in recs])
    ph = np.array([r[1] for r in recs])
    px = pr ** (2.0 / 3.0) if hertz else pr  # phi - phi_J is linear in the overlaps
    if len(recs) >= 3:
        coef, cov = np.polyfit(px, ph, 1, cov=True)
        phi_j, err_j, slope = float(coef[1]), float(math.sqrt(cov[1, 1])), float(coef[0])
    elif len(recs) == 2:
        slope = float((ph[1] - ph[0]) / (px[1] - px[0]))
        phi_j, err_j = float(ph[0] - slope * px[0]), math.nan
    else:
        phi_j, err_j, slope = float(ph[0]), math.nan, math.nan
    zs = np.array([r[2] for r in recs])
    zx = px ** 0.5  # z - z_J ~ (phi - phi_J)^(1/2)
    z_j = float(np.polyfit(zx, zs, 1)[1]) if len(recs) >= 2 else math.nan
    q6 = bond_order_q6(x, pairs, box) if dim == 3 else math.nan
    return FrictionalJammingResult(
        phi_j=phi_j, phi_j_err=err_j, modulus=1.0 / slope if slope else math.nan,
        friction=float(friction), pressures=_readonly(pr), fractions=_readonly(ph),
        z=_readonly(zs), z_j=z_j,
        n_rattlers=_readonly(np.array([r[3] for r in recs], dtype=np.int64)),
        min_contacts=mc, q6=float(q6), positions=_readonly(x), radii=_readonly(r0),
        box=_readonly(box), contacts=_readonly(pairs), inertial_number=inertial_number,
        phi_start=phi_start, restitution=restitution, damping=damping, dt=dt,
        steps=int(steps), contact_model=contact_model, boundary=boundary)


# ---------------------------------------------------------------------------- packing
@dataclass(frozen=True)
class PackingResult:
    """An overlap-free random packing from :func:`random_packing` (region units).

    Attributes:
        positions: (n, dim) centres inside the region.
        radii: (n,) radii.
        region: the region filled.
        fraction: packing fraction sum(particle volumes) / region volume.
        min_gap: smallest surface gap over touching-candidate pairs relative to r_i + r_j
            and over walls relative to r_i (>= ``clearance`` by construction).
        max_overlap: largest relative overlap (0.0: none).
        iterations: FIRE iterations used.
    """

    positions: np.ndarray
    radii: np.ndarray
    region: Region
    fraction: float
    min_gap: float
    max_overlap: float
    iterations: int

    @property
    def n(self) -> int:
        """Number of particles."""
        return int(self.radii.shape[0])


RadiiSpec = float | Sequence[float] | np.ndarray | Callable[[np.random.Generator, int],
                                                             np.ndarray]


def _draw(radii: RadiiSpec, rng: np.random.Generator, k: int) -> np.ndarray:
    if callable(radii):
        r = np.asarray(radii(rng, k), dtype=np.float64).reshape(-1)
        if r.shape != (k,):
            raise ValueError(f"radii(rng, {k}) must return {k} radii, got shape {r.shape}")
    else:
        r = np.full(k, float(radii))
    return r


def random_packing(region: Region, fraction: float | None = None, n: int | None = None,
                   radii: RadiiSpec = 0.5, seed: int = 0, clearance: float = 1e-6,
                   fire: FireSettings | None = None) -> PackingResult:
    """Random non-overlapping packing of a region at a packing fraction below jamming.

    Centres are drawn uniformly (each at least its radius from the walls), then FIRE
    relaxes the harmonic soft-sphere energy with all radii inflated by ``2 clearance``
    until no inflated pair overlaps by more than ``clearance``; hence every true surface gap
    is at least ``clearance (r_i + r_j)`` (walls: ``clearance r_i``), i.e. no overlaps.

    Sizes (``radii``): a scalar, a sequence of ``n`` radii, or a callable
    ``radii(rng, k) -> (k,)`` such as :class:`Bidisperse`. With both ``n`` and ``fraction``
    (or explicit radii and ``fraction``) the radii are rescaled by one common factor so the
    fraction is exact. With ``fraction`` alone the radii are taken as given and ``n`` is
    the count whose fraction is nearest (within half a particle volume). With ``n`` alone
    the fraction follows from the radii.

    Raises:
        PackingError: when the relaxation does not remove the overlaps within the
            iteration budget (the fraction is too close to, or above, jamming).
    """
    if not isinstance(region, Region):
        raise TypeError(f"region must be a Region, got {type(region).__name__}")
    seed = check_int("seed", seed, 0, None)
    clearance = check_real("clearance", clearance, 0.0, 0.01, lo_open=True)
    fire = FireSettings() if fire is None else fire
    if not isinstance(fire, FireSettings):
        raise TypeError(f"fire must be a FireSettings, got {type(fire).__name__}")
    if fraction is not None:
        fraction = check_real("fraction", fraction, 0.0, 1.0, lo_open=True, hi_open=True)
    if n is not None:
        n = check_int("n", n, 1, None)
    dim = region.dim
    vol = region.volume
    rng = np.random.default_rng(seed)

    explicit = not callable(radii) and np.ndim(radii) > 0
    n_given = explicit or n is not None
    if explicit:
        r = np.asarray(radii, dtype=np.float64).reshape(-1)
        if n is not None and n != r.shape[0]:
            raise ValueError(f"n={n} does not match the {r.shape[0]} radii given")
        n = r.shape[0]
    elif n is not None:
        r = _draw(radii, rng, n)
    elif fraction is not None:
        probe = _draw(radii, np.random.default_rng(seed + 1), 256)
        mean_v = float(_ball_volume(probe, dim).mean())
        k = int(math.ceil(1.5 * fraction * vol / mean_v)) + 16
        r = _draw(radii, rng, k)
        cum = np.cumsum(_ball_volume(r, dim)) / vol
        while cum[-1] < fraction:
            k *= 2
            r = _draw(radii, rng, k)
            cum = np.cumsum(_ball_volume(r, dim)) / vol
        j = int(np.searchsorted(cum, fraction))
        if j > 0 and fraction - cum[j - 1] < cum[j] - fraction:
            j -= 1
        r = r[: j + 1]
        n = r.shape[0]
    else:
        raise ValueError("give n, fraction or both")
    bad = ~(np.isfinite(r) & (r > 0))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"radii[{i}]={r[i]!r} is outside the valid range (0, inf)")
    if fraction is not None and n_given:
        r = r * (fraction / (float(_ball_volume(r, dim).sum()) / vol)) ** (1.0 / dim)
    phi = float(_ball_volume(r, dim).sum()) / vol

    unit = float(2.0 * r.min())
    sys_ = _System(region, r, unit)
    x3 = np.zeros((n, 3))
    x3[:, :dim] = region.sample(rng, r)
    x3 /= unit
    m = 2.0 * clearance
    r_infl = sys_.rad * (1.0 + m)
    stop = clearance / (1.0 + m)
    e, om, fm, it, why = sys_.minimize(x3, fire, 0.0, stop, rad=r_infl)
    if om > stop:
        raise PackingError(
            f"could not remove the overlaps at fraction={phi:.4f} (n={n}) within "
            f"max_iter={fire.max_iter}: max relative overlap {om:.2e} > {stop:.2e}; the "
            "fraction is probably at or above jamming for this region")
    # Independent check with the true radii over all pairs closer than 2 r_max.
    pairs, ov, _, omax, _ = sys_.contacts(x3)
    gap = _min_gap(sys_, x3, region)
    x = x3[:, :dim] * unit
    if omax > 0.0 or gap < clearance * (1.0 - 1e-6):
        raise PackingError(f"internal check failed: max overlap {omax:.3e}, min gap {gap:.3e}")
    return PackingResult(positions=_readonly(x), radii=_readonly(r), region=region,
                         fraction=phi, min_gap=float(gap), max_overlap=float(max(omax, 0.0)),
                         iterations=int(it))


def _min_gap(sys_: _System, x3: np.ndarray, region: Region) -> float:
    """Smallest relative surface gap: pairs (over r_i + r_j) and walls (over r_i)."""
    skin = 2.0 * float(sys_.rad.max())
    start, nbr = _pk.neighbor_list(x3, sys_.rad, skin, sys_.lo, sys_.hi, sys_.period)
    i = np.repeat(np.arange(x3.shape[0]), np.diff(start))
    d = x3[nbr] - x3[i]
    per = sys_.period
    for a in range(3):
        if per[a] > 0:
            d[:, a] -= per[a] * np.rint(d[:, a] / per[a])
    s = sys_.rad[i] + sys_.rad[nbr]
    gaps = (np.linalg.norm(d, axis=1) - s) / s
    g = float(gaps.min()) if gaps.size else np.inf
    sdf = region.signed_distance(x3[:, : region.dim] * sys_.unit) / sys_.unit
    wall = (-sdf - sys_.rad) / sys_.rad
    if np.isfinite(wall).any():
        g = min(g, float(wall[np.isfinite(wall)].min()))
    return g
