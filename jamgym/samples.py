"""Validation samples: a membrane-wrapped 2D bead disc, and its contact-virial stress.

:func:`membrane_sample` builds the segment's sleeve model in its simplest closed form: a
disc of frictional bead rows (the same rows, masses and contact law as
:class:`~jamgym.SegmentConfig`) inside a closed counter-clockwise ring of bonded membrane
particles loaded by :attr:`World.pressure`. :func:`stress_budget` splits the contact virial
of the sample by where the forces act, so the applied pressure can be checked against the
granular stress through an exact static-equilibrium identity (see its docstring);
:func:`contact_virial_stress` is the beads' Love-Weber stress tensor.

Sign convention: compressive stress is positive (``p_mean = tr(sigma) / 2 = +dp`` under
vacuum).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import detmath as _dm
from ._checks import check_int, check_real
from .config import ContactModel
from .segment import SegmentConfig
from .world import World

__all__ = ["membrane_sample", "relax_under_pressure", "contact_virial_stress",
           "stress_budget", "StressBudget", "loop_area", "points_in_polygon"]


def membrane_sample(n_beads: int = 150, bead_radius: float | None = None,
                    spread: float | None = None, depth: float | None = None,
                    p: float = 0.0, membrane_youngs_modulus: float | None = None,
                    membrane_thickness: float | None = None,
                    membrane_node_radius: float | None = None,
                    contact_stiffness: float | None = None, fraction: float = 0.80,
                    damping_rate: float = 0.0, dt_safety: float | None = None,
                    config: SegmentConfig | None = None,
                    seed: int = 0) -> tuple[World, np.ndarray, np.ndarray]:
    """A disc of ``n_beads`` bead rows wrapped in a closed pressure-loaded membrane ring.

    Every parameter left ``None`` is taken from ``config`` (default
    :class:`SegmentConfig()`), so the sample is the segment's sleeve model:

    - beads: radii uniform in ``r (1 -+ spread/2)``, packed without overlaps by
      :func:`jamgym.packing.random_packing` in a periodic square at area ``fraction``; the
      ``n_beads`` nearest the centre are kept (a disc). Each 2D bead stands for a row of
      ``depth / (2 r)`` spheres: its mass is the row's, its contact stiffness
      ``contact_stiffness * depth / (2 r)`` (per-sphere ``contact_stiffness``, default the
      config's ``sphere_contact_stiffness``, whose default rule is proportional to ``r``;
      the segment's ``contact_model``, with its restitution and friction for every contact);
    - membrane: particles of radius ``membrane_node_radius`` (default 0.8 r) spaced
      at most ``1.9 r_m`` apart on a circle just clear of the beads (gaps far narrower than a bead),
      ordered counter-clockwise and joined by Kelvin-Voigt bonds ``k = E t depth / l``
      (rest length: the built spacing, so the ring is stress-free at ``p = 0``) with the
      segment's 30 % damping ratio; their inertia is ``membrane_node_mass_ratio`` times a
      mean bead row's. The ring is :meth:`World.add_pressure_loop` (``depth``);
    - no gravity; ``world.pressure = p`` (Pa) and ``world.damping_rate = damping_rate``;
      ``dt`` is ``dt_safety`` (default the config's) times the smaller of the contact bound
      and the ring bonds' bound. Build with ``p = 0`` and load with
      :func:`relax_under_pressure` (a ramp) rather than applying ``p`` at once.

    Returns ``(world, beads, membrane)``: the world and the user indices of the beads and
    of the membrane nodes (in loop order).
    """
    cfg = SegmentConfig() if config is None else config
    if not isinstance(cfg, SegmentConfig):
        raise TypeError(f"config must be a SegmentConfig, got {type(cfg).__name__}")
    n_beads = check_int("n_beads", n_beads, 3, 10**6)
    rb = cfg.bead_radius if bead_radius is None else check_real(
        "bead_radius", bead_radius, 0.0, None, lo_open=True)
    sp = cfg.bead_radius_spread if spread is None else check_real("spread", spread, 0.0, 0.5)
    d = cfg.depth_m if depth is None else check_real("depth", depth, 0.0, None, lo_open=True)
    e_mem = cfg.membrane_youngs_modulus if membrane_youngs_modulus is None else check_real(
        "membrane_youngs_modulus", membrane_youngs_modulus, 0.0, None, lo_open=True)
    t_mem = cfg.membrane_thickness if membrane_thickness is None else check_real(
        "membrane_thickness", membrane_thickness, 0.0, None, lo_open=True)
    if membrane_node_radius is None:
        rm = 0.8 * rb if cfg.membrane_node_radius is None else float(cfg.membrane_node_radius)
    else:
        rm = check_real("membrane_node_radius", membrane_node_radius, 0.0, rb, lo_open=True)
    p = check_real("p", p)
    fraction = check_real("fraction", fraction, 0.0, 0.84, lo_open=True)
    safety = cfg.dt_safety if dt_safety is None else check_real(
        "dt_safety", dt_safety, 0.0, 1.0, lo_open=True)
    seed = check_int("seed", seed, 0, None)
    # the segment's contact law: per-sphere stiffness times the row factor depth / (2 r)
    row = d / (2.0 * rb)
    if contact_stiffness is not None:
        k_sphere = check_real("contact_stiffness", contact_stiffness, 0.0, None, lo_open=True)
    elif cfg.contact_stiffness is not None:
        k_sphere = float(cfg.contact_stiffness)
    else:  # the config's default rule is proportional to the bead radius
        k_sphere = cfg.sphere_contact_stiffness * rb / cfg.bead_radius
    contact = ContactModel(stiffness=k_sphere * row, restitution=cfg.restitution,
                           friction=cfg.friction)

    from .packing import Box, random_packing

    def radii(rng: np.random.Generator, k: int) -> np.ndarray:
        return rb * (1.0 + sp * (rng.random(k) - 0.5))

    # a periodic square holding ~1.6 n_beads; keep the n_beads nearest its centre
    mean_a = math.pi * rb**2 * (1.0 + sp**2 / 12.0)
    side = math.sqrt(1.6 * n_beads * mean_a / fraction)
    res = random_packing(Box((0.0, 0.0), (side, side), periodic=True), fraction=fraction,
                         radii=radii, seed=seed)
    c = np.array([0.5 * side, 0.5 * side])
    dist = np.linalg.norm(res.positions - c, axis=1)
    keep = np.argsort(dist)[:n_beads]
    xb = res.positions[keep] - c
    rbs = np.asarray(res.radii)[keep]
    r_ring = float((np.linalg.norm(xb, axis=1) + rbs).max()) + rm * 1.02
    nm = int(math.ceil(2.0 * math.pi * r_ring / (1.9 * rm)))
    ang = 2.0 * math.pi * np.arange(nm) / nm
    xm = r_ring * np.stack([_dm.cos(ang), _dm.sin(ang)], axis=1)

    w = World(dim=2, dt=1.0, gravity=(0.0, 0.0), contact=contact, integrator="euler",
              dt_safety=1.0, max_speed=50.0)
    beads = w.add_particles(xb, rbs, density=1000.0)
    bead_mass = cfg.bead_density * 4.0 / 3.0 * math.pi * rbs**3 * row
    w.set_mass(beads, bead_mass)
    mem = w.add_particles(xm, rm, density=1000.0)
    m_node = cfg.membrane_node_mass_ratio * cfg.bead_density * 4.0 / 3.0 * math.pi * rb**3 * row
    w.set_mass(mem, m_node)
    spacing = 2.0 * r_ring * math.sin(math.pi / nm)
    k_mem = e_mem * t_mem * d / spacing
    c_mem = 2.0 * 0.3 * math.sqrt(k_mem * 0.5 * m_node)
    w.add_bonds(np.stack([mem, np.roll(mem, -1)], axis=1), k_mem, c_mem)
    w.add_pressure_loop(mem, depth=d)
    w.pressure = p
    w.damping_rate = damping_rate
    # bonds: Gershgorin bound of the ring (each node: two bonds to equal masses)
    omega_b = math.sqrt(4.0 * k_mem / m_node)
    zeta_b = 4.0 * c_mem / m_node / (2.0 * omega_b)
    dt_b = 2.0 / omega_b * (math.sqrt(1.0 + zeta_b**2) - zeta_b)
    w.dt = safety * min(w.critical_dt, dt_b)
    return w, beads, mem


def relax_under_pressure(world: World, p: float, ramp_time: float = 0.02,
                         ke_tol: float = 1e-6, check_every: float = 1e-3,
                         max_time: float = 0.2) -> float:
    """Ramp ``world.pressure`` linearly to ``p`` over ``ramp_time`` (20 steps), then run
    until static: translational kinetic energy below ``ke_tol`` times the elastic energy
    stored in the contacts (checked every ``check_every`` s). The world's
    ``damping_rate`` (background damping) does the relaxing. Returns the simulated time
    spent after the ramp; raises RuntimeError if ``max_time`` passes first.

    (Rotational kinetic energy is left out: background damping acts on translation only,
    so a free rattler keeps its spin forever without loading anything.)
    """
    p = check_real("p", p)
    ramp_time = check_real("ramp_time", ramp_time, 0.0, None)
    ke_tol = check_real("ke_tol", ke_tol, 0.0, None, lo_open=True)
    p0 = world.pressure
    for k in range(20):
        world.pressure = p0 + (p - p0) * (k + 1) / 20
        world.run(ramp_time / 20)
    m = world.masses
    t0 = world.time
    while world.time - t0 < max_time:
        world.run(check_every)
        v = world.velocities
        ke = 0.5 * float((m * (v**2).sum(axis=1)).sum())
        pe = float(world.contacts().energies.sum())
        if ke <= ke_tol * pe:
            return world.time - t0
    raise RuntimeError(f"relax_under_pressure: not static after {max_time:g} s "
                       f"(kinetic / contact energy {ke / max(pe, 1e-300):.3g} > {ke_tol:g})")


def loop_area(points: np.ndarray) -> tuple[float, float]:
    """(signed area, perimeter) of the closed polygon through ``points`` (counter-clockwise:
    positive area)."""
    x = np.asarray(points, dtype=float)
    y = np.roll(x, -1, axis=0)
    area = 0.5 * float((x[:, 0] * y[:, 1] - y[:, 0] * x[:, 1]).sum())
    return area, float(np.linalg.norm(y - x, axis=1).sum())


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Boolean mask: which ``points`` lie inside the closed ``polygon`` (even-odd rule)."""
    pt = np.asarray(points, dtype=float)
    a = np.asarray(polygon, dtype=float)
    b = np.roll(a, -1, axis=0)
    px, py = pt[:, 0:1], pt[:, 1:2]
    cross = (a[None, :, 1] > py) != (b[None, :, 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = a[None, :, 0] + (py - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (
            b[None, :, 1] - a[None, :, 1])
    hits = cross & (px < xint)
    return (hits.sum(axis=1) % 2) == 1


def _pair_terms(world: World, beads: np.ndarray):
    """Touching pairs with the force on j, the centre-to-centre vector i -> j and the
    bead masks."""
    c = world.contacts()
    x = world.positions
    is_bead = np.zeros(world.n, dtype=bool)
    is_bead[np.asarray(beads, dtype=np.int64)] = True
    i, j = c.pairs[:, 0], c.pairs[:, 1]
    f_j = c.normal_forces[:, None] * c.normals + c.tangential_forces
    branch = x[j] - x[i]
    return c, x, is_bead, i, j, f_j, branch


def contact_virial_stress(world: World, beads, depth: float,
                          area: float | None = None, membrane=None) -> np.ndarray:
    """Love-Weber (contact-virial) stress of the bead assembly, Pa, 2x2, compression > 0.

    ``sigma = (1 / (A depth)) sum_c  b_c (x) f_c`` over the contacts touching the beads,
    with ``f_c`` the force a contact exerts on its "outer" side: for a bead-bead contact
    the branch ``b_c`` is the centre-to-centre vector i -> j and ``f_c`` the force on j
    (``l (x) f``, independent of where the contact point is); for a bead-other contact
    (membrane node, core, ...) the branch runs from the bead centre to the contact point
    ``x_b + (r_b - delta/2) n`` and ``f_c`` is the force on the other particle. By every
    bead's force balance this equals ``(1/(A depth)) sum_boundary x_c (x) f_c``: the
    moment of the tractions on the beads' boundary contacts, exactly, whatever ``A`` is.

    Area ``A``: ``area`` if given; else, with ``membrane`` (the pressure loop's node
    indices, counter-clockwise), ``A* = A_loop - r_m L_loop / 2`` (``A_loop``, ``L_loop``
    the area and length of the polygon of node centres, ``r_m`` their mean radius). That is
    the area for which a weightless, tension-free membrane under ``dp`` gives
    ``p_mean = dp`` to first order in ``r_m / R``: the pressure acts on the node centres,
    each node hands its load ``dp depth l`` to the beads ``r_m`` further in, so the
    boundary moment is ``dp depth (A_loop - r_m L_loop / 2) I`` (exact for straight
    sides; see :func:`stress_budget` for the exact identity with the membrane's band and
    tension terms). The mean over the region the beads fill (inside the contact points,
    ``~A_loop - r_m L_loop``) is larger by ``~r_m L / (2 A)``: the pressure acts on a
    perimeter longer than the beads'.
    """
    depth = check_real("depth", depth, 0.0, None, lo_open=True)
    c, x, is_bead, i, j, f_j, branch = _pair_terms(world, beads)
    rad = world.radii
    bb = is_bead[i] & is_bead[j]
    s = np.zeros((2, 2))
    s += np.einsum("ma,mb->ab", branch[bb], f_j[bb])
    # bead-other: branch from the bead centre to the contact point, force on the other
    for bead_side, other_side, sign in ((i, j, 1.0), (j, i, -1.0)):
        sel = is_bead[bead_side] & ~is_bead[other_side]
        n_out = sign * c.normals[sel]  # unit bead -> other
        rb = rad[bead_side[sel]] - 0.5 * c.overlaps[sel]
        f_other = sign * f_j[sel]
        s += np.einsum("ma,mb->ab", rb[:, None] * n_out, f_other)
    if area is None:
        if membrane is None:
            raise ValueError("contact_virial_stress: give area or membrane")
        nodes = np.asarray(membrane, dtype=np.int64)
        a_loop, l_loop = loop_area(x[nodes])
        area = a_loop - 0.5 * float(rad[nodes].mean()) * l_loop
    area = check_real("area", area, 0.0, None, lo_open=True)
    return s / (area * depth)


@dataclass(frozen=True)
class StressBudget:
    """Terms of the static-equilibrium virial identity of a membrane sample (N m, 2x2
    tensors ``sum l (x) f``; compression > 0) and the pressures they give (Pa).

    Attributes:
        area_loop, length_loop: area and perimeter of the polygon of membrane node centres.
        beads: bead-bead contacts (centre to centre) plus bead-membrane contacts from the
            bead centre to the contact point: the beads' Love-Weber moment.
        band: bead-membrane contacts from the contact point to the membrane node centre
            (the inner half of the membrane particles).
        membrane_contacts: non-bonded membrane-membrane contacts (centre to centre).
        bonds: ``sum T l e (x) e`` over the world's bonds (in a membrane sample: the
            ring's; tension > 0; elastic part ``T = k (l - L0)``).
        residual: ``sum_i x_i (x) F_i`` of the net force on every particle (zero in
            static equilibrium).
        p_loop: contact pressure inside the loop, ``tr(beads + band + membrane_contacts)
            / (2 A_loop depth)``; the identity says ``p_loop = dp + p_tension + p_residual``.
        p_tension: ``tr(bonds) / (2 A_loop depth)``: the membrane-tension correction.
        p_residual: ``tr(residual) / (2 A_loop depth)``.
        p_beads: ``tr(beads) / (2 A* depth)`` with ``A* = A_loop - r_m L_loop / 2`` (see
            :func:`contact_virial_stress`).
        p_beads_net: ``tr(beads - bonds) / (2 A* depth)``: ``p_beads`` less the membrane
            tension's share (the bead stress that ``dp`` alone causes).
        p_beads_region: ``tr(beads) / (2 A_in depth)`` with ``A_in`` the area inside the
            beads' contact points with the membrane (polygon offset ``r_m`` inward).
    """

    area_loop: float
    length_loop: float
    depth: float
    pressure: float
    beads: np.ndarray
    band: np.ndarray
    membrane_contacts: np.ndarray
    bonds: np.ndarray
    residual: np.ndarray
    p_loop: float
    p_tension: float
    p_residual: float
    p_beads: float
    p_beads_net: float
    p_beads_region: float


def stress_budget(world: World, beads, membrane, depth: float) -> StressBudget:
    """The exact static-equilibrium identity of a pressure-loaded membrane sample.

    For every particle ``sum_i x_i (x) F_i = 0`` at rest. With pairwise internal forces
    (contacts, bonds; equal and opposite, friction included) and the pressure forces on the
    loop as the only external loads this gives, for any origin,

        ``sum_pairs l_ij (x) f_(on j) = - sum_edges x_mid (x) (-dp depth l n_out)``
        ``                            = dp depth A_loop I``,

    because ``sum_edges x_mid (x) n_out l`` is ``oint x (x) n ds = A_loop I`` exactly for
    a closed polygon (``A_loop``: the area of the polygon of membrane node centres). Split
    by where the forces act: contacts inside the loop (bead-bead; bead-membrane into the
    beads' share, bead centre to contact point, and the membrane band, contact point to
    node centre) plus the bonds ``- sum T l e (x) e``:

        ``beads + band + membrane_contacts = dp depth A_loop I + sum T l e (x) e``.

    So the contact pressure over the loop is ``dp`` plus the membrane-tension term
    ``p_tension = sum T l / (2 A_loop depth)`` (negative when the ring is compressed
    below its rest length), up to the residual of not-quite-static states.
    """
    depth = check_real("depth", depth, 0.0, None, lo_open=True)
    c, x, is_bead, i, j, f_j, branch = _pair_terms(world, beads)
    rad = world.radii
    nodes = np.asarray(membrane, dtype=np.int64)
    is_mem = np.zeros(world.n, dtype=bool)
    is_mem[nodes] = True

    def moment(sel, b, f):
        return np.einsum("ma,mb->ab", b[sel], f[sel]) if sel.any() else np.zeros((2, 2))

    bb = is_bead[i] & is_bead[j]
    t_beads = moment(bb, branch, f_j)
    t_band = np.zeros((2, 2))
    for bead_side, other_side, sign in ((i, j, 1.0), (j, i, -1.0)):
        sel = is_bead[bead_side] & is_mem[other_side]
        n_out = sign * c.normals
        rb = rad[bead_side] - 0.5 * c.overlaps
        f_other = sign * f_j
        to_contact = rb[:, None] * n_out
        t_beads += moment(sel, to_contact, f_other)
        to_node = sign * branch - to_contact
        t_band += moment(sel, to_node, f_other)
    mm = is_mem[i] & is_mem[j]
    t_mm = moment(mm, branch, f_j)
    # bonds (elastic part): tension T = k (l - L0) along e
    bidx, bpar = world._bidx, world._bpar
    e = x[bidx[:, 1]] - x[bidx[:, 0]]
    ln = np.linalg.norm(e, axis=1)
    tension = bpar[:, 0] * (ln - bpar[:, 2])
    tension = np.where((bpar[:, 3] > 0) & (ln < bpar[:, 2]), 0.0, tension)
    t_bonds = np.einsum("m,ma,mb->ab", tension / ln, e, e)
    # residual: the net force on each particle (about the loop centroid)
    x0 = x[nodes].mean(axis=0)
    t_res = np.einsum("ma,mb->ab", x - x0, world.forces)
    a_loop, l_loop = loop_area(x[nodes])
    r_m = float(rad[nodes].mean())
    a_star = a_loop - 0.5 * r_m * l_loop
    a_in = a_loop - r_m * l_loop + math.pi * r_m**2
    den = 2.0 * a_loop * depth
    return StressBudget(
        area_loop=a_loop, length_loop=l_loop, depth=depth, pressure=world.pressure,
        beads=t_beads, band=t_band, membrane_contacts=t_mm, bonds=t_bonds, residual=t_res,
        p_loop=float(np.trace(t_beads + t_band + t_mm)) / den,
        p_tension=float(np.trace(t_bonds)) / den,
        p_residual=float(np.trace(t_res)) / den,
        p_beads=float(np.trace(t_beads)) / (2.0 * a_star * depth),
        p_beads_net=float(np.trace(t_beads - t_bonds)) / (2.0 * a_star * depth),
        p_beads_region=float(np.trace(t_beads)) / (2.0 * a_in * depth))
