"""A reduced-order jamming segment (planar and 3D): the core rod with the sleeve lumped onto
it.

:class:`ReducedSegment` answers the calls of :class:`jamgym.Segment` that the envs,
controllers and measurements use, on a model of ``n_nodes`` core nodes instead of a few
hundred DEM particles, with a time step set by the control rate rather than by bead
contacts:

- kinematics: a planar chain, node 0 fixed and the base tangent clamped along ``axis``
  (the DEM clamp: a hinge at node 0 whose first edge is the fixed axis, Voronoi length
  ``dx / 2``), axial Kelvin-Voigt springs ``EA / dx`` of rest length ``dx (1 - eps(v))``;
- bending: at every hinge the discrete curvature ``kappa = 2 tan(phi/2) / lbar`` of the
  DEM's rod, and the moment ``M = EI_core kappa + sigma`` (+ a Kelvin-Voigt dashpot), where
  the sleeve moment ``sigma = EI_sleeve(v) (kappa - kappa_p)`` is elastoplastic with linear
  kinematic hardening: ``|sigma - H(v) q| <= M_y(v)``, the plastic curvature ``kappa_p`` and
  the back-curvature ``q`` updated by a return mapping (backward Euler, consistent tangent);
- shape locking: ``kappa_p`` persists as long as the vacuum holds, so a jammed segment
  bent beyond yield keeps a residual shape when the load goes; the core is elastic and
  pulls back, so the residual curvature is ``EI_s kappa_p / (EI_c + EI_s)``;
- venting: a vented granular sleeve flows. Below full vacuum the hardening memory ``q``
  fades at the rate ``vent_relax_rate * (1 - g_EI(v))`` (1/s), so the sleeve can hold
  at most ``M_y(v)`` for long: with the placeholder ``M_y(0) = 0`` a vented sleeve carries
  no static moment (the elastic core straightens the segment, and ``kappa_p`` follows the
  curvature), at intermediate vacuum it holds elastically up to ``M_y(v)``, and jamming a
  bent vented segment locks the shape it has (``sigma = 0`` there) instead of
  straightening it;
- time stepping: implicit Euler (default) or implicit midpoint on all forces, Newton's
  method (consistent tangent, banded solve of the ``2 (n_nodes - 1)`` free coordinates,
  step limiter and line search; a step that still fails is retried as 2..16 sub-steps);
  stable at control-rate steps (1e-3 .. 5e-2 s) at full vacuum. Implicit Euler damps:
  at ``dt = 1e-2`` s its numerical damping ratio of the jammed first mode (26 rad/s) is
  about ``omega dt / 2 = 0.13``; dynamics to be compared with the DEM want ``dt = 1e-3``
  or ``integrator="midpoint"``.

:func:`step_reduced` advances many segments in one compiled call, in parallel over
segments (bit for bit their serial trajectories), for the vector envs.

The planar envs run it with ``model="reduced"`` (``envs.jam_segment``; the moving mass from
:func:`estimate_segment_mass`, so no DEM segment is built).

``ReducedConfig(dim=3)`` makes :class:`ReducedSegment3D` (``ReducedSegment(config)`` builds
it): the same chain and law in space (:mod:`jamgym.kernels.reduced3d`: curvature vectors,
an isotropic sleeve, torsion-free), with the 3D DEM segment's tendons and mass scaling; the
3D env ``JamSegment3D-v0`` runs it with ``model="reduced"``.

Every default marked *placeholder* below is a guess of the right order; the DEM-calibrated
values of the planar and 3D defaults ship in ``jamgym/data`` (:mod:`jamgym.calibrate`), and
an env built for another config warns that it runs the placeholders.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from ._checks import (
    as_vector,
    check_choice,
    check_int,
    check_real,
    check_same_config,
    check_tendon_angles,
)
from .kernels import reduced as _rk
from .kernels import reduced3d as _rk3
from .world import SimulationError

if TYPE_CHECKING:
    from .segment import SegmentConfig

__all__ = ["ReducedConfig", "ReducedSegment", "ReducedSegment3D", "step_reduced",
           "estimate_segment_mass"]


@dataclass(frozen=True)
class ReducedConfig:
    """Parameters of the planar reduced-order segment (SI units). Defaults marked
    *placeholder* are of the right order for ``SegmentConfig()`` but not calibrated.

    Geometry and core (:meth:`from_segment` copies them from a DEM config)
        length: core length L from the clamped base node to the tip node, m.
        n_nodes: number of chain nodes (>= 3).
        core_EI: elastic bending stiffness of the core, N m^2 (0: the proposal's core
            without bending).
        core_EA: axial stiffness of the core, N (springs ``EA / dx``).
        mass: total moving mass of core, sleeve and membrane, kg, lumped on the nodes
            (``mass / (n_nodes - 1)`` each, half at the two ends; the base node's half
            rests on the clamp).
        added_mass: inertial mass without weight, kg, lumped like ``mass`` (0: none): a
            fitted effective inertia (the DEM's first vented mode rings slower than a chain
            of its mass and static stiffness would); it neither hangs nor sags.
        dim: 2 (planar chain) or 3 (a chain in space: :class:`ReducedSegment3D`).
        axis: unit vector from base to tip (default down: (0, -1) in 2D, (0, 0, -1) in 3D).
        tendon_offset: distance of the tendon anchor(s) from the base node, m (2D: along
            the left normal of the axis; 3D: at ``tendon_angles`` around it; the DEM's
            default: the outer radius, 16.2 mm in 2D, 23 mm in 3D).
        tendon_angles: *3D* angle of each tendon anchor around the axis from n1 toward n2,
            rad (the frame of :attr:`jamgym.SegmentConfig.frame`; default four tendons 90
            degrees apart; 2D: one tendon, ``(0.0,)``).
        bend_direction: *3D* angle of :attr:`ReducedSegment3D.normal` (the direction of
            ``set_tendon_tension`` and ``tip_deflection``) from n1 toward n2, rad (2D: 0).
        mass_scaling: *3D* factor on the inertia of every node and of the payload, not on
            their weight (the 3D DEM segment's ``mass_scaling``, 25 by default; 2D: 1).

    Sleeve, a vacuum-dependent elastoplastic law per hinge, with the shape
    ``g(v) = v ** exponent`` (power law; exponent 1 = linear)
        sleeve_EI_vented, sleeve_EI_jammed: elastic bending stiffness of the sleeve at
            v = 0 and v = 1, N m^2; ``EI_s(v) = EI_vented + (EI_jammed - EI_vented)
            g_EI(v)`` (*placeholders* 5e-4, 2e-2).
        stiffness_exponent: exponent of ``g_EI``.
        sleeve_EA_jammed: axial stiffness the sleeve adds to the core's at v = 1, N, scaled
            by ``g_EI(v)`` (0: the core's ``EA`` alone): the jammed sleeve carries axial
            load (the DEM's payload stretches the jammed segment ~19x less than its core).
        yield_moment_vented, yield_moment_jammed: sleeve yield moment ``M_y`` at v = 0 and
            v = 1, N m, interpolated with ``g_y(v) = v ** yield_exponent``
            (*placeholders* 0, 5e-3).
        yield_exponent: exponent of ``g_y``.
        hardening_ratio: post-yield slope of the sleeve moment over its elastic slope,
            in [0, 1) (kinematic hardening modulus ``H = r EI_s / (1 - r)``; *placeholder*).
        vent_relax_rate: rate at which the sleeve's hardening memory (the back-curvature
            ``q``) fades, 1/s, scaled by ``1 - g_EI(v)`` (0 at full vacuum; 0 disables;
            *placeholder*): a vented sleeve then holds at most ``M_y(v)`` for long.
        confinement_EI, confinement_moment: the sleeve's confinement (the membrane
            holding the bead column together), at every vacuum, in parallel with the core
            and the elastoplastic law: an elastic moment without memory that saturates,
            ``M_c tanh(EI_B kappa / M_c)``: bending stiffness ``EI_B`` (N m^2; 0: none)
            at small curvature, at most ``M_c`` (N m; ``inf``: linear). It lets a vented
            sleeve whose friction yields early (a low ``M_y``, fading) hold a sustained
            moderate pull, and a pull beyond ``M_c`` fold it, as the DEM's does.

    Vacuum-induced axial shortening (the jammed sleeve squeezes the core)
        shortening_jammed: axial strain at v = 1 (compression positive), scaled by
            ``v ** shortening_exponent`` (*placeholder*).
        shortening_exponent: its exponent.
        shortening_time: time constant of the shortening's lag behind the vacuum, s (0:
            instant). The vacuum itself follows :meth:`ReducedSegment.set_vacuum` at once,
            like :meth:`jamgym.Segment.set_vacuum` (the envs model the pneumatic lag).
        compaction: fraction of the largest shortening strain so far that stays after
            the vacuum is released, in [0, 1] (0: none): the sleeve compacts under its
            first jam and does not spring back (the DEM's vented start after one vacuum
            cycle is shorter than a fresh one).

    Damping
        damping_rate: mass-proportional damping rate, 1/s (force ``-rate m v``).
        bending_retardation: Kelvin-Voigt time of the hinges, s: the dashpot moment is
            ``tau (EI_c + EI_s(v)) dkappa/dt`` (damping ratio ``tau omega / 2``).
        axial_retardation: Kelvin-Voigt time of the axial springs, s.

    Loads and time stepping
        gravity: gravitational acceleration, m/s^2 (default 9.81 along the axis).
        dt: time step, s (not bound by the stiffness: the integrator is implicit).
        integrator: ``"euler"`` (implicit Euler: robust, damps the stiff modes) or
            ``"midpoint"`` (implicit midpoint: conserves energy, for undamped checks).
        newton_tol: Newton's convergence tolerance on the position update, relative to
            ``length``.
        max_newton: Newton iterations allowed per step.
    """

    length: float = 0.15
    n_nodes: int = 21
    dim: int = 2
    core_EI: float = 1.0e6 * 0.25 * math.pi * 5e-3**4
    core_EA: float = 1.0e6 * math.pi * 5e-3**2
    mass: float = 0.111
    added_mass: float = 0.0
    axis: tuple[float, ...] | None = None
    tendon_offset: float = 0.0162
    tendon_angles: tuple[float, ...] | None = None
    bend_direction: float = 0.0
    mass_scaling: float = 1.0

    sleeve_EI_vented: float = 5e-4
    sleeve_EI_jammed: float = 2e-2
    stiffness_exponent: float = 1.0
    sleeve_EA_jammed: float = 0.0
    yield_moment_vented: float = 0.0
    yield_moment_jammed: float = 5e-3
    yield_exponent: float = 1.0
    hardening_ratio: float = 0.1
    vent_relax_rate: float = 20.0
    confinement_EI: float = 0.0
    confinement_moment: float = math.inf

    shortening_jammed: float = 0.01
    shortening_exponent: float = 1.0
    shortening_time: float = 0.02
    compaction: float = 0.0

    damping_rate: float = 1.0
    bending_retardation: float = 2e-3
    axial_retardation: float = 1e-4

    gravity: tuple[float, float] | None = None
    dt: float = 1e-3
    integrator: str = "euler"
    newton_tol: float = 1e-10
    max_newton: int = 40

    def __post_init__(self) -> None:
        c = "ReducedConfig."
        check_real(c + "length", self.length, 0.0, None, lo_open=True)
        check_int(c + "n_nodes", self.n_nodes, 3, 10000)
        if self.dim not in (2, 3) or isinstance(self.dim, bool):
            raise ValueError(f"{c}dim={self.dim!r} must be the integer 2 (planar) or 3")
        d = self.dim
        object.__setattr__(self, "_axis_defaulted", self.axis is None)
        if self.axis is None:
            object.__setattr__(self, "axis", (0.0, -1.0) if d == 2 else (0.0, 0.0, -1.0))
        check_real(c + "core_EI", self.core_EI, 0.0, None)
        check_real(c + "core_EA", self.core_EA, 0.0, None, lo_open=True)
        check_real(c + "mass", self.mass, 0.0, None, lo_open=True)
        check_real(c + "added_mass", self.added_mass, 0.0, None)
        ax = np.asarray(self.axis, dtype=float)
        n = math.sqrt(sum(float(a) * float(a) for a in ax.reshape(-1)))
        if ax.shape != (d,) or not np.isfinite(ax).all() or n == 0.0:
            raise ValueError(f"{c}axis={self.axis!r} must be a non-zero finite {d}-vector "
                             f"(dim={d})")
        object.__setattr__(self, "axis", tuple(float(a) / n for a in ax))
        check_real(c + "tendon_offset", self.tendon_offset, 0.0, None)
        object.__setattr__(self, "tendon_angles", check_tendon_angles(
            c + "tendon_angles", self.tendon_angles, d))
        if d == 2:  # the planar kernel has no bending direction and no mass scaling
            check_real(c + "bend_direction", self.bend_direction, 0.0, 0.0)
            check_real(c + "mass_scaling", self.mass_scaling, 1.0, 1.0)
        else:
            check_real(c + "bend_direction", self.bend_direction)
            check_real(c + "mass_scaling", self.mass_scaling, 1.0, None)
        check_real(c + "sleeve_EI_vented", self.sleeve_EI_vented, 0.0, None)
        check_real(c + "sleeve_EI_jammed", self.sleeve_EI_jammed, 0.0, None)
        check_real(c + "stiffness_exponent", self.stiffness_exponent, 0.0, None, lo_open=True)
        check_real(c + "sleeve_EA_jammed", self.sleeve_EA_jammed, 0.0, None)
        check_real(c + "yield_moment_vented", self.yield_moment_vented, 0.0, None)
        check_real(c + "yield_moment_jammed", self.yield_moment_jammed, 0.0, None)
        check_real(c + "yield_exponent", self.yield_exponent, 0.0, None, lo_open=True)
        check_real(c + "hardening_ratio", self.hardening_ratio, 0.0, 1.0, hi_open=True)
        check_real(c + "vent_relax_rate", self.vent_relax_rate, 0.0, None)
        check_real(c + "confinement_EI", self.confinement_EI, 0.0, None)
        if self.confinement_moment != math.inf:  # inf: linear
            check_real(c + "confinement_moment", self.confinement_moment, 0.0, None,
                       lo_open=True)
        check_real(c + "shortening_jammed", self.shortening_jammed, -0.5, 0.5)
        check_real(c + "shortening_exponent", self.shortening_exponent, 0.0, None,
                   lo_open=True)
        check_real(c + "shortening_time", self.shortening_time, 0.0, None)
        check_real(c + "compaction", self.compaction, 0.0, 1.0)
        check_real(c + "damping_rate", self.damping_rate, 0.0, None)
        check_real(c + "bending_retardation", self.bending_retardation, 0.0, None)
        check_real(c + "axial_retardation", self.axial_retardation, 0.0, None)
        object.__setattr__(self, "_gravity_defaulted", self.gravity is None)
        if self.gravity is None:
            object.__setattr__(self, "gravity", tuple(9.81 * a for a in self.axis))
        g = np.asarray(self.gravity, dtype=float)
        if g.shape != (d,) or not np.isfinite(g).all():
            raise ValueError(f"{c}gravity={self.gravity!r} must be a finite {d}-vector, m/s^2 "
                             f"(dim={d})")
        object.__setattr__(self, "gravity", tuple(float(a) for a in g))
        check_real(c + "dt", self.dt, 0.0, 1.0, lo_open=True)
        check_choice(c + "integrator", self.integrator, ("euler", "midpoint"))
        check_real(c + "newton_tol", self.newton_tol, 0.0, 1e-3, lo_open=True)
        check_int(c + "max_newton", self.max_newton, 1, 1000)

    # ----------------------------------------------------------------- derived quantities
    @property
    def dx(self) -> float:
        """Rest node spacing at zero vacuum, m."""
        return self.length / (self.n_nodes - 1)

    @property
    def hardening_modulus_jammed(self) -> float:
        """Kinematic hardening modulus ``H`` at v = 1, N m^2."""
        return self.hardening_modulus(1.0)

    def stiffness_shape(self, vacuum: float) -> float:
        """``g_EI(v)``, in [0, 1]."""
        return float(vacuum) ** self.stiffness_exponent

    def sleeve_EI(self, vacuum: float) -> float:
        """Elastic bending stiffness of the sleeve at ``vacuum``, N m^2."""
        return self.sleeve_EI_vented + (self.sleeve_EI_jammed - self.sleeve_EI_vented) \
            * self.stiffness_shape(vacuum)

    def axial_stiffness(self, vacuum: float) -> float:
        """Axial stiffness of core and sleeve at ``vacuum``, N (``EA``)."""
        return self.core_EA + self.sleeve_EA_jammed * self.stiffness_shape(vacuum)

    def yield_moment(self, vacuum: float) -> float:
        """Sleeve yield moment ``M_y(v)``, N m."""
        return self.yield_moment_vented + (self.yield_moment_jammed - self.yield_moment_vented) \
            * float(vacuum) ** self.yield_exponent

    def hardening_modulus(self, vacuum: float) -> float:
        """Kinematic hardening modulus ``H(v) = r EI_s(v) / (1 - r)``, N m^2."""
        r = self.hardening_ratio
        return r * self.sleeve_EI(vacuum) / (1.0 - r)

    def shortening(self, vacuum: float) -> float:
        """Steady axial shortening strain at ``vacuum`` (compression positive)."""
        return self.shortening_jammed * float(vacuum) ** self.shortening_exponent

    def with_(self, **changes) -> ReducedConfig:
        """A validated copy with some fields changed (a default gravity follows a new
        ``axis``)."""
        if ("axis" in changes or "dim" in changes) and "gravity" not in changes and \
                getattr(self, "_gravity_defaulted", False):
            changes = {**changes, "gravity": None}
        if "dim" in changes and changes["dim"] != self.dim:
            # dimension-bound fields left to their defaults follow the new dimension
            if "axis" not in changes and getattr(self, "_axis_defaulted", False):
                changes = {**changes, "axis": None}
            if "tendon_angles" not in changes:
                changes = {**changes, "tendon_angles": None}
        return replace(self, **changes)

    @property
    def frame(self) -> np.ndarray:
        """Rest frame rows: (axis, left normal) in 2D; (axis, n1, n2) in 3D, as
        :attr:`jamgym.SegmentConfig.frame` (``n1`` the world axis least aligned with the
        segment's, projected; ``n2 = axis x n1``)."""
        from .segment import rest_frame

        return rest_frame(self.axis)

    def to_dict(self) -> dict:
        """Plain dict of the fields."""
        return asdict(self)

    @classmethod
    def from_segment(cls, cfg: SegmentConfig, mass: float | str | None = None, seed: int = 0,
                     **changes) -> ReducedConfig:
        """The reduced model of the DEM segment ``cfg`` (a ``SegmentConfig``, planar or 3D):
        the same dimension, length, node count, core EI and EA, axis, gravity, tendon
        anchors (3D: their angles, the bending direction, the mass scaling) and
        total moving mass (``mass``, kg; if None: the bare core's ``rho A L`` when
        ``cfg.sleeve`` is False, else the non-fixed particles' true mass of
        ``Segment(cfg, seed, relax=False)``, which builds the packing: seconds to a
        minute; ``"estimate"``: :func:`estimate_segment_mass`, instant, within 1 %).
        ``changes`` set other fields (the sleeve law: placeholders until calibrated)."""
        from .segment import Segment, SegmentConfig

        if not isinstance(cfg, SegmentConfig):
            raise TypeError(f"cfg must be a SegmentConfig, got {type(cfg).__name__}")
        if mass == "estimate" and cfg.dim == 3:
            raise ValueError("mass='estimate' is planar only: give the 3D segment's mass "
                             "(kg) or None (builds the packing)")
        if mass == "estimate":
            mass = estimate_segment_mass(cfg)
        elif mass is None:
            if not cfg.sleeve:
                mass = cfg.core_density * cfg.area * cfg.length
            else:
                seg = Segment(cfg, seed=seed, relax=False)
                free = ~np.asarray(seg.world.fixed, dtype=bool)
                mass = float(seg._true_mass[free].sum())
        off = cfg.outer_radius if cfg.tendon_offset is None else cfg.tendon_offset
        base = dict(length=cfg.length, n_nodes=cfg.n_core, dim=cfg.dim,
                    core_EI=cfg.EI if cfg.core_bending else 0.0,
                    core_EA=cfg.EA, mass=float(mass), axis=tuple(cfg.axis),
                    gravity=tuple(cfg.gravity), tendon_offset=float(off),
                    mass_scaling=float(cfg.mass_scaling))
        if cfg.dim == 3:
            base.update(tendon_angles=tuple(cfg.tendon_angles),
                        bend_direction=float(cfg.bend_direction))
        if not cfg.sleeve:
            base.update(sleeve_EI_vented=0.0, sleeve_EI_jammed=0.0, yield_moment_vented=0.0,
                        yield_moment_jammed=0.0, shortening_jammed=0.0)
        base.update(changes)
        return cls(**base)


def estimate_segment_mass(cfg: SegmentConfig) -> float:
    """Moving (non-fixed) true mass of the planar DEM segment ``Segment(cfg)``, kg, from
    the config alone, without building the packing (``Segment(cfg).mass`` less the clamped
    base node and base cap).

    Core: ``rho A dx (n_core - 1.5)`` (the base node's half rests on the clamp). Packed
    beads: each strip is filled to the area fraction ``phi`` (the packer picks the count
    whose disc area is nearest), so the bead area is ``phi`` of both strips' area; a bead of
    radius ``r`` weighs ``rho_b 4/3 pi r^3 row_factor``, and for the radii uniform in
    ``r_b (1 +- spread/2)`` the mean of ``r^3`` over the mean of ``r^2`` is
    ``r_b (1 + s^2/4) / (1 + s^2/12)``. Membrane lines and tip cap: their node counts and
    latex weight, as built. Annulus layout: ``n_core beads_per_node`` beads of ``r_b``.
    The estimate misses only the packing's last-bead rounding and the sampled radii's
    scatter: within 1 % of the built segment (tested)."""
    from .segment import SegmentConfig

    if not isinstance(cfg, SegmentConfig):
        raise TypeError(f"cfg must be a SegmentConfig, got {type(cfg).__name__}")
    if cfg.dim != 2:
        raise ValueError(f"SegmentConfig.dim={cfg.dim}: estimate_segment_mass is planar "
                         "(dim=2) for now")
    core = cfg.core_density * cfg.area * cfg.dx * (cfg.n_core - 1.5)
    if not cfg.sleeve:
        return float(core)
    rb = cfg.bead_radius
    if cfg.bead_layout == "annulus":
        return float(core + cfg.n_core * cfg.beads_per_node * cfg.bead_density
                     * 4.0 / 3.0 * math.pi * rb**3 * cfg.row_factor)
    s = cfg.bead_radius_spread
    rm = cfg.membrane_node_radius_m
    R = cfg.membrane_radius_m
    L = cfg.length
    strip = (L - 2.0 * rm) * (R - rm - cfg.core_radius)  # one strip's area, m^2
    disc_area = cfg.packing_fraction * 2.0 * strip  # sum of pi r^2 over the beads
    r_eff = rb * (1.0 + s * s / 4.0) / (1.0 + s * s / 12.0)  # mean r^3 / mean r^2
    beads = cfg.bead_density * 4.0 / 3.0 * r_eff * disc_area * cfg.row_factor
    # membrane (two lines of ns - 1 nodes) and the tip cap, at the latex weight
    ns = max(int(math.ceil(L / (2 * rm * 0.95))), 2)
    ys = np.arange(cfg.core_radius + rm, R + 1e-12, 2 * rm * 0.95)
    n_cap = 2 * (int((ys < R - 0.5 * rm).sum()) + 1)
    light = 930.0 * cfg.membrane_thickness * cfg.depth_m * (L / ns)
    return float(core + beads + (2 * (ns - 1) + n_cap) * light)


class ReducedSegment:
    """The planar reduced-order segment (see the module docstring and
    :class:`ReducedConfig`), with :class:`jamgym.Segment`'s interface.

    Args:
        config: the parameters (default: ``ReducedConfig()``).
        seed: kept for the interface (the model draws nothing at random).
    """

    MAX_SPEED = 50.0  # m/s, as Segment: nothing in a soft segment moves this fast

    def __new__(cls, config: ReducedConfig | None = None, seed: int = 0):
        if cls is ReducedSegment and isinstance(config, ReducedConfig) and config.dim == 3:
            return super().__new__(ReducedSegment3D)  # a 3D config: the 3D chain
        return super().__new__(cls)

    #: the dimension of the chain and its kernel module (the planar class; the 3D class
    #: sets its own)
    _DIM = 2
    _K = _rk

    def __init__(self, config: ReducedConfig | None = None, seed: int = 0) -> None:
        self.config = cfg = ReducedConfig(dim=self._DIM) if config is None else config
        if not isinstance(cfg, ReducedConfig):
            raise TypeError(f"config must be a ReducedConfig, got {type(cfg).__name__}")
        if cfg.dim != self._DIM:
            raise ValueError(f"ReducedConfig.dim={cfg.dim}: {type(self).__name__} needs "
                             f"dim={self._DIM} (ReducedSegment(config) builds the chain of "
                             "config.dim)")
        self.seed = int(seed)
        n, d, K = cfg.n_nodes, self._DIM, self._K
        self._frame = cfg.frame  # rows: axis, normal(s)
        self._a = self._frame[0]
        self._nrm = self._bend_normal()
        self._x = np.ascontiguousarray(np.arange(n)[:, None] * cfg.dx * self._a[None, :])
        self._v = np.zeros((n, d))
        hinge = (n - 1,) if d == 2 else (n - 1, 3)  # plastic curvature: scalar or vector
        self._kp = np.zeros(hinge)
        self._q = np.zeros(hinge)
        self._st = np.zeros(2)  # axial shortening strain, its largest value so far
        m = np.full(n, cfg.mass / (n - 1))
        m[0] *= 0.5
        m[-1] *= 0.5
        self._node_mass = m
        self._mass = m.copy()
        self._lbar = np.full(n - 1, cfg.dx)
        self._lbar[0] = 0.5 * cfg.dx
        self._vacuum = 0.0
        self._tip_force = np.zeros(d)
        self._payload = 0.0
        self._steps = 0
        self._stats = np.zeros(1, dtype=np.int64)  # steps split into sub-steps
        self._init_tendons()
        self._par = p = np.zeros(K.N_PAR)
        p[K.P_DT] = cfg.dt
        p[K.P_THETA] = 1.0 if cfg.integrator == "euler" else 0.5
        p[K.P_EIC] = cfg.core_EI
        p[K.P_EIB] = cfg.confinement_EI
        p[K.P_MC] = cfg.confinement_moment
        p[K.P_DX] = cfg.dx
        p[K.P_TAUB] = cfg.bending_retardation
        p[K.P_TAUA] = cfg.axial_retardation
        p[K.P_ALPHA] = cfg.damping_rate
        p[K.P_GX:K.P_GX + d] = cfg.gravity
        p[K.P_CX:K.P_CX + d] = self._a * cfg.dx
        p[K.P_EPSRATE] = math.inf if cfg.shortening_time == 0 else 1.0 / cfg.shortening_time
        p[K.P_TOL] = cfg.newton_tol * cfg.length
        p[K.P_VMAX] = self.MAX_SPEED
        p[K.P_MAXIT] = cfg.max_newton
        p[K.P_COMPACT] = cfg.compaction
        p[K.P_ADDED] = cfg.added_mass / (n - 1)
        self._init_par(p)
        self._apply()

    # what differs between the planar and the 3D chain (the 3D class overrides these)
    def _bend_normal(self) -> np.ndarray:
        """The direction of tip deflections: the left normal of the axis."""
        return self._frame[1]

    def _init_tendons(self) -> None:
        self._tension = 0.0

    def _init_par(self, p: np.ndarray) -> None:
        p[_rk.P_AX], p[_rk.P_AY] = self.tendon_anchor

    def _apply_tendons(self) -> None:
        self._par[_rk.P_T] = self._tension

    def _run(self, n: int) -> tuple[int, int, int]:
        return _rk.run_reduced(n, self._par, self._mass, self._lbar, self._x, self._v,
                               self._kp, self._q, self._st, self._stats)

    def _energy_into(self, out: np.ndarray) -> None:
        _rk.reduced_energy(self._par, self._mass, self._lbar, self._x, self._v, self._kp,
                           self._q, self._st, out)

    # ------------------------------------------------------------------ parameters
    def _apply(self) -> None:
        cfg, p, v, K = self.config, self._par, self._vacuum, self._K
        p[K.P_EIS] = cfg.sleeve_EI(v)
        p[K.P_KAX] = cfg.axial_stiffness(v) / cfg.dx
        p[K.P_H] = cfg.hardening_modulus(v)
        p[K.P_MY] = cfg.yield_moment(v)
        p[K.P_RELAX] = cfg.vent_relax_rate * (1.0 - cfg.stiffness_shape(v))
        p[K.P_EPS] = cfg.shortening(v)
        p[K.P_FX:K.P_FX + self._DIM] = self._tip_force
        self._apply_tendons()
        self._mass[:] = self._node_mass
        self._mass[-1] += self._payload

    # ------------------------------------------------------------------ loads
    def set_vacuum(self, level: float) -> None:
        """Vacuum level in [0, 1] (0 vented, 1 full vacuum); acts at once."""
        self._vacuum = check_real("vacuum", level, 0.0, 1.0)
        self._apply()

    @property
    def vacuum(self) -> float:
        """Current vacuum level in [0, 1]."""
        return self._vacuum

    def set_tip_force(self, force) -> None:
        """External force on the tip node, N (world frame, ``dim`` components)."""
        d = self._DIM
        f = np.asarray(force, dtype=float)
        if f.shape != (d,) or not np.isfinite(f).all():
            raise ValueError(f"tip force must be {d} finite components, got {force!r}")
        self._tip_force = f.copy()
        self._apply()

    def set_payload(self, mass: float) -> None:
        """Hang a payload of ``mass`` kg at the tip (its weight and inertia)."""
        self._payload = check_real("payload", mass, 0.0, None)
        self._apply()

    @property
    def tendon_anchor(self) -> np.ndarray:
        """Anchor of the tendon beside the base, m: ``tendon_offset`` along the left
        normal of the axis (as :attr:`jamgym.Segment.tendon_anchor`)."""
        return self.config.tendon_offset * self._nrm

    @property
    def tendon_anchors(self) -> np.ndarray:
        """All tendon anchors, m, shape (1, 2)."""
        return self.tendon_anchor[None, :]

    @property
    def n_tendons(self) -> int:
        """Number of tendons (1 in the plane)."""
        return 1

    def set_tendon_tension(self, tension: float) -> None:
        """Tendon tension, N (>= 0): pulls the tip toward :attr:`tendon_anchor`."""
        self._tension = check_real("tendon tension", tension, 0.0, None)
        self._apply()

    def set_tendon_tensions(self, tensions) -> None:
        """Tension of every tendon, N (>= 0), shape (1,)."""
        t = np.asarray(tensions, dtype=float).reshape(-1)
        if t.shape != (1,) or not np.isfinite(t).all() or (t < 0).any():
            raise ValueError(f"tendon tensions must be 1 finite value >= 0 N, got {tensions!r}")
        self.set_tendon_tension(float(t[0]))

    @property
    def tendon_tensions(self) -> np.ndarray:
        """Tension of every tendon, N, shape (1,)."""
        return np.array([self._tension])

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1) -> None:
        """Advance ``n`` time steps. Raises :class:`jamgym.SimulationError` (the state
        stays at the last good step) if a step diverges or Newton fails to converge."""
        n = check_int("n", n, 0, None)
        if n == 0:
            return
        status, done, node = self._run(n)
        err = self._advanced(status, done, node)
        if err is not None:
            raise err

    def _advanced(self, status: int, done: int, node: int) -> SimulationError | None:
        """Count ``done`` steps; the error of a failed step (kernel ``status``), or None."""
        self._steps += int(done)
        K = self._K
        if status == K.OK:
            return None
        what = (f"node {node} became non-finite or faster than {self.MAX_SPEED:g} m/s"
                if status == K.NONFINITE else
                f"Newton's method did not converge in {self.config.max_newton} "
                f"iterations, even in {2 ** K.MAX_SPLIT} sub-steps")
        return SimulationError(
            f"reduced segment diverged: {what} at step {self._steps + 1} (t = "
            f"{self.time:.6g} s); reduce dt (now {self.config.dt:g} s) or check the loads",
            step=self._steps, particle=int(node))

    def run(self, duration: float) -> None:
        """Advance ``duration`` simulated seconds (rounded to whole steps)."""
        duration = check_real("duration", duration, 0.0, None)
        self.step(int(round(duration / self.config.dt)))

    @property
    def split_steps(self) -> int:
        """Steps whose Newton solve failed at ``dt`` and were taken as 2..16 sub-steps
        (since construction; not part of the state)."""
        return int(self._stats[0])

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return self._steps * self.config.dt

    @property
    def dt(self) -> float:
        """Time step, s."""
        return self.config.dt

    # ------------------------------------------------------------------ observation
    @property
    def dim(self) -> int:
        """2 (planar) or 3."""
        return self._DIM

    @property
    def normal(self) -> np.ndarray:
        """The direction of tip deflections: the left normal of the rest axis (2D);
        ``cos(bend_direction) n1 + sin(bend_direction) n2`` (3D)."""
        return self._nrm.copy()

    @property
    def frame(self) -> np.ndarray:
        """Rest frame rows: (axis, left normal) in 2D, (axis, n1, n2) in 3D."""
        return self._frame.copy()

    @property
    def mass(self) -> float:
        """Total mass of the segment, kg (the payload not included)."""
        return float(self.config.mass)

    def core_positions(self) -> np.ndarray:
        """Node positions, m, shape (n_nodes, 2)."""
        return self._x.copy()

    def core_velocities(self) -> np.ndarray:
        """Node velocities, m/s, shape (n_nodes, 2)."""
        return self._v.copy()

    def tip_position(self) -> np.ndarray:
        """Tip node position, m."""
        return self._x[-1].copy()

    def tip_deflection(self) -> float:
        """Tip displacement along :attr:`normal`, m."""
        d = self._x[-1] - self._x[0]
        return float(d[0] * self._nrm[0] + d[1] * self._nrm[1])

    def tip_lateral(self) -> np.ndarray:
        """Tip displacement across the rest axis, (along the left normal,), m."""
        return np.array([self.tip_deflection()])

    def curvature(self) -> np.ndarray:
        """Discrete curvature ``2 tan(phi/2) / lbar`` at each hinge (nodes 0..n-2), 1/m."""
        out = np.empty(self.config.n_nodes - 1)
        _rk.curvatures(self._x, self._lbar, self._par[_rk.P_CX], self._par[_rk.P_CY], out)
        return out

    def plastic_curvature(self) -> np.ndarray:
        """Plastic curvature ``kappa_p`` of the sleeve at each hinge, 1/m."""
        return self._kp.copy()

    def sleeve_moment(self) -> np.ndarray:
        """Elastic sleeve moment ``EI_s(v) (kappa - kappa_p)`` at each hinge, N m (3D: a
        vector per hinge)."""
        return self._par[self._K.P_EIS] * (self.curvature() - self._kp)

    @property
    def shortening(self) -> float:
        """Current axial shortening strain (compression positive)."""
        return float(self._st[0])

    def energy(self) -> dict:
        """Energy by kind, J: kinetic, bond (axial springs), bending (core and sleeve,
        elastic), hardening (stored by kinematic hardening), gravity (relative to the
        origin, payload included), load (potential of the tip force and the tendon), total.
        3D: kinetic with the scaled inertia, gravity with the true masses.
        """
        out = np.zeros(6)
        self._energy_into(out)
        e = dict(zip(("kinetic", "bond", "bending", "hardening", "gravity", "load"),
                     (float(z) for z in out), strict=True))
        e["total"] = float(sum(e.values()))
        return e

    # ------------------------------------------------------------------ state
    _KEYS = ("x", "v", "kappa_p", "q", "shortening", "peak_shortening", "steps", "vacuum",
             "tip_force", "payload", "tendon", "config")

    def get_state(self) -> dict:
        """Full state (restoring it continues the same trajectory bit for bit)."""
        return {"x": self._x.copy(), "v": self._v.copy(), "kappa_p": self._kp.copy(),
                "q": self._q.copy(), "shortening": float(self._st[0]),
                "peak_shortening": float(self._st[1]), "steps": self._steps,
                "vacuum": self._vacuum, "tip_force": self._tip_force.copy(),
                "payload": self._payload, "tendon": self._tendon_state(),
                "config": self.config}

    # what differs between the planar and the 3D chain's state
    def _tendon_state(self):
        return self._tension

    def _check_tendon_state(self, value) -> None:
        check_real("state['tendon']", value, 0.0, None)

    def _restore_tendon_state(self, value) -> None:
        self._tension = float(value)

    def _state_shapes(self) -> tuple[tuple[str, tuple[int, ...]], ...]:
        n, d = self.config.n_nodes, self.dim
        hinge = (n - 1,) if d == 2 else (n - 1, 3)
        return (("x", (n, d)), ("v", (n, d)), ("kappa_p", hinge), ("q", hinge))

    def check_state(self, state: dict) -> None:
        """Raise (``TypeError``/``ValueError`` naming what is wrong) unless ``state`` is a
        :meth:`get_state` of a segment of the same configuration. Changes nothing."""
        if not isinstance(state, dict):
            raise TypeError(f"state must be a dict from ReducedSegment.get_state(), got "
                            f"{type(state).__name__}")
        missing = [k for k in self._KEYS if k not in state]
        if missing:
            raise ValueError(f"state lacks {missing}: not a ReducedSegment.get_state()")
        check_same_config(state["config"], self.config)
        for key, shape in self._state_shapes():
            a = np.asarray(state[key])
            if a.shape != shape or a.dtype.kind != "f" or not np.isfinite(a).all():
                raise ValueError(f"state[{key!r}] must be a finite float array of shape "
                                 f"{shape}, got shape {a.shape}")
        if not np.array_equal(np.asarray(state["x"])[0], self._x[0]):
            raise ValueError("state['x'][0] moves the clamped base node")
        check_real("state['shortening']", state["shortening"], -0.5, 0.5)
        check_real("state['peak_shortening']", state["peak_shortening"], -0.5, 0.5)
        check_int("state['steps']", state["steps"], 0, None)
        check_real("state['vacuum']", state["vacuum"], 0.0, 1.0)
        check_real("state['payload']", state["payload"], 0.0, None)
        self._check_tendon_state(state["tendon"])
        as_vector("state['tip_force']", state["tip_force"], self.dim)

    def set_state(self, state: dict) -> None:
        """Restore a state from :meth:`get_state` (checked first by :meth:`check_state`:
        a refused state leaves the segment unchanged)."""
        self.check_state(state)
        self._x[:] = state["x"]
        self._v[:] = state["v"]
        self._kp[:] = state["kappa_p"]
        self._q[:] = state["q"]
        self._st[0] = state["shortening"]
        self._st[1] = state["peak_shortening"]
        self._steps = int(state["steps"])
        self._vacuum = float(state["vacuum"])
        self._tip_force = np.array(state["tip_force"], dtype=float)
        self._payload = float(state["payload"])
        self._restore_tendon_state(state["tendon"])
        self._apply()


class ReducedSegment3D(ReducedSegment):
    """The 3D reduced-order segment: the planar model's chain in space
    (:mod:`jamgym.kernels.reduced3d`: curvature vectors, an isotropic elastoplastic sleeve
    with the same law and parameters, torsion-free), with the tendons of the 3D DEM
    segment and :class:`jamgym.Segment`'s 3D interface. ``ReducedSegment(config)`` with
    ``config.dim == 3`` builds one.

    Inertia is ``mass_scaling`` times the nodes' (and the payload's) true mass, as in the
    3D DEM segment; weights are the true masses.
    """

    _DIM = 3
    _K = _rk3

    def _bend_normal(self) -> np.ndarray:
        """``cos(bend_direction) n1 + sin(bend_direction) n2``."""
        phi = self.config.bend_direction
        return math.cos(phi) * self._frame[1] + math.sin(phi) * self._frame[2]

    def _init_tendons(self) -> None:
        cfg = self.config
        ang = np.asarray(cfg.tendon_angles)
        self._anchors = cfg.tendon_offset * (np.cos(ang)[:, None] * self._frame[1][None, :]
                                             + np.sin(ang)[:, None] * self._frame[2][None, :])
        self._tend = np.zeros((len(ang), 4))  # anchor, tension
        self._tend[:, :3] = self._anchors
        self._tensions = np.zeros(len(ang))

    def _init_par(self, p: np.ndarray) -> None:
        p[_rk3.P_MSCALE] = self.config.mass_scaling

    def _apply_tendons(self) -> None:
        self._tend[:, 3] = self._tensions

    def _run(self, n: int) -> tuple[int, int, int]:
        return _rk3.run_reduced3(n, self._par, self._tend, self._mass, self._lbar, self._x,
                                 self._v, self._kp, self._q, self._st, self._stats)

    def _energy_into(self, out: np.ndarray) -> None:
        _rk3.reduced_energy3(self._par, self._tend, self._mass, self._lbar, self._x, self._v,
                             self._kp, self._q, self._st, out)

    # ------------------------------------------------------------------ loads
    @property
    def tendon_anchors(self) -> np.ndarray:
        """Anchor of every tendon, m, shape (n_tendons, 3): ``tendon_offset`` from the base
        at ``tendon_angles`` from n1 toward n2 (as :attr:`jamgym.Segment.tendon_anchors`)."""
        return self._anchors.copy()

    @property
    def tendon_anchor(self) -> np.ndarray:
        """Anchor of the first tendon, m."""
        return self._anchors[0].copy()

    @property
    def n_tendons(self) -> int:
        """Number of tendons."""
        return len(self._tensions)

    def set_tendon_tension(self, tension: float) -> None:
        """Bend toward :attr:`normal` with ``tension`` N (>= 0), shared as in
        :meth:`jamgym.Segment.set_tendon_tension`: ``T_k = T max(0, cos(angle_k -
        bend_direction))``."""
        t = check_real("tendon tension", tension, 0.0, None)
        from . import detmath as _dm

        ang = np.asarray(self.config.tendon_angles)
        share = np.maximum(0.0, _dm.cos(ang - self.config.bend_direction))
        self._tensions = t * np.where(share > 1e-12, share, 0.0)
        self._apply()

    def set_tendon_tensions(self, tensions) -> None:
        """Tension of every tendon, N (>= 0), shape (n_tendons,)."""
        k = self.n_tendons
        t = np.asarray(tensions, dtype=float).reshape(-1)
        if t.shape != (k,) or not np.isfinite(t).all() or (t < 0).any():
            raise ValueError(f"tendon tensions must be {k} finite values >= 0 N, got "
                             f"{tensions!r}")
        self._tensions = t.copy()
        self._apply()

    @property
    def tendon_tensions(self) -> np.ndarray:
        """Tension of every tendon, N."""
        return self._tensions.copy()

    # ------------------------------------------------------------------ observation
    def tip_deflection(self) -> float:
        """Tip displacement along :attr:`normal`, m."""
        d = self._x[-1] - self._x[0]
        return float(d @ self._nrm)

    def tip_lateral(self) -> np.ndarray:
        """Tip displacement across the rest axis, (along n1, along n2), m."""
        return self._frame[1:] @ (self._x[-1] - self._x[0])

    def curvature(self) -> np.ndarray:
        """Discrete curvature vector ``kb / lbar`` at each hinge, 1/m, shape (n-1, 3)."""
        out = np.empty((self.config.n_nodes - 1, 3))
        _rk3.curvatures3(self._x, self._lbar, self._par, out)
        return out

    # ------------------------------------------------------------------ state
    # (get_state, check_state, set_state: the planar class's; the ``tendon`` entry holds
    # every tendon's tension)
    def _tendon_state(self):
        return self._tensions.copy()

    def _check_tendon_state(self, value) -> None:
        t = np.asarray(value, dtype=float).reshape(-1)
        if t.shape != (self.n_tendons,) or not np.isfinite(t).all() or (t < 0).any():
            raise ValueError(f"state['tendon'] must be {self.n_tendons} tensions >= 0 N, got "
                             f"{value!r}")

    def _restore_tendon_state(self, value) -> None:
        self._tensions = np.array(value, dtype=float).reshape(-1)


#: the state arrays of a segment that the batched kernel takes, in its order, and the
#: kernel, by dimension
_BATCH = {2: (("_par", "_mass", "_lbar", "_x", "_v", "_kp", "_q", "_st", "_stats"),
              _rk.run_reduced_batch),
          3: (("_par", "_tend", "_mass", "_lbar", "_x", "_v", "_kp", "_q", "_st", "_stats"),
              _rk3.run_reduced3_batch)}
#: :func:`step_reduced`'s typed lists of the last few batches (segment ids -> (the arrays,
#: the lists)); an entry is used only while it holds the very same arrays (the segments
#: update them in place), so a new segment at an old id rebuilds it
_BATCH_CACHE: dict[tuple[int, ...], tuple[list, list]] = {}
_BATCH_CACHE_SIZE = 8


def step_reduced(segments: Sequence[ReducedSegment], n: int) -> list[SimulationError | None]:
    """Advance several reduced segments ``n`` steps each in one compiled call, in parallel
    over segments; each follows exactly the trajectory of ``segment.step(n)`` (bit for bit).

    Returns one entry per segment: None, or the :class:`jamgym.SimulationError` that stopped
    it (at its last good step; the others go on)."""
    from numba.typed import List

    segs = list(segments)
    for k, sg in enumerate(segs):
        if not isinstance(sg, ReducedSegment):
            raise TypeError(f"segments[{k}] must be a ReducedSegment, got {type(sg).__name__}")
    if len({id(sg) for sg in segs}) != len(segs):
        raise ValueError("segments must be distinct ReducedSegment objects (one appears twice)")
    n = check_int("n", n, 0, None)
    if not segs or n == 0:
        return [None] * len(segs)
    dims = {sg.dim for sg in segs}
    if len(dims) > 1:
        raise ValueError("segments must all be planar or all 3D (got both)")
    dim = dims.pop()
    columns, kernel = _BATCH[dim]
    arrays = [[getattr(sg, c) for sg in segs] for c in columns]
    key = (dim,) + tuple(id(sg) for sg in segs)
    hit = _BATCH_CACHE.get(key)
    if hit is not None and all(a is b for mine, theirs in zip(hit[0], arrays, strict=True)
                               for a, b in zip(mine, theirs, strict=True)):
        lists = hit[1]
    else:  # typed lists cost ~0.1 ms per array to build: reuse them while the arrays are
        lists = []
        for col in arrays:
            lst = List()
            for a in col:
                lst.append(a)
            lists.append(lst)
        if len(_BATCH_CACHE) >= _BATCH_CACHE_SIZE:
            del _BATCH_CACHE[next(iter(_BATCH_CACHE))]
        _BATCH_CACHE[key] = (arrays, lists)
    out = np.zeros((len(segs), 3), dtype=np.int64)
    kernel(n, *lists, out)
    return [sg._advanced(int(o[0]), int(o[1]), int(o[2])) for sg, o in zip(segs, out,
                                                                          strict=True)]
