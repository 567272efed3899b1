"""The jamming segment: a bonded core in a bead sleeve enclosed by a vacuum membrane.

A planar (2D) soft robotic segment built on :class:`jamgym.World`:

- core: ``n_core`` nodes along the axis joined by Kelvin-Voigt bonds ``k = E A / dx``
  (the proposal's force) and, unless disabled, discrete-elastic-rod bending
  ``EI kappa^2 lbar / 2`` with ``I = pi r^4 / 4``; the base node and base tangent are
  clamped;
- sleeve: unbonded frictional beads between core and membrane;
- membrane: a chain of small bonded particles around the sleeve, attached to a fixed base
  cap and a tip cap rigidly bonded to the last core nodes, loaded by the pressure
  difference ``v * p_max`` (``jamming_model="pressure"``); or the proposal's
  ``k_c(v) = k_base (1 + gamma v)`` contact stiffening (``jamming_model="stiffness"``).

Planar slice model: every 2D particle of the sleeve stands for a row of identical spheres
across the out-of-plane ``depth``; its mass and contact stiffness are those of the row, and
pressures act over ``depth``. The core is the real round rod (its EI, EA and mass per
length). Gravity acts with the true masses even when ``mass_scaling`` inflates inertia.

3D (``SegmentConfig(dim=3)``), the same parts with the same contact engine:

- core: a clamped discrete elastic rod (:meth:`World.add_rod`: bending EI, twist
  ``GJ = E/(2(1+nu)) pi r^4/2``, the base tangent and material frame clamped) on the same
  axial bonds and node masses;
- sleeve: spheres packed without overlaps in the annulus between core and membrane
  (:class:`jamgym.packing.CylindricalShell`) at the volume ``packing_fraction``;
- membrane: a triangulated tube of bonded particles (:mod:`jamgym.tube`; springs
  ``sqrt(3)/2 E t`` give the latex sheet's in-plane stiffness) from a fixed base cap to a
  tip cap of particle rings rigidly bonded to the last two core nodes; the tube and the
  two end fans are a closed :meth:`World.add_pressure_surface` loaded by ``v p_max``;
- actuation: tendons from anchors beside the base at ``tendon_angles`` around the axis
  to the tip node (default four, 90 degrees apart: any bending plane), an optional
  twisting moment on the core's tip edge (:meth:`Segment.set_tip_torque`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np

from . import detmath as _dm
from ._checks import (
    as_vector,
    check_bool,
    check_choice,
    check_int,
    check_real,
    check_same_config,
    check_tendon_angles,
)
from .config import ContactModel
from .world import World

__all__ = ["SegmentConfig", "Segment"]


#: most bead diameters across a packed sleeve (the default sleeves hold two)
MAX_BEAD_LAYERS = 25
#: most beads in a packed sleeve (estimated; the default 3D sleeve holds about 600: the
#: cost of a step grows linearly with them)
MAX_BEADS = 50_000
#: draws of a planar sleeve strip's bead positions before a packing failure is reported
#: (draw 0 is the one every segment used before redraws existed: a packing seed that built
#: then builds the same beads now)
PACKING_DRAWS = 3

#: fields whose default depends on another field (``None`` given: derived from it);
#: :meth:`SegmentConfig.with_` re-derives them when that field changes
_DERIVED_FROM: dict[str, tuple[str, ...]] = {
    "dim": ("axis", "gravity", "packing_fraction", "bead_radius", "sleeve_thickness",
            "mass_scaling", "tendon_angles"),
    "sleeve": ("dt_safety", "mass_scaling"),
}
_DERIVED = tuple(dict.fromkeys(k for ks in _DERIVED_FROM.values() for k in ks))


def rest_frame(axis) -> np.ndarray:
    """Rest frame of a segment along the unit vector ``axis``, rows: (axis, left normal) in
    2D; (axis, n1, n2) in 3D, ``n1`` the world axis least aligned with ``axis``,
    projected and normalised, ``n2 = axis x n1``."""
    a = np.asarray(axis, dtype=float)
    if a.shape == (2,):
        return np.array([a, [-a[1], a[0]]])
    e = np.eye(3)[int(np.argmin(np.abs(a)))]
    n1 = e - _dm.dot(e, a) * a
    n1 /= _dm.norm(n1)
    return np.array([a, n1, np.cross(a, n1)])


@dataclass(frozen=True)
class SegmentConfig:
    """Parameters of a jamming segment, planar or 3D (SI units throughout).

    Dimension
        dim: 2 (the planar slice, the proposal's setting) or 3. Fields marked *3D* are
            read only in 3D; defaults marked 2D / 3D differ by dimension.

    Geometry and core
        length: core length L from the clamped base node to the tip node, m.
        n_core: number of core nodes (>= 3).
        core_radius: core radius r_core, m (cross-section ``A = pi r^2``, ``I = pi r^4/4``).
        core_youngs_modulus: E of the core, Pa.
        core_density: core density, kg/m^3 (node mass ``rho A dx``; half at the ends).
        core_damping_ratio: damping ratio of the axial Kelvin-Voigt bonds
            (``c_bond = 2 zeta sqrt(k m_node / 2)``).
        core_bending: give the core bending stiffness (the proposal's core has none; in
            3D also its twist).
        axis: unit vector from base to tip in the world frame (default: down, along
            gravity: (0, -1) / (0, 0, -1)).
        core_poisson_ratio: *3D* Poisson ratio of the core, for ``G = E / (2 (1 + nu))``
            of its twist (0.5: silicone is nearly incompressible).

    Sleeve
        sleeve: include the bead sleeve (False leaves the bare core).
        bead_layout: ``"packed"`` (beads packed without overlaps in the sleeve at
            ``packing_fraction`` and relaxed) or ``"annulus"`` (the proposal's rule:
            ``6 n_core`` beads placed at random in annuli ``r_core + 1.5 r_bead`` to
            ``r_core + 3 r_bead`` around the core nodes; overlaps are resolved by a damped
            relaxation of the beads alone before t = 0).
        bead_radius: mean bead radius, m (2D / 3D default 2 mm / 3 mm).
        bead_radius_spread: relative width of the uniform radius distribution
            (radii in ``r (1 -+ spread/2)``), in [0, 0.5].
        bead_density: bead material density, kg/m^3.
        sleeve_thickness: radial gap between core surface and membrane, m (8 mm / 12 mm).
        packing_fraction: target area (2D) or volume (3D) fraction of beads in the sleeve
            (``"packed"``; default 0.74 / 0.55, valid below 0.84 / 0.64).
        beads_per_node: beads per core node for the annulus rule (proposal: 6).

    Membrane
        membrane: enclose the sleeve in a membrane (needed by the pressure model).
        membrane_youngs_modulus: membrane E, Pa.
        membrane_thickness: membrane wall thickness, m.
        membrane_node_radius: radius of the membrane particles, m (default 0.8 r_bead in
            2D, where the chain's gaps stay narrower than the smallest bead; r_bead in 3D).
        membrane_node_spacing: *3D* distance between neighbouring tube nodes, m
            (default ``2.4 r_m``, see :attr:`membrane_spacing_m`; at least ``2 r_m``).
        membrane_node_mass_ratio: inertia of membrane and cap nodes as a fraction of a
            mean bead row's mass (a named mass scaling: latex, 930 kg/m^3, is far lighter and
            would force a much smaller time step). Their weight stays the latex's.
        membrane_hoop: give the membrane the hoop stiffness of the tube it stands for:
            each membrane node is tied to the nearest core node by a tension-only spring
            ``E t l depth / R^2`` (a tube of radius R resists swelling by ``E t / R^2``
            per area; two planar membrane lines alone would balloon under the beads'
            weight).
        membrane_prestrain: hoop strain of the membrane as fitted over the sleeve, in
            [0, 0.5] (default 0: a tube exactly the sleeve's size). A latex tube of rest
            radius ``R / (1 + eps)`` stretched to R carries the hoop tension ``E t eps``
            and squeezes the sleeve by the Laplace pressure ``E t eps / R``
            (:attr:`prestress_pressure`) even when vented. Planar: the hoop springs'
            rest length is shortened by ``eps R`` (needs ``membrane_hoop``); 3D: the
            tube's springs get the eigenstrain of a pure hoop tension ``E t eps`` (no
            axial tension loads the caps).

    Contacts and jamming
        contact_stiffness: normal contact stiffness per sphere contact, N/m (a 2D bead row
            gets ``depth / (2 r_bead)`` times it). Default: chosen so that the largest bead
            overlap under ``p_max`` stays at most 1 % of the radius (mean about 0.3 %).
        restitution: normal coefficient of restitution of every contact.
        friction: Coulomb friction coefficient of every contact (beads, core, membrane).
        jamming_model: ``"pressure"`` (membrane vacuum) or ``"stiffness"`` (proposal).
        p_max: pressure difference at full vacuum, Pa.
        stiffness_gain: gamma of ``k_c(v) = k_base (1 + gamma v)`` (stiffness model).
        depth: out-of-plane depth of the planar slice, m (default: outer diameter).

    Physical defaults (``SegmentConfig()``) and where they come from
        - Hanging segment (axis along gravity), L = 15 cm, 21 nodes, r_core = 5 mm as in
          the proposal. The proposal's 50 kPa core would be crushed by 80 kPa of vacuum,
          so the default core is a firmer platinum silicone, E = 1 MPa (Dragon Skin 30 is
          about 0.6-1 MPa; Marechal et al., Soft Robotics 8, 2021), 1070 kg/m^3.
        - Sleeve: soda-lime glass beads, 4 mm diameter +-10 %, 2500 kg/m^3, friction
          0.4 (dry glass 0.3-0.5), restitution 0.3. The layer is 8 mm thick (two bead
          layers), filled at an area fraction of 0.74 (the strip jams near 0.76).
          Glass beads or ground coffee fill jamming grippers and continuum segments
          (Brown et al., PNAS 107, 2010; Cheng et al., ICRA 2012; Ranzani et al.,
          Bioinspir. Biomim. 10, 2015).
        - Membrane: natural latex, E = 1.4 MPa, 0.5 mm wall (latex balloons and
          sleeves, the membranes of those devices).
        - Vacuum: p_max = 80 kPa, a typical laboratory vacuum (70-90 kPa).
        - 3D (``SegmentConfig(dim=3)``): the same core, materials and vacuum; 6 mm glass
          beads (+-10 %) in a 12 mm sleeve (two layers, 34 mm outer diameter with the
          membrane, like the 25-32 mm modules of Ranzani et al. 2015) at a volume
          fraction of 0.55 (random loose packing; 0.58 no longer fits without overlaps),
          membrane nodes as large as the beads, and ``mass_scaling = 25``.

    Loads and time stepping
        gravity: gravitational acceleration, m/s^2 (``dim`` components; default 9.81
            along the axis).
        tendon_offset: lateral offset of the tendon anchors at the base (along the
            left normal of the axis in 2D), m (default: the outer radius).
        tendon_angles: *3D* angle of each tendon anchor around the axis, from n1 toward n2
            (:attr:`frame`), rad (default four: 0, 90, 180, 270 degrees).
        bend_direction: *3D* angle of :attr:`Segment.normal` (the direction of tip loads,
            deflections and :meth:`Segment.set_tendon_tension`) from n1 toward n2, rad.
        dt: time step, s (default: ``dt_safety`` times the stable bound).
        dt_safety: fraction of the stable bound allowed, (0, 1]; default 0.35 with a
            sleeve, 0.9 for a bare core. The contact bound is that of a single contact; a
            jammed bead touches four or more neighbours, and above about 0.4 the packing
            heats up numerically (measured bead speeds rise tenfold).
        mass_scaling: factor on every particle's (and the 3D core's twist) inertia, not
            its weight, to afford a larger time step; 1 = physical (2D default). The 3D
            default with a sleeve, 25, buys a 5x larger time step (at the physical one the
            3D segment, four times the planar slice's particles, runs at about 0.04
            simulated s per wall s): static equilibria are unchanged, dynamics run
            ``sqrt(25) = 5`` times slower (natural frequencies / 5).
        relax_time: duration of the damped settling run that relaxes the sleeve before
            t = 0, s.
        damping_rate: background viscous damping rate of all particles, 1/s (0: none).
    """

    dim: int = 2
    length: float = 0.15
    n_core: int = 21
    core_radius: float = 5e-3
    core_youngs_modulus: float = 1.0e6
    core_density: float = 1070.0
    core_damping_ratio: float = 0.1
    core_bending: bool = True
    axis: tuple[float, ...] | None = None
    core_poisson_ratio: float = 0.5

    sleeve: bool = True
    bead_layout: str = "packed"
    bead_radius: float | None = None
    bead_radius_spread: float = 0.2
    bead_density: float = 2500.0
    sleeve_thickness: float | None = None
    packing_fraction: float | None = None
    beads_per_node: int = 6

    membrane: bool = True
    membrane_youngs_modulus: float = 1.4e6
    membrane_thickness: float = 5e-4
    membrane_node_radius: float | None = None
    membrane_node_mass_ratio: float = 1.0
    membrane_hoop: bool = True
    membrane_node_spacing: float | None = None
    membrane_prestrain: float = 0.0

    contact_stiffness: float | None = None
    restitution: float = 0.3
    friction: float = 0.4
    jamming_model: str = "pressure"
    p_max: float = 80e3
    stiffness_gain: float = 9.0
    depth: float | None = None

    gravity: tuple[float, ...] | None = None
    tendon_offset: float | None = None
    tendon_angles: tuple[float, ...] | None = None
    bend_direction: float = 0.0
    dt: float | None = None
    dt_safety: float | None = None
    mass_scaling: float | None = None
    relax_time: float = 0.02
    damping_rate: float = 0.0

    def __post_init__(self) -> None:
        c = "SegmentConfig."
        if isinstance(self.dim, bool) or not isinstance(self.dim, (int, np.integer)) or \
                self.dim not in (2, 3):
            raise ValueError(f"{c}dim={self.dim!r} must be the integer 2 (planar) or 3")
        for name in ("core_bending", "sleeve", "membrane", "membrane_hoop"):
            check_bool(c + name, getattr(self, name))
        d = self.dim
        # fields left None and filled with this dimension's default (with_ re-derives them
        # when the dimension changes)
        object.__setattr__(self, "_defaulted", tuple(
            k for k in _DERIVED if getattr(self, k) is None))
        if self.axis is None:
            object.__setattr__(self, "axis", (0.0, -1.0) if d == 2 else (0.0, 0.0, -1.0))
        if self.gravity is None:
            object.__setattr__(self, "gravity", (0.0, -9.81) if d == 2 else (0.0, 0.0, -9.81))
        for name, planar, solid in (("packing_fraction", 0.74, 0.55),
                                    ("bead_radius", 2e-3, 3e-3),
                                    ("sleeve_thickness", 8e-3, 12e-3),
                                    ("mass_scaling", 1.0, 25.0 if self.sleeve else 1.0)):
            if getattr(self, name) is None:
                object.__setattr__(self, name, planar if d == 2 else solid)
        check_real(c + "length", self.length, 0.0, None, lo_open=True)
        check_int(c + "n_core", self.n_core, 3, 100000)
        check_real(c + "core_radius", self.core_radius, 0.0, None, lo_open=True)
        check_real(c + "core_youngs_modulus", self.core_youngs_modulus, 0.0, None, lo_open=True)
        check_real(c + "core_density", self.core_density, 0.0, None, lo_open=True)
        check_real(c + "core_damping_ratio", self.core_damping_ratio, 0.0, None)
        ax = np.asarray(self.axis, dtype=float)
        if ax.shape != (d,) or not np.isfinite(ax).all() or np.linalg.norm(ax) == 0:
            raise ValueError(f"{c}axis={self.axis!r} must be a non-zero {d}-vector (dim={d})")
        object.__setattr__(self, "axis", tuple(float(a) for a in ax / np.linalg.norm(ax)))
        check_choice(c + "bead_layout", self.bead_layout, ("packed", "annulus"))
        check_real(c + "bead_radius", self.bead_radius, 0.0, None, lo_open=True)
        check_real(c + "bead_radius_spread", self.bead_radius_spread, 0.0, 0.5)
        check_real(c + "bead_density", self.bead_density, 0.0, None, lo_open=True)
        check_real(c + "sleeve_thickness", self.sleeve_thickness, 0.0, None, lo_open=True)
        check_real(c + "packing_fraction", self.packing_fraction, 0.0, 0.84 if d == 2 else 0.64,
                   lo_open=True)
        check_int(c + "beads_per_node", self.beads_per_node, 0, 1000)
        check_real(c + "membrane_youngs_modulus", self.membrane_youngs_modulus, 0.0, None,
                   lo_open=True)
        check_real(c + "membrane_thickness", self.membrane_thickness, 0.0, None, lo_open=True)
        if self.membrane_node_radius is not None:
            check_real(c + "membrane_node_radius", self.membrane_node_radius, 0.0,
                       self.bead_radius, lo_open=True)
        check_real(c + "membrane_node_mass_ratio", self.membrane_node_mass_ratio, 0.0, None,
                   lo_open=True)
        if self.contact_stiffness is not None:
            check_real(c + "contact_stiffness", self.contact_stiffness, 0.0, None, lo_open=True)
        check_real(c + "restitution", self.restitution, 0.0, 1.0, lo_open=True)
        check_real(c + "friction", self.friction, 0.0, None)
        check_choice(c + "jamming_model", self.jamming_model, ("pressure", "stiffness"))
        check_real(c + "p_max", self.p_max, 0.0, None)
        check_real(c + "stiffness_gain", self.stiffness_gain, 0.0, None)
        if self.depth is not None:
            check_real(c + "depth", self.depth, 0.0, None, lo_open=True)
        g = np.asarray(self.gravity, dtype=float)
        if g.shape != (d,) or not np.isfinite(g).all():
            raise ValueError(f"{c}gravity={self.gravity!r} must be a finite {d}-vector (dim={d})")
        object.__setattr__(self, "gravity", tuple(float(a) for a in g))
        if self.tendon_offset is not None:
            check_real(c + "tendon_offset", self.tendon_offset)
        check_real(c + "core_poisson_ratio", self.core_poisson_ratio, -1.0, 0.5,
                   lo_open=True)
        check_real(c + "bend_direction", self.bend_direction)
        check_real(c + "membrane_prestrain", self.membrane_prestrain, 0.0, 0.5)
        if self.membrane_prestrain > 0.0 and d == 2 and not self.membrane_hoop:
            raise ValueError(f"{c}membrane_prestrain={self.membrane_prestrain!r} needs "
                             "membrane_hoop=True in 2D (the hoop springs carry it)")
        if self.membrane_node_spacing is not None:
            check_real(c + "membrane_node_spacing", self.membrane_node_spacing,
                       2.0 * self.membrane_node_radius_m, None)
        object.__setattr__(self, "tendon_angles", check_tendon_angles(
            c + "tendon_angles", self.tendon_angles, d))
        if d == 3 and self.sleeve and self.bead_layout == "annulus":
            raise ValueError(f"{c}bead_layout='annulus' is the proposal's planar rule; "
                             "dim=3 needs bead_layout='packed'")
        if self.dt is not None:
            check_real(c + "dt", self.dt, 0.0, None, lo_open=True)
        if self.dt_safety is None:
            object.__setattr__(self, "dt_safety", 0.35 if self.sleeve else 0.9)
        check_real(c + "dt_safety", self.dt_safety, 0.0, 1.0, lo_open=True)
        check_real(c + "mass_scaling", self.mass_scaling, 1.0, None)
        check_real(c + "relax_time", self.relax_time, 0.0, None)
        check_real(c + "damping_rate", self.damping_rate, 0.0, None)
        if self.jamming_model == "pressure" and self.sleeve and not self.membrane:
            raise ValueError(f"{c}jamming_model='pressure' needs membrane=True (got False)")
        if self.sleeve and self.bead_layout == "packed":
            if self.sleeve_thickness < 2.0 * self.bead_radius * (1 + self.bead_radius_spread):
                raise ValueError(
                    f"{c}sleeve_thickness={self.sleeve_thickness!r} must be at least one bead "
                    f"diameter ({2 * self.bead_radius * (1 + self.bead_radius_spread):.4g} m) "
                    "for bead_layout='packed'")
        self._check_geometry()

    def _check_geometry(self) -> None:
        """Plausibility of the geometry: a segment no wider than it is long, a sleeve of at
        most ``MAX_BEAD_LAYERS`` bead diameters and ``MAX_BEADS`` beads."""
        c = "SegmentConfig."
        outer = self.outer_radius
        if 2.0 * outer > self.length:
            rest = outer - self.sleeve_thickness  # core, membrane and its nodes
            packed = self.sleeve and (self.bead_layout == "packed" or self.membrane)
            if packed and rest < 0.5 * self.length:
                raise ValueError(
                    f"{c}sleeve_thickness={self.sleeve_thickness!r} is outside the valid range "
                    f"(0, {0.5 * self.length - rest:.4g}] m for core_radius="
                    f"{self.core_radius!r}: the outer diameter (2 x {outer:.4g} m, core_radius "
                    f"+ sleeve_thickness + membrane) must not exceed length={self.length!r}")
            raise ValueError(
                f"{c}core_radius={self.core_radius!r}: the outer diameter (2 x {outer:.4g} m"
                f"{', with the sleeve' if self.sleeve else ''}) must not exceed "
                f"length={self.length!r}; valid range of core_radius: (0, "
                f"{max(0.5 * self.length - (outer - self.core_radius), 0.0):.4g}] m")
        if not (self.sleeve and self.bead_layout == "packed"):
            return
        rb, t = self.bead_radius, self.sleeve_thickness
        if t > 2.0 * MAX_BEAD_LAYERS * rb:
            raise ValueError(
                f"{c}sleeve_thickness={t!r} is outside the valid range [{2 * rb:.4g}, "
                f"{2 * MAX_BEAD_LAYERS * rb:.4g}] m: at most {MAX_BEAD_LAYERS} bead diameters "
                f"(bead_radius={rb!r})")
        beads = self.estimated_beads
        if beads > MAX_BEADS:
            rb_min = rb * (beads / MAX_BEADS) ** (1.0 / self.dim)
            raise ValueError(
                f"{c}bead_radius={rb!r} is outside the valid range [{rb_min:.4g}, inf) m for "
                f"sleeve_thickness={t!r} and length={self.length!r}: the sleeve would hold "
                f"about {beads:.0f} beads, more than {MAX_BEADS}")

    # ----------------------------------------------------------------- derived quantities
    @property
    def estimated_beads(self) -> float:
        """Beads a packed sleeve of this geometry holds at ``packing_fraction`` (estimate:
        sleeve area (2D, both strips) or volume (3D) over the mean bead's)."""
        rm = self.membrane_node_radius_m
        span = max(self.length - 2.0 * rm, 0.0)
        t, rb, rc = self.sleeve_thickness, self.bead_radius, self.core_radius
        if self.dim == 2:
            return 2.0 * span * t * self.packing_fraction / (math.pi * rb**2)
        shell = math.pi * ((rc + t) ** 2 - rc**2) * span
        return shell * self.packing_fraction / (4.0 / 3.0 * math.pi * rb**3)

    @property
    def dx(self) -> float:
        """Rest spacing of core nodes, m."""
        return self.length / (self.n_core - 1)

    @property
    def area(self) -> float:
        """Core cross-section A, m^2."""
        return math.pi * self.core_radius**2

    @property
    def second_moment(self) -> float:
        """Core second moment of area I = pi r^4 / 4, m^4."""
        return 0.25 * math.pi * self.core_radius**4

    @property
    def EI(self) -> float:
        """Core bending stiffness, N m^2."""
        return self.core_youngs_modulus * self.second_moment

    @property
    def EA(self) -> float:
        """Core axial stiffness, N."""
        return self.core_youngs_modulus * self.area

    @property
    def k_bond(self) -> float:
        """Axial bond stiffness E A / dx, N/m."""
        return self.EA / self.dx

    @property
    def node_mass(self) -> float:
        """Mass of an interior core node rho A dx, kg."""
        return self.core_density * self.area * self.dx

    @property
    def c_bond(self) -> float:
        """Axial bond dashpot, N s/m."""
        return 2.0 * self.core_damping_ratio * math.sqrt(self.k_bond * 0.5 * self.node_mass)

    @property
    def membrane_node_radius_m(self) -> float:
        """Membrane particle radius, m."""
        if self.membrane_node_radius is None:
            return (0.8 if self.dim == 2 else 1.0) * self.bead_radius
        return float(self.membrane_node_radius)

    @property
    def prestress_pressure(self) -> float:
        """Laplace pressure of the prestrained membrane on the sleeve,
        ``E t membrane_prestrain / R``, Pa (0 by default)."""
        return self.membrane_youngs_modulus * self.membrane_thickness \
            * self.membrane_prestrain / self.membrane_radius_m

    @property
    def membrane_radius_m(self) -> float:
        """Lateral distance of the membrane centreline from the axis, m."""
        return self.core_radius + self.sleeve_thickness + self.membrane_node_radius_m

    @property
    def outer_radius(self) -> float:
        """Outer half-width of the segment, m."""
        if not self.sleeve:
            return self.core_radius
        if self.bead_layout == "annulus" and not self.membrane:
            return self.core_radius + 3 * self.bead_radius
        return self.membrane_radius_m + self.membrane_node_radius_m

    @property
    def depth_m(self) -> float:
        """Out-of-plane depth of the planar slice, m."""
        return 2.0 * self.outer_radius if self.depth is None else float(self.depth)

    @property
    def row_factor(self) -> float:
        """Spheres per 2D bead row, ``depth / (2 r_bead)`` (1 for the annulus layout, whose
        beads are single spheres as in the proposal, and in 3D)."""
        if self.bead_layout == "annulus" or self.dim == 3:
            return 1.0
        return self.depth_m / (2.0 * self.bead_radius)

    @property
    def sphere_contact_stiffness(self) -> float:
        """Normal stiffness of one sphere-sphere contact at zero vacuum, N/m."""
        if self.contact_stiffness is not None:
            return float(self.contact_stiffness)
        if not self.sleeve:  # a bare core has nothing to touch: keep contacts soft
            return 0.25 * self.k_bond / self.row_factor
        # mean contact force of a 2D row packing under p_max is about p (2 r) depth / 2,
        # per sphere p (2 r)^2 / 2; force chains carry up to ~4x the mean. This stiffness
        # keeps the largest bead overlap under p_max at <= 1 % of r (measured: mean 0.27 %,
        # max 0.7-1.0 % in tests/jamgym/test_membrane.py)
        r = self.bead_radius
        p = max(self.p_max, 1e3)
        if self.dim == 3:
            # 3D: the mean contact force of a packing at volume fraction phi with z contacts
            # per bead under p is 4 pi r^2 p / (phi z) (contact virial), about 4.2 r^2 p at
            # phi = 0.6, z = 5; same margin for force chains as in 2D (measured overlaps in
            # tests/jamgym/test_segment3d.py)
            return 4.2 * r**2 * p / (0.00119 * r)
        return p * (2 * r) ** 2 / 2 / (0.00119 * r)

    @property
    def contact_model(self) -> ContactModel:
        """Contact law of all contacts at zero vacuum (2D row stiffness)."""
        return ContactModel(stiffness=self.sphere_contact_stiffness * self.row_factor,
                            restitution=self.restitution, friction=self.friction)

    def contact_model_at(self, vacuum: float) -> ContactModel:
        """Contact law at vacuum level ``vacuum`` (stiffness model scales k)."""
        cm = self.contact_model
        if self.jamming_model == "stiffness":
            return cm.with_(stiffness=cm.stiffness * (1.0 + self.stiffness_gain * vacuum))
        return cm

    def with_(self, **changes) -> SegmentConfig:
        """A validated copy with some fields changed. Changing ``dim`` or ``sleeve`` also
        re-derives the fields that took their default from it (axis, gravity, bead size,
        ...; ``dt_safety`` and ``mass_scaling`` from ``sleeve``): ``with_(sleeve=False)``
        gets the bare core's step safety and inertia, as ``SegmentConfig(sleeve=False)``."""
        defaulted = getattr(self, "_defaulted", ())
        reset = {k for key, fields in _DERIVED_FROM.items()
                 if key in changes and changes[key] != getattr(self, key)
                 for k in fields if k in defaulted}
        changes = {**{k: None for k in reset}, **changes}
        new = replace(self, **changes)
        # fields still at a default keep re-deriving in later copies
        kept = set(defaulted) - set(changes)
        object.__setattr__(new, "_defaulted",
                           tuple(k for k in _DERIVED if k in kept or k in new._defaulted))
        return new

    def __repr__(self) -> str:
        """The dataclass repr, less the fields added after cache keys and shipped data were
        made while they are at their default (the shipped env states are keyed by the
        SHA-256 of a repr that contains this config)."""
        parts = [f"{f.name}={getattr(self, f.name)!r}" for f in fields(self) if f.repr
                 and not (f.name in _ADDED_FIELDS
                          and getattr(self, f.name) == _ADDED_FIELDS[f.name])]
        return f"{type(self).__qualname__}({', '.join(parts)})"

    def to_dict(self) -> dict:
        """Plain dict of the fields (for logs and caches). A planar config leaves out
        ``dim`` and the fields only 3D reads (so planar cache keys predate 3D)."""
        d = asdict(self)
        if self.dim == 2:
            for k in _ONLY_3D:
                d.pop(k)
        for k, default in _ADDED_FIELDS.items():  # keys made before these fields existed
            if d[k] == default:
                d.pop(k)
        return d

    # ----------------------------------------------------------------- 3D quantities
    @property
    def polar_moment(self) -> float:
        """Core polar moment J = pi r^4 / 2, m^4."""
        return 0.5 * math.pi * self.core_radius**4

    @property
    def GJ(self) -> float:
        """Core torsional stiffness ``G J`` with ``G = E / (2 (1 + nu))``, N m^2."""
        return self.core_youngs_modulus / (2.0 * (1.0 + self.core_poisson_ratio)) \
            * self.polar_moment

    @property
    def membrane_spacing_m(self) -> float:
        """Distance between neighbouring membrane nodes of the 3D tube, m (default
        ``2.4 r_m``: a mesh hole leaves a gap of radius ``(2.4/sqrt(3) - 1) r_m = 0.39 r_m``,
        so a bead must overlap the nodes by half its radius to pass)."""
        return 2.4 * self.membrane_node_radius_m if self.membrane_node_spacing is None \
            else float(self.membrane_node_spacing)

    @property
    def frame(self) -> np.ndarray:
        """Rest frame, rows (axis, n1, n2) in 3D (n1, n2 transverse, ``n2 = axis x n1``;
        ``n1`` is the world axis least aligned with the segment's, projected); in 2D rows
        (axis, left normal)."""
        return rest_frame(self.axis)

    @classmethod
    def proposal(cls) -> SegmentConfig:
        """The proposal's segment exactly (MAE 263F midterm; ``seed/proposal.txt``).

        L = 15 cm, 21 core particles (dx = 7.5 mm), r_core = 5 mm, E = 50 kPa, axial
        Kelvin-Voigt bonds k = E A / dx and no bending stiffness, 6 x 21 beads of radius
        4 mm placed at random in the annulus rule, normal contacts only (no friction),
        ``k_c(v) = k_base (1 + gamma v)``, gravity, clamped base node, horizontal axis,
        semi-implicit Euler, dt = 1e-4 s (the run length T = 0.4 s and F_tip = 0.2 N are
        the figures' settings). The proposal leaves open:

        - ``k_base = 1e3 N/m`` and ``gamma = 9`` (so k_c(1) = 1e4 N/m): dt = 1e-4 s is
          then 0.49 of the symplectic-Euler bound of the stiffest spring (``dt_safety``
          0.5), and the overlap under a bead's weight stays far below its radius;
        - ``c_bond`` from a 10 % damping ratio of the bond (``2 zeta sqrt(k m/2)``,
          0.08 N s/m); ``c_c`` from a restitution of 0.5;
        - densities: silicone core 1070 kg/m^3, glass beads 2500 kg/m^3, beads as
          spheres moving in the plane (the proposal's 2D particles).
        """
        return cls(
            length=0.15, n_core=21, core_radius=5e-3, core_youngs_modulus=50e3,
            core_density=1070.0, core_damping_ratio=0.1, core_bending=False, axis=(1.0, 0.0),
            sleeve=True, bead_layout="annulus", bead_radius=4e-3, bead_radius_spread=0.0,
            bead_density=2500.0, beads_per_node=6, membrane=False, contact_stiffness=1e3,
            restitution=0.5, friction=0.0, jamming_model="stiffness", stiffness_gain=9.0,
            gravity=(0.0, -9.81), dt=1e-4, dt_safety=0.5, relax_time=0.05,
        )


_ONLY_3D = ("dim", "core_poisson_ratio", "membrane_node_spacing", "tendon_angles",
            "bend_direction")
#: fields added after cache keys and shipped data were made: left out at their default
_ADDED_FIELDS = {"membrane_prestrain": 0.0}


@dataclass
class _Parts:
    core: np.ndarray
    beads: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    membrane: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    base_cap: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    tip_cap: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    loop: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


class Segment:
    """A planar jamming segment (see the module docstring and :class:`SegmentConfig`).

    Args:
        config: the segment parameters (default: the physical default).
        seed: seed of the bead packing.
        relax: settle the sleeve before t = 0 (``config.relax_time``).
    """

    MAX_SPEED = 50.0  # m/s: nothing in a soft segment moves this fast unless it diverged
    _base_released = False  # until release_base (a class default: older pickles lack it)

    def __init__(self, config: SegmentConfig | None = None, seed: int = 0,
                 relax: bool = True) -> None:
        self.config = cfg = SegmentConfig() if config is None else config
        if not isinstance(cfg, SegmentConfig):
            raise TypeError(f"config must be a SegmentConfig, got {type(cfg).__name__}")
        self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)
        self._dim = d = cfg.dim
        self._frame = cfg.frame
        self._a = self._frame[0]
        if d == 2:
            self._nrm = self._frame[1]  # left normal
        else:  # the bending direction: bend_direction from n1 toward n2
            phi = cfg.bend_direction
            self._nrm = math.cos(phi) * self._frame[1] + math.sin(phi) * self._frame[2]
        self._vacuum = 0.0
        self._tip_force = np.zeros(d)
        self._payload = 0.0
        self._tendon_tension = 0.0
        self._tensions = np.zeros(len(cfg.tendon_angles))
        # 3D: a Verlet skin of 0.3 bead radii (World's default, half the largest radius,
        # is the core's 2.5 mm: 20-25 % slower in the jammed sleeve, measured)
        skin = 0.3 * cfg.bead_radius if d == 3 and cfg.sleeve else None
        self.world = World(dim=d, dt=1.0, gravity=(0.0,) * d,
                           contact=cfg.contact_model_at(0.0), integrator="euler",
                           dt_safety=1.0, max_speed=self.MAX_SPEED, skin=skin)
        self._light = np.zeros(0, dtype=np.int64)
        self._light_true_mass = 0.0
        self._rod: int | None = None
        self._tube = None
        self.parts = self._build()
        self._inertia_mass = self.world.masses * cfg.mass_scaling
        self._true_mass = self.world.masses.copy()
        self._true_mass[self._light] = self._light_true_mass
        self.world.set_mass(np.arange(self.world.n), self._inertia_mass)
        self.world.damping_rate = cfg.damping_rate
        self._tendons = [self.world.add_tendon(int(self.parts.core[-1]), a)
                         for a in self.tendon_anchors]
        self._dt = cfg.dt if cfg.dt is not None else cfg.dt_safety * self.stable_dt_bound()
        bound = self.stable_dt_bound()
        if cfg.damping_rate > 0 and self._dt > cfg.dt_safety * 2.0 / cfg.damping_rate:
            raise ValueError(
                f"SegmentConfig.damping_rate={cfg.damping_rate:g} 1/s with dt={self._dt:g} s "
                f"exceeds the stable bound of the damping: dt must be <= dt_safety "
                f"({cfg.dt_safety:g}) x 2 / damping_rate = "
                f"{cfg.dt_safety * 2.0 / cfg.damping_rate:.4g} s (damping_rate * dt <= "
                f"{2.0 * cfg.dt_safety:.3g})")
        if self._dt > cfg.dt_safety * bound:
            raise ValueError(
                f"SegmentConfig.dt={self._dt:g} s exceeds the stable bound: it must be <= "
                f"dt_safety ({cfg.dt_safety:g}) x {bound:.4g} s = {cfg.dt_safety * bound:.4g} s "
                "(stiffest of bonds, bending and contacts at full vacuum)")
        self.world.dt = self._dt
        self._apply_loads()
        if relax and cfg.sleeve and cfg.relax_time > 0:
            self._relax()
        self.world._time = 0.0
        self.world._steps = 0

    # ------------------------------------------------------------------ building
    def _local(self, s, y, z=None) -> np.ndarray:
        """World points from rest-frame coordinates: ``s`` along the axis, ``y`` along the
        left normal (2D) or n1 (3D), ``z`` along n2 (3D)."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        y = np.atleast_1d(np.asarray(y, dtype=float))
        out = s[:, None] * self._a[None, :] + y[:, None] * self._frame[1][None, :]
        if z is not None:
            out = out + np.atleast_1d(np.asarray(z, dtype=float))[:, None] \
                * self._frame[2][None, :]
        return out

    def _build(self) -> _Parts:
        cfg = self.config
        if cfg.dim == 3:
            return self._build_3d()
        w = self.world
        n = cfg.n_core
        core = self._core_nodes()
        if cfg.core_bending:
            trip = [[-1, core[0], core[1]]] + [[core[i - 1], core[i], core[i + 1]]
                                               for i in range(1, n - 1)]
            w.add_bending(trip, cfg.EI, clamp_direction=self._a)
        parts = _Parts(core=core)
        if not cfg.sleeve:
            return parts
        if cfg.bead_layout == "annulus":
            parts.beads = self._annulus_beads()
        else:
            self._membrane(parts)
            parts.beads = self._packed_beads()
        return parts

    def _core_nodes(self) -> np.ndarray:
        """Core nodes along the axis (2D or 3D): masses ``rho A dx`` (half at the ends), the
        base node fixed, axial Kelvin-Voigt bonds; no contact between nodes closer than a
        diameter (the core is one continuous rod)."""
        cfg = self.config
        w = self.world
        n = cfg.n_core
        dx = cfg.dx
        zero = np.zeros(n)
        core = w.add_particles(self._local(np.arange(n) * dx, zero,
                                           zero if self._dim == 3 else None),
                               cfg.core_radius, density=1000.0)
        m = np.full(n, cfg.node_mass)
        m[0] *= 0.5
        m[-1] *= 0.5
        w.set_mass(core, m)
        w.set_fixed(core[:1])
        w.add_bonds(np.stack([core[:-1], core[1:]], axis=1), cfg.k_bond, cfg.c_bond)
        reach = int(math.ceil(2.0 * cfg.core_radius / dx)) + 1
        near = [(int(core[i]), int(core[j])) for i in range(n)
                for j in range(i + 2, min(n, i + reach + 1))]
        if near:
            w.exclude_pairs(near)
        return core

    def _core_3d(self) -> np.ndarray:
        """Core nodes on the axis: axial bonds and a clamped discrete elastic rod (bending
        EI, twist GJ, edge twist inertia ``rho J dx`` times ``mass_scaling``)."""
        cfg = self.config
        core = self._core_nodes()
        if cfg.core_bending:
            inertia = cfg.core_density * cfg.polar_moment * cfg.dx * cfg.mass_scaling
            self._rod = self.world.add_rod(core, cfg.EI, cfg.GJ, twist_inertia=inertia,
                                  clamp_direction=self._a, clamp_director=self._frame[1])
        return core

    def _build_3d(self) -> _Parts:
        parts = _Parts(core=self._core_3d())
        cfg = self.config
        if cfg.sleeve:
            self._membrane_3d(parts)
            parts.beads = self._packed_beads_3d()
        return parts

    def _membrane_3d(self, parts: _Parts) -> None:
        """Triangulated membrane tube of bonded particles from the fixed base cap to the
        tip cap (rings of particles rigidly bonded to the last two core nodes); the tube
        and two fans to the end core nodes are the closed pressure surface."""
        from .tube import cap_rings, fan, tube_mesh

        cfg = self.config
        w = self.world
        rm = cfg.membrane_node_radius_m
        R = cfg.membrane_radius_m
        L = cfg.length
        core = parts.core
        a = cfg.membrane_spacing_m
        n_around = max(6, int(math.ceil(2.0 * math.pi * R / a)))
        n_rings = max(2, int(round(L / (a * math.sqrt(3.0) / 2.0))))
        mesh = tube_mesh(R, L, n_around, n_rings)
        m_node = self._membrane_node_mass
        tube = w.add_particles(self._local(*mesh.points.T), rm, density=1000.0)
        w.set_mass(tube, m_node)
        # in-plane stretching of a triangular spring net: 2D Young's modulus 2 k / sqrt(3),
        # so k = sqrt(3)/2 E t for the latex sheet (its Poisson ratio is the net's 1/3)
        k_mem = math.sqrt(3.0) / 2.0 * cfg.membrane_youngs_modulus * cfg.membrane_thickness
        c_mem = 2.0 * 0.3 * math.sqrt(k_mem * 0.5 * m_node)
        w.add_bonds(tube[mesh.edges], k_mem, c_mem,
                    rest_length=self._prestrained_lengths(mesh, tube, int(core[0]), k_mem))
        base_ring = tube[mesh.ring(0)]
        tip_ring = tube[mesh.ring(-1)]
        # end caps: rings of particles from the core surface out to the tube
        yz = cap_rings(cfg.core_radius + rm, R, 1.9 * rm)
        base = w.add_particles(self._local(np.zeros(len(yz)), yz[:, 0], yz[:, 1]), rm,
                               density=1000.0)
        tip = w.add_particles(self._local(np.full(len(yz), L), yz[:, 0], yz[:, 1]), rm,
                              density=1000.0)
        w.set_mass(np.concatenate([base, tip]), m_node)
        w.set_fixed(np.concatenate([base, base_ring]))
        # the tip cap is a rigid plate: its bonds give ~0.1 r_bead under p_max pi R^2
        cap = np.concatenate([tip, tip_ring])
        k_cap, c_cap = self._cap_bond(len(cap), m_node)
        w.add_bonds(self._cap_pairs(cap, core[-1], core[-2]), k_cap, c_cap)
        # closed pressure surface: the tube, and fans from the end core nodes
        x = w.positions
        tris = [tube[mesh.triangles],
                fan(int(core[0]), base_ring, x, -self._a),
                fan(int(core[-1]), tip_ring, x, self._a)]
        w.add_pressure_surface(np.concatenate(tris))
        parts.membrane = tube
        parts.base_cap = base
        parts.tip_cap = tip
        parts.loop = tube
        self._tube = mesh
        # true (latex) masses for the weight: tube nodes carry their share of the tube
        # area, cap nodes the cap's
        area_node = 2.0 * math.pi * R * L / len(tube)
        self._light = np.concatenate([tube, base, tip])
        self._light_true_mass = 930.0 * cfg.membrane_thickness * area_node

    def _prestrained_lengths(self, mesh, tube: np.ndarray, base: int,
                             k: float) -> np.ndarray:
        """Rest lengths of the 3D tube's springs, m: the built lengths with the
        eigenstrain that gives a pure hoop tension ``E t membrane_prestrain`` (N/m) on the
        built tube. The net's membrane stiffness ``sum_e k l^2 n n n n / A`` (A = 2 pi R L)
        is that of its actual triangles (not quite equilateral, so not quite the latex's);
        the eigenstrain solves it for hoop tension T, no axial tension and no shear, and
        each edge's rest length takes its share ``n . eps* . n`` (``mesh.edges`` of the
        particles ``tube``, springs ``k``, N/m; ``base``: the particle on the axis at
        s = 0). The end rings' edges border one triangle, so they count half."""
        pairs = tube[mesh.edges]
        x = self.world.positions
        e = x[pairs[:, 1]] - x[pairs[:, 0]]
        length = np.linalg.norm(e, axis=1)
        cfg = self.config
        if cfg.membrane_prestrain == 0.0:
            return length
        a = self._a
        mid = 0.5 * (x[pairs[:, 0]] + x[pairs[:, 1]]) - x[base]
        radial = mid - np.outer(mid @ a, a)
        radial /= np.linalg.norm(radial, axis=1, keepdims=True)
        c = np.einsum("ij,ij->i", e, np.cross(a, radial)) / length  # hoop cosine
        s = (e @ a) / length  # axial cosine
        ring = np.arange(len(mesh.points)) // mesh.n_around
        r0, r1 = ring[mesh.edges[:, 0]], ring[mesh.edges[:, 1]]
        share = np.where((r0 == r1) & ((r0 == 0) | (r0 == mesh.n_rings)), 0.5, 1.0)
        area = 2.0 * math.pi * cfg.membrane_radius_m * cfg.length
        stress = np.stack([c * c, s * s, c * s], axis=1)  # n n, components hh, aa, ha
        strain = np.stack([c * c, s * s, 2.0 * c * s], axis=1)  # n . eps . n
        m = (share * k * length**2)[:, None, None] * stress[:, :, None] * strain[:, None, :]
        tension = cfg.membrane_youngs_modulus * cfg.membrane_thickness * cfg.membrane_prestrain
        eig = np.linalg.solve(m.sum(axis=0) / area, np.array([tension, 0.0, 0.0]))
        return length * (1.0 - strain @ eig)  # tension k l (n . eps* . n), exactly

    @property
    def _membrane_node_mass(self) -> float:
        """Inertial mass of a membrane or cap node before mass scaling, kg:
        ``membrane_node_mass_ratio`` times a mean bead's (row's) mass."""
        cfg = self.config
        return cfg.membrane_node_mass_ratio * float(
            self._bead_mass(np.array([cfg.bead_radius]))[0])

    def _cap_bond(self, n_cap: int, m_node: float) -> tuple[float, float]:
        """Stiffness (N/m) and damping (N s/m) of the bonds that make an end cap of
        ``n_cap`` particles a rigid plate: together they give about 0.1 r_bead under the
        full vacuum's load on the cap (``p_max pi R^2``; planar ``p_max 2 R depth``)."""
        cfg = self.config
        R = cfg.membrane_radius_m
        if cfg.dim == 3:
            k_cap = max(cfg.k_bond, cfg.p_max * math.pi * R**2 / (0.1 * cfg.bead_radius)
                        / n_cap)
        else:
            k_cap = max(cfg.k_bond,
                        cfg.p_max * 2 * R * cfg.depth_m / (0.1 * cfg.bead_radius) / n_cap)
        return k_cap, 2.0 * 0.1 * math.sqrt(k_cap * m_node)

    def _cap_pairs(self, cap: np.ndarray, end: int, next_: int) -> list[tuple[int, int]]:
        """Bonds of a rigid end cap: each cap particle to the core's end node and its
        neighbour, and each to its neighbours on the cap (planar: the next along the
        column; 3D: those within 1.6 spacings)."""
        pairs = [(int(end), int(t)) for t in cap] + [(int(next_), int(t)) for t in cap]
        if self._dim == 2:
            return pairs + [(int(cap[q]), int(cap[q + 1])) for q in range(len(cap) - 1)]
        cfg = self.config
        xc = self.world.positions[cap]
        dist = np.linalg.norm(xc[:, None, :] - xc[None, :, :], axis=2)
        reach = 1.6 * max(1.9 * cfg.membrane_node_radius_m, cfg.membrane_spacing_m)
        ii, jj = np.nonzero(np.triu(dist < reach, 1))
        return pairs + [(int(cap[i]), int(cap[j])) for i, j in zip(ii, jj, strict=True)]

    def _packed_beads_3d(self) -> np.ndarray:
        """Spheres packed without overlaps in the annular sleeve between the core surface
        and the membrane particles, from cap to cap, at ``packing_fraction`` (volume)."""
        from .packing import CylindricalShell, PackingError, random_packing

        cfg = self.config
        rb = cfg.bead_radius
        spread = cfg.bead_radius_spread
        rm = cfg.membrane_node_radius_m
        shell = CylindricalShell(length=cfg.length - 2.0 * rm, inner_radius=cfg.core_radius,
                                 outer_radius=cfg.membrane_radius_m - rm, x0=rm)

        def radii(rng: np.random.Generator, k: int) -> np.ndarray:
            return rb * (1.0 + spread * (rng.random(k) - 0.5))

        try:
            res = random_packing(shell, fraction=cfg.packing_fraction, radii=radii,
                                 seed=self.seed)
        except PackingError as err:
            raise ValueError(
                f"SegmentConfig.packing_fraction={cfg.packing_fraction!r}: the beads do not "
                f"fit without overlaps in the {cfg.sleeve_thickness:.4g} m thick 3D sleeve "
                f"({err}); valid range: below the sleeve's jamming fraction (about 0.55-0.58 "
                "for two bead layers)") from None
        ids = self.world.add_particles(self._local(*res.positions.T), res.radii,
                                       density=1000.0)
        self.world.set_mass(ids, self._bead_mass(np.asarray(res.radii)))
        return ids

    def _bead_mass(self, r: np.ndarray) -> np.ndarray:
        cfg = self.config
        sphere = cfg.bead_density * 4.0 / 3.0 * math.pi * r**3
        return sphere * cfg.row_factor

    def _annulus_beads(self) -> np.ndarray:
        cfg = self.config
        rb = cfg.bead_radius
        r_in = cfg.core_radius + 1.5 * rb
        r_out = cfg.core_radius + 3.0 * rb
        pts = []
        for i in range(cfg.n_core):
            for _ in range(cfg.beads_per_node):
                rad = math.sqrt(self._rng.uniform(r_in**2, r_out**2))
                ang = self._rng.uniform(0, 2 * math.pi)
                pts.append((i * cfg.dx + rad * math.cos(ang), rad * math.sin(ang)))
        pts = np.array(pts)
        ids = self.world.add_particles(self._local(pts[:, 0], pts[:, 1]), rb, density=1000.0)
        self.world.set_mass(ids, self._bead_mass(np.full(len(ids), rb)))
        return ids

    def _membrane(self, parts: _Parts) -> None:
        """Base cap (fixed), tip cap (bonded to the last core nodes), two membrane lines."""
        cfg = self.config
        w = self.world
        rm = cfg.membrane_node_radius_m
        R = cfg.membrane_radius_m
        L = cfg.length
        core = parts.core
        m_node = self._membrane_node_mass
        # caps: columns of particles across the sleeve at s = 0 and s = L (core excluded)
        ys = np.arange(cfg.core_radius + rm, R + 1e-12, 2 * rm * 0.95)
        ys = np.concatenate([ys[ys < R - 0.5 * rm], [R]])
        cap_y = np.concatenate([-ys[::-1], ys])
        base = w.add_particles(self._local(np.zeros(len(cap_y)), cap_y), rm, density=1000.0)
        w.set_mass(base, m_node)
        w.set_fixed(base)
        tip = w.add_particles(self._local(np.full(len(cap_y), L), cap_y), rm, density=1000.0)
        w.set_mass(tip, m_node)
        # the cap is a rigid plate: its bonds deflect ~0.1 r_bead under the full vacuum
        # load on the cap, p_max (2 R) depth
        k_cap, c_cap = self._cap_bond(len(cap_y), m_node)
        w.add_bonds(self._cap_pairs(tip, core[-1], core[-2]), k_cap, c_cap)
        # membrane lines at y = -R (right) and y = +R (left) from the base cap to the tip cap
        spacing = 2 * rm * 0.95
        ns = max(int(math.ceil(L / spacing)), 2)
        s = np.linspace(0.0, L, ns + 1)[1:-1]
        k_mem = cfg.membrane_youngs_modulus * cfg.membrane_thickness * cfg.depth_m / (L / ns)
        c_mem = 2.0 * 0.3 * math.sqrt(k_mem * 0.5 * m_node)
        right = w.add_particles(self._local(s, np.full(len(s), -R)), rm, density=1000.0)
        left = w.add_particles(self._local(s[::-1], np.full(len(s), R)), rm, density=1000.0)
        w.set_mass(np.concatenate([right, left]), m_node)
        chain_r = np.concatenate([[base[0]], right, [tip[0]]])
        chain_l = np.concatenate([[tip[-1]], left, [base[-1]]])
        for ch in (chain_r, chain_l):
            w.add_bonds(np.stack([ch[:-1], ch[1:]], axis=1), k_mem, c_mem)
        if cfg.membrane_hoop:
            k_hoop = cfg.membrane_youngs_modulus * cfg.membrane_thickness * (L / ns) \
                * cfg.depth_m / R**2
            s_core = np.arange(cfg.n_core) * cfg.dx
            s_mem = np.concatenate([s, s[::-1]])
            nearest = core[np.argmin(np.abs(s_core[None, :] - s_mem[:, None]), axis=1)]
            pairs = np.stack([np.concatenate([right, left]), nearest], axis=1)
            x = w.positions
            rest = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1) \
                - cfg.membrane_prestrain * R  # prestrain: pulls with E t eps l depth / R
            w.add_bonds(pairs, k_hoop, 0.0, rest_length=rest, exclude_contact=False,
                        tension_only=True)
        # the closed counter-clockwise loop: right line (base -> tip), up the tip cap,
        # left line (tip -> base), down the base cap (the cap is numbered upward, from
        # the right line's end to the left's)
        loop = np.concatenate([right, tip, left, base[::-1]])
        w.add_pressure_loop(loop, depth=cfg.depth_m)
        parts.membrane = np.concatenate([right, left])
        parts.base_cap = base
        parts.tip_cap = tip
        parts.loop = loop
        # true (latex) node mass for the weight; the inertia uses m_node (mass scaling)
        spacing_true = L / ns
        self._light = np.concatenate([base, tip, right, left])
        self._light_true_mass = 930.0 * cfg.membrane_thickness * cfg.depth_m * spacing_true

    def _packed_beads(self) -> np.ndarray:
        """Beads packed without overlaps in both sleeve strips at the target fraction.

        Each strip (between the core surface and the membrane particles, from cap to cap)
        is filled by :func:`jamgym.packing.random_packing` (random centres relaxed by FIRE
        until no two beads overlap).
        """
        from .packing import Box, PackingError, random_packing

        cfg = self.config
        rb = cfg.bead_radius
        spread = cfg.bead_radius_spread
        y0 = cfg.core_radius
        y1 = cfg.membrane_radius_m - cfg.membrane_node_radius_m
        s0, s1 = cfg.membrane_node_radius_m, cfg.length - cfg.membrane_node_radius_m

        def radii(rng: np.random.Generator, k: int) -> np.ndarray:
            return rb * (1.0 + spread * (rng.random(k) - 0.5))

        pts, rad = [], []
        for q, side in enumerate((-1.0, 1.0)):
            # the strip's draw 0 is seed 2 seed + q; a draw the relaxation cannot free of
            # overlaps (the default fraction sits close to the strip's jamming point: one
            # packing seed in six, seed 4) is redrawn, at most PACKING_DRAWS times in all
            for attempt in range(PACKING_DRAWS):
                try:
                    res = random_packing(Box((s0, y0), (s1, y1)),
                                         fraction=cfg.packing_fraction, radii=radii,
                                         seed=attempt * 2**32 + 2 * self.seed + q)
                    break
                except PackingError as err:
                    if attempt + 1 == PACKING_DRAWS:
                        raise ValueError(
                            f"SegmentConfig.packing_fraction={cfg.packing_fraction!r}: the "
                            f"beads do not fit without overlaps in the {y1 - y0:.4g} m thick "
                            f"sleeve in {PACKING_DRAWS} draws ({err}); valid range: below "
                            "the jamming fraction of the strip (about 0.76 for two bead "
                            "layers)") from None
            pts.append(np.stack([res.positions[:, 0], side * res.positions[:, 1]], axis=1))
            rad.append(res.radii)
        pts = np.concatenate(pts)
        radii_all = np.concatenate(rad)
        ids = self.world.add_particles(self._local(pts[:, 0], pts[:, 1]), radii_all,
                                       density=1000.0)
        self.world.set_mass(ids, self._bead_mass(radii_all))
        return ids

    def _relax(self) -> None:
        """Settle the sleeve: beads move (damped), the core is held, no vacuum, no loads."""
        cfg = self.config
        w = self.world
        core_free = self.parts.core[1:]
        tipcap = self.parts.tip_cap
        held = np.concatenate([core_free, tipcap])
        w.set_fixed(held, True)
        w.set_velocities(held, np.zeros((len(held), self._dim)))
        rate0 = w.damping_rate
        w.damping_rate = max(rate0, 20.0)
        if cfg.bead_layout == "annulus":
            # the annulus rule overlaps beads by up to a diameter: released under light
            # damping, that elastic energy blew the sleeve away (median 30 r_b from the
            # core); at a damping rate of omega = sqrt(k / m) the contacts only push the
            # beads apart
            m = float(self._bead_mass(np.array([cfg.bead_radius]))[0])
            omega = math.sqrt(cfg.contact_model.stiffness / m)
            w.damping_rate = max(w.damping_rate, omega)
        # settle the contacts without loads (the annulus rule overlaps beads: this pushes
        # them apart); gravity and the other loads act from t = 0 on
        w.set_external_force(np.arange(w.n), np.zeros((w.n, self._dim)))
        w.run(cfg.relax_time)
        self._apply_loads()
        w.set_fixed(held, False)
        w.set_mass(held, self._inertia_mass[held])
        w.damping_rate = rate0
        w.set_velocities(np.arange(w.n), np.zeros((w.n, self._dim)))
        w.set_angular_velocities(np.arange(w.n), np.zeros((w.n, 3)) if self._dim == 3
                                 else np.zeros(w.n))

    # ------------------------------------------------------------------ time step
    def stable_dt_bound(self) -> float:
        """Symplectic-Euler stability bound of the stiffest mode, s.

        Bonds: Gershgorin bounds on the mass-normalised stiffness and dashpot matrices give
        ``omega_max`` and ``gamma_max``; the bound is ``2/omega (sqrt(1 + zeta^2) - zeta)``
        with ``zeta = gamma / (2 omega)`` (the damped-oscillator bound). Bending modes use
        ``k ~ 16 EI / dx^3``; contacts the world's bound at full vacuum
        (:attr:`World.critical_dt`); the background damping ``2 / damping_rate``. The
        smallest wins.
        """
        cfg = self.config
        w = self.world
        bounds = []
        if len(w._bidx):
            m = self._inertia_mass if hasattr(self, "_inertia_mass") else w.masses
            inv = np.where(w.fixed, 0.0, 1.0 / m)
            i, j = w._bidx[:, 0], w._bidx[:, 1]
            k, c = w._bpar[:, 0], w._bpar[:, 1]
            cross = np.sqrt(inv[i] * inv[j])
            rows_k = np.zeros(w.n)
            rows_c = np.zeros(w.n)
            for a in (i, j):
                np.add.at(rows_k, a, k * (inv[a] + cross))
                np.add.at(rows_c, a, c * (inv[a] + cross))
            omega = math.sqrt(rows_k.max())
            gamma = rows_c.max()
            zeta = gamma / (2.0 * omega)
            bounds.append(2.0 / omega * (math.sqrt(1.0 + zeta * zeta) - zeta))
        if cfg.core_bending:
            # highest bending mode of the node chain: k ~ 16 EI / dx^3 on a node mass
            # (measured limit of a bare 50-element core: 2 sqrt(m / k) within 1 %)
            kb = 16.0 * cfg.EI / cfg.dx**3
            bounds.append(2 * math.sqrt(cfg.node_mass * cfg.mass_scaling / kb))
            if cfg.dim == 3:  # twist chain: k = GJ / dx on rho J dx (scaled): dx sqrt(rho/G)
                g = cfg.GJ / cfg.polar_moment
                bounds.append(cfg.dx * math.sqrt(cfg.core_density * cfg.mass_scaling / g))
        saved = w.contact
        w.contact = cfg.contact_model_at(1.0)
        bounds.append(w.critical_dt)
        w.contact = saved
        if cfg.damping_rate > 0:  # background damping, explicit: stable for rate dt <= 2
            bounds.append(2.0 / cfg.damping_rate)
        return min(bounds)

    # ------------------------------------------------------------------ loads
    @property
    def tendon_anchor(self) -> np.ndarray:
        """Anchor point of the first tendon on the base side, m (world frame)."""
        return self.tendon_anchors[0]

    @property
    def tendon_anchors(self) -> np.ndarray:
        """Anchor point of every tendon, m (world frame), shape (n_tendons, dim): beside
        the base at ``tendon_offset`` from the axis, along the left normal (2D) or at
        ``tendon_angles`` from n1 toward n2 (3D). Each tendon pulls the tip node."""
        cfg = self.config
        off = cfg.outer_radius if cfg.tendon_offset is None else cfg.tendon_offset
        if self._dim == 2:
            return self._local([0.0], [off])
        ang = np.asarray(cfg.tendon_angles)
        return self._local(np.zeros(len(ang)), off * _dm.cos(ang), off * _dm.sin(ang))

    @property
    def n_tendons(self) -> int:
        """Number of tendons."""
        return len(self._tensions)

    def _apply_loads(self) -> None:
        w = self.world
        w.set_external_force(np.arange(w.n), self.external_forces())
        for q, t in zip(self._tendons, self._tensions, strict=True):
            w.set_tendon_tension(q, float(t))

    @property
    def base_released(self) -> bool:
        """Whether :meth:`release_base` freed the clamped base."""
        return self._base_released

    def release_base(self) -> None:
        """Free the clamped base, for tests on supports
        (:func:`jamgym.bench.three_point_test`): the base node and the rod's base tangent
        (3D: and twist) become free, and the base cap (3D: with the tube's first ring)
        becomes a rigid plate bonded to the first two core nodes, as the tip cap is. The
        segment then has no support of its own: add one before stepping under a load.
        Irreversible."""
        if self.base_released:
            raise RuntimeError("release_base: the base is already released")
        w = self.world
        core = self.parts.core
        w.release_clamps()
        w.set_fixed(core[:1], False)
        cap = self.parts.base_cap
        if len(cap):
            if self._dim == 3:
                cap = np.concatenate([cap, self.parts.membrane[self._tube.ring(0)]])
            w.set_fixed(cap, False)
            k_cap, c_cap = self._cap_bond(len(cap), self._membrane_node_mass)
            w.add_bonds(self._cap_pairs(cap, core[0], core[1]), k_cap, c_cap)
        self._base_released = True

    def set_vacuum(self, level: float) -> None:
        """Vacuum level in [0, 1] (0 vented, 1 full vacuum)."""
        v = check_real("vacuum", level, 0.0, 1.0)
        self._vacuum = v
        cfg = self.config
        if cfg.jamming_model == "pressure":
            self.world.pressure = v * cfg.p_max if cfg.sleeve else 0.0
        else:
            self.world.contact = cfg.contact_model_at(v)

    @property
    def vacuum(self) -> float:
        """Current vacuum level in [0, 1]."""
        return self._vacuum

    def set_tip_force(self, force) -> None:
        """External force on the tip node, N (world frame, ``dim`` components)."""
        f = np.asarray(force, dtype=float)
        if f.shape != (self._dim,) or not np.isfinite(f).all():
            raise ValueError(f"tip force must be {self._dim} finite components, got {force!r}")
        self._tip_force = f.copy()
        self._apply_loads()

    def set_payload(self, mass: float) -> None:
        """Hang a payload of ``mass`` kg at the tip (adds its weight and inertia)."""
        mass = check_real("payload", mass, 0.0, None)
        self._payload = mass
        tip = int(self.parts.core[-1])
        self.world.set_mass([tip], (self._true_mass[tip] + mass) * self.config.mass_scaling)
        self._apply_loads()

    def set_tendon_tension(self, tension: float) -> None:
        """Bend toward :attr:`normal` with tendon tension ``tension``, N (>= 0).

        2D: the tendon pulls the tip toward :attr:`tendon_anchor`. 3D: the tension is
        shared as ``T_k = T max(0, cos(angle_k - bend_direction))``, whose resultant over
        the default four tendons (90 degrees apart) is ``T`` toward the bending direction.
        """
        self._tendon_tension = check_real("tendon tension", tension, 0.0, None)
        if self._dim == 2:
            self._tensions[:] = self._tendon_tension
        else:
            ang = np.asarray(self.config.tendon_angles)
            share = np.maximum(0.0, _dm.cos(ang - self.config.bend_direction))
            self._tensions[:] = self._tendon_tension * np.where(share > 1e-12, share, 0.0)
        self._apply_loads()

    def set_tip_torque(self, torque: float) -> None:
        """*3D*: twisting moment on the core's tip edge about its tangent, N m (the core's
        twist; the membrane and beads follow only through contact friction)."""
        if self._rod is None:
            raise ValueError("set_tip_torque needs a 3D segment with core_bending=True")
        tq = check_real("tip torque", torque)
        n_edges = self.config.n_core - 1
        t = np.zeros(n_edges)
        t[-1] = tq
        self.world.set_rod_torque(self._rod, t)

    def tip_twist(self) -> float:
        """*3D*: rotation of the core's tip material frame about the tip tangent relative
        to the clamp, rad (the sum of the edge twist angles' increments along the rod is
        the total twist for a straight rod)."""
        if self._rod is None:
            raise ValueError("tip_twist needs a 3D segment with core_bending=True")
        t, m1 = self.world.rod_frames(self._rod)
        ref = self._frame[1]
        # angle of the tip director from the clamp director, about the tip tangent
        # (exact for a straight rod; for a bent one the clamp director is first
        # parallel-transported along the centreline)
        from .world import _parallel

        u = ref
        tprev = self._a
        for k in range(len(t)):
            u = _parallel(u, tprev, t[k])
            tprev = t[k]
        u = u - _dm.dot(u, t[-1]) * t[-1]
        u /= _dm.norm(u)
        return float(math.atan2(_dm.dot(np.cross(u, m1[-1]), t[-1]), _dm.dot(u, m1[-1])))

    def set_tendon_tensions(self, tensions) -> None:
        """Tension of every tendon, N (>= 0), shape (n_tendons,)."""
        t = np.asarray(tensions, dtype=float).reshape(-1)
        if t.shape != self._tensions.shape or not np.isfinite(t).all() or (t < 0).any():
            raise ValueError(f"tendon tensions must be {self.n_tendons} finite values >= 0 N, "
                             f"got {tensions!r}")
        self._tensions[:] = t
        self._tendon_tension = float(t.max()) if len(t) else 0.0
        self._apply_loads()

    @property
    def tendon_tensions(self) -> np.ndarray:
        """Tension of every tendon, N."""
        return self._tensions.copy()

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1) -> None:
        """Advance ``n`` time steps."""
        self.world.step(n)

    def run(self, duration: float) -> None:
        """Advance ``duration`` simulated seconds."""
        self.world.run(duration)

    @property
    def time(self) -> float:
        """Simulated time since t = 0 (after relaxation), s."""
        return self.world.time

    @property
    def dt(self) -> float:
        """Time step, s."""
        return self._dt

    # ------------------------------------------------------------------ observation
    def core_positions(self) -> np.ndarray:
        """Core node positions, m, shape (n_core, dim)."""
        return self.world.positions[self.parts.core]

    def core_velocities(self) -> np.ndarray:
        """Core node velocities, m/s, shape (n_core, dim)."""
        return self.world.velocities[self.parts.core]

    def tip_position(self) -> np.ndarray:
        """Tip node position, m."""
        return self.world.positions[self.parts.core[-1]]

    def tip_deflection(self) -> float:
        """Tip displacement transverse to the rest axis along :attr:`normal`, m."""
        base = self.world.positions[self.parts.core[0]]
        return _dm.dot(self.tip_position() - base, self._nrm)

    def tip_lateral(self) -> np.ndarray:
        """Tip displacement across the rest axis in the rest frame, m: (along the left
        normal,) in 2D, (along n1, along n2) in 3D (see :attr:`SegmentConfig.frame`)."""
        base = self.world.positions[self.parts.core[0]]
        return _dm.matmul(self._frame[1:], self.tip_position() - base)

    def external_forces(self) -> np.ndarray:
        """External force on every particle (true weights, payload weight, tip force), N,
        shape (n, dim); the tendon is not included. Particles added to the world after the
        segment was built (a test rig's probes) carry none."""
        g = np.asarray(self.config.gravity)
        f = self._true_mass[:, None] * g[None, :]
        if len(f) < self.world.n:
            f = np.concatenate([f, np.zeros((self.world.n - len(f), self._dim))])
        f[int(self.parts.core[-1])] += self._payload * g + self._tip_force
        return f

    @property
    def dim(self) -> int:
        """2 (planar slice) or 3."""
        return self._dim

    @property
    def frame(self) -> np.ndarray:
        """Rest frame rows (axis, normal(s)); see :attr:`SegmentConfig.frame`."""
        return self._frame.copy()

    @property
    def rod(self) -> int | None:
        """World index of the 3D core rod (None in 2D or without bending)."""
        return self._rod

    @property
    def mass(self) -> float:
        """Physical mass of the planar slice (core, beads, membrane and caps; the true
        weights, not the scaled inertia), kg."""
        return float(self._true_mass.sum())

    @property
    def bead_mass(self) -> float:
        """Physical mass of the bead sleeve, kg."""
        return float(self._true_mass[self.parts.beads].sum())

    @property
    def normal(self) -> np.ndarray:
        """Transverse unit vector of loads and deflections: the left normal of the rest
        axis (2D); ``cos(bend_direction) n1 + sin(bend_direction) n2`` (3D)."""
        return self._nrm.copy()

    def bead_overlaps(self) -> np.ndarray:
        """Overlap / radius of every bead-bead contact."""
        c = self.world.contacts()
        beads = np.zeros(self.world.n, dtype=bool)
        beads[self.parts.beads] = True
        sel = beads[c.pairs[:, 0]] & beads[c.pairs[:, 1]]
        r = self.world.radii
        rmin = np.minimum(r[c.pairs[sel, 0]], r[c.pairs[sel, 1]])
        return c.overlaps[sel] / rmin

    def energy(self) -> dict:
        """Energy by kind, J: kinetic, contact (elastic), bond, bending, gravity
        (potential of the true weights relative to y = 0), pressure (``p V``)."""
        w = self.world
        be = w.bonded_energy()
        g = np.asarray(self.config.gravity)
        x = w.positions
        e = {
            "kinetic": w.kinetic_energy(),
            "contact": w.potential_energy(),
            "bond": be["bond"],
            "bending": be["bending"],
            "gravity": float(-(self._true_mass * (x @ g)).sum()),
            "pressure": float(w.pressure * be["pressure_volume"]),
        }
        e["total"] = float(sum(e.values()))
        return e

    # ------------------------------------------------------------------ state
    def get_state(self) -> dict:
        """Full state (restoring it replays the same trajectory bit for bit)."""
        return {"world": self.world.get_state(), "vacuum": self._vacuum,
                "tip_force": self._tip_force.copy(), "payload": self._payload,
                "tendon": self._tendon_tension, "tensions": self._tensions.copy(),
                "config": self.config, "seed": self.seed, "n": self.world.n}

    def check_state(self, state: dict) -> None:
        """Raise (``TypeError``/``ValueError``, naming what differs) unless ``state`` is a
        :meth:`get_state` of a segment of the same configuration and packing seed, with
        the same particle count (its world state checked by :meth:`World.check_state`).
        Changes nothing."""
        if not isinstance(state, dict):
            raise TypeError(f"state must be a dict from Segment.get_state(), got "
                            f"{type(state).__name__}")
        keys = ("world", "vacuum", "tip_force", "payload", "tendon", "tensions", "config",
                "seed", "n")
        missing = [k for k in keys if k not in state]
        if missing:
            raise ValueError(f"state lacks {missing}: not a Segment.get_state() of this jamgym")
        check_same_config(state["config"], self.config)
        if state["seed"] != self.seed:
            raise ValueError(f"state['seed']={state['seed']!r} (packing seed) does not match "
                             f"this segment's seed={self.seed}")
        if state["n"] != self.world.n:
            raise ValueError(f"state['n']={state['n']!r} particles does not match this "
                             f"segment's {self.world.n}")
        self.world.check_state(state["world"])
        if len(state["world"]["_x"]) != self.world.n:
            raise ValueError(f"state['world'] has {len(state['world']['_x'])} particles, this "
                             f"segment {self.world.n}")
        check_real("state['vacuum']", state["vacuum"], 0.0, 1.0)
        check_real("state['payload']", state["payload"], 0.0, None)
        check_real("state['tendon']", state["tendon"], 0.0, None)
        as_vector("state['tip_force']", state["tip_force"], self._dim)
        t = np.asarray(state["tensions"], dtype=np.float64)
        if t.shape != self._tensions.shape or not np.isfinite(t).all():
            raise ValueError(f"state['tensions'] must be {len(self._tensions)} finite "
                             f"tensions, got shape {t.shape}")

    def set_state(self, state: dict) -> None:
        """Restore a state from :meth:`get_state` (checked first by :meth:`check_state`:
        a refused state leaves the segment unchanged)."""
        self.check_state(state)
        self.world.set_state(state["world"])
        self._vacuum = state["vacuum"]
        self._tip_force = state["tip_force"].copy()
        self._payload = state["payload"]
        self._tendon_tension = state["tendon"]
        self._tensions[:] = state["tensions"]
