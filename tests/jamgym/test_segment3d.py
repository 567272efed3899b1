"""The 3D segment (``SegmentConfig(dim=3)``): construction, membrane mesh, bare-core
mechanics through the segment, vacuum, actuation in any plane, state and errors.

Independent truths: the convex-hull volume of the membrane's vertices (scipy), the
Euler-Bernoulli cantilever ``F L^3 / (3 E I)`` in two bending planes, pure torsion
``T L / (G J)``, axial stretch ``F L / (E A)``, the closed-surface identity (the pressure
forces on a closed surface sum to zero), and bead overlaps against the 1 % bound.
The jamming trends (stiffness against vacuum, shape locking in several planes) are in
``test_jamming3d.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from jamgym import Segment, SegmentConfig
from jamgym.measure import ramp_vacuum
from jamgym.tube import cap_rings, fan, mesh_edges, tube_mesh


# ---------------------------------------------------------------------------- config
def test_planar_config_dict_is_unchanged_by_3d_fields():
    # planar cache keys predate 3D: the 3D-only fields stay out of a planar config's dict
    d = SegmentConfig().to_dict()
    for k in ("dim", "tendon_angles", "bend_direction", "core_poisson_ratio",
              "membrane_node_spacing"):
        assert k not in d
    assert d["axis"] == (0.0, -1.0) and d["packing_fraction"] == 0.74
    assert SegmentConfig(**d) == SegmentConfig()
    d3 = SegmentConfig(dim=3).to_dict()
    assert d3["dim"] == 3 and d3["axis"] == (0.0, 0.0, -1.0)
    assert SegmentConfig(**d3) == SegmentConfig(dim=3)


@pytest.mark.parametrize("kwargs, needle", [
    ({"dim": 4}, "dim=4"),
    ({"dim": 3, "axis": (0.0, 1.0)}, "axis=(0.0, 1.0) must be a non-zero 3-vector"),
    ({"dim": 3, "gravity": (0.0, -9.81)}, "gravity"),
    ({"dim": 2, "axis": (0.0, 0.0, 1.0)}, "2-vector"),
    ({"dim": 3, "bead_layout": "annulus"}, "bead_layout='annulus'"),
    ({"dim": 3, "packing_fraction": 0.66}, "packing_fraction=0.66"),
    ({"dim": 3, "core_poisson_ratio": 0.7}, "core_poisson_ratio=0.7"),
    ({"dim": 3, "tendon_angles": ()}, "tendon_angles"),
    ({"dim": 2, "tendon_angles": (0.0, 1.0)}, "exactly one"),
    ({"dim": 3, "membrane_node_spacing": 1e-3}, "membrane_node_spacing=0.001"),
])
def test_bad_3d_configs_name_the_field(kwargs, needle):
    with pytest.raises(ValueError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        SegmentConfig(**kwargs)


def test_changing_dim_re_derives_the_dimension_defaults():
    assert SegmentConfig().with_(dim=3) == SegmentConfig(dim=3)
    assert SegmentConfig(dim=3).with_(dim=2) == SegmentConfig()
    # an explicit choice survives the change; the fields defaulted by dimension follow it
    c = SegmentConfig(bead_radius=2.5e-3, friction=0.3).with_(dim=3)
    assert (c.bead_radius, c.friction, c.axis) == (2.5e-3, 0.3, (0.0, 0.0, -1.0))
    assert c.sleeve_thickness == SegmentConfig(dim=3).sleeve_thickness
    # dropping the sleeve re-derives the sleeve's step defaults; any other change keeps
    # the resolved values
    assert SegmentConfig(dim=3).with_(sleeve=False) == SegmentConfig(dim=3, sleeve=False)
    assert SegmentConfig(dim=3).with_(friction=0.3).mass_scaling == 25.0


def test_frame_is_right_handed_and_orthonormal():
    for axis in ((0.0, 0.0, -1.0), (1.0, 2.0, 3.0), (0.0, 1.0, 0.0)):
        f = SegmentConfig(dim=3, axis=axis).frame
        assert np.allclose(f @ f.T, np.eye(3), atol=1e-12)
        assert np.allclose(np.cross(f[0], f[1]), f[2], atol=1e-12)
        assert np.allclose(f[0], np.asarray(axis) / np.linalg.norm(axis))


# ---------------------------------------------------------------------------- mesh
def test_tube_mesh_is_a_closed_outward_surface_with_the_hull_volume():
    # 17 around a 13 mm tube: chord 4.78 mm, so 36 rings over 15 cm (spacing 4.17 mm,
    # sqrt(3)/2 of the chord) make nearly equilateral triangles
    mesh = tube_mesh(0.013, 0.15, 17, 36)
    n = len(mesh.points)
    pts = np.concatenate([mesh.points, [[0.0, 0.0, 0.0], [0.15, 0.0, 0.0]]])
    tris = np.concatenate([mesh.triangles,
                           fan(n, mesh.ring(0), pts, (-1.0, 0.0, 0.0)),
                           fan(n + 1, mesh.ring(-1), pts, (1.0, 0.0, 0.0))])
    # closed and consistently oriented: every directed edge once, its reverse once
    directed = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    as_set = {tuple(e) for e in directed}
    assert len(as_set) == len(directed)
    assert all((b, a) in as_set for a, b in as_set)
    a, b, c = pts[tris[:, 0]], pts[tris[:, 1]], pts[tris[:, 2]]
    volume = float(np.einsum("ij,ij->i", np.cross(a, b), c).sum() / 6.0)
    # each band between offset rings is a prismatoid (its vertices in two parallel planes):
    # V = h/6 (A_bottom + A_top + 4 A_mid), the mid-section a regular 2n-gon through the
    # midpoints of the slanted edges
    n_a, R, h = mesh.n_around, 0.013, 0.15 / 36
    a_end = ConvexHull(mesh.points[mesh.ring(0)][:, 1:]).volume  # polygon area (scipy)
    assert a_end == pytest.approx(0.5 * n_a * R**2 * math.sin(2 * math.pi / n_a), rel=1e-12)
    a_mid = n_a * (R * math.cos(math.pi / (2 * n_a))) ** 2 * math.sin(math.pi / n_a)
    assert volume == pytest.approx(36 * h / 6 * (2 * a_end + 4 * a_mid), rel=1e-12)
    # a corrugated (antiprism) tube, so its volume is below the vertices' convex hull
    assert volume < ConvexHull(pts).volume
    # near-equilateral net
    e = mesh_edges(mesh.triangles)
    ln = np.linalg.norm(mesh.points[e[:, 1]] - mesh.points[e[:, 0]], axis=1)
    assert ln.max() / ln.min() < 1.05
    assert len(e) == 3 * mesh.n_around * mesh.n_rings + mesh.n_around


def test_cap_rings_fill_the_annulus_without_overlap():
    pts = cap_rings(0.008, 0.02, 0.0057)
    rho = np.linalg.norm(pts, axis=1)
    assert rho.min() >= 0.008 - 1e-12 and rho.max() < 0.02
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(len(pts))
    assert d.min() >= 0.0057 * 0.95


# ---------------------------------------------------------------------------- build
@pytest.fixture(scope="module")
def seg3d():
    return Segment(SegmentConfig(dim=3), seed=0)


def test_default_3d_segment_parts(seg3d):
    cfg = seg3d.config
    w = seg3d.world
    p = seg3d.parts
    assert w.dim == 3 and seg3d.dim == 3
    assert len(p.core) == cfg.n_core and seg3d.rod is not None
    # beads fill the annulus at the packing fraction, without overlaps, inside the tube
    rm = cfg.membrane_node_radius_m
    shell = math.pi * ((cfg.membrane_radius_m - rm) ** 2 - cfg.core_radius**2) \
        * (cfg.length - 2 * rm)
    r = w.radii[p.beads]
    assert (4.0 / 3.0 * math.pi * r**3).sum() / shell == pytest.approx(
        cfg.packing_fraction, rel=0.01)
    x = w.positions[p.beads] - w.positions[p.core[0]]
    s = x @ seg3d.frame[0]
    rho = np.linalg.norm(x - s[:, None] * seg3d.frame[0], axis=1)
    assert (rho - r >= cfg.core_radius - 1e-9).all()
    assert (rho + r <= cfg.membrane_radius_m - rm + 1e-9).all()
    assert (s - r >= rm - 1e-9).all() and (s + r <= cfg.length - rm + 1e-9).all()
    # relaxed without loads: no bead overlaps more than 0.1 % of its radius
    ov = seg3d.bead_overlaps()
    assert len(ov) == 0 or ov.max() < 1e-3
    # the pressure surface encloses the tube (volume within the polygon's deficit)
    vol = w.bonded_energy()["pressure_volume"]
    n = seg3d._tube.n_around
    polygon = 0.5 * n * math.sin(2 * math.pi / n) / math.pi
    assert vol == pytest.approx(math.pi * cfg.membrane_radius_m**2 * cfg.length * polygon,
                                rel=0.02)
    # mass: core + beads + latex (true masses, not the scaled inertia)
    core = cfg.core_density * cfg.area * cfg.length
    beads = cfg.bead_density * (4.0 / 3.0 * math.pi * r**3).sum()
    latex = 930.0 * cfg.membrane_thickness * 2 * math.pi * cfg.membrane_radius_m * cfg.length
    assert seg3d.bead_mass == pytest.approx(beads, rel=1e-12)
    assert seg3d.mass == pytest.approx(core + beads + latex, rel=0.03)


def test_pressure_on_the_closed_membrane_sums_to_zero(seg3d):
    w = seg3d.world
    saved = seg3d.get_state()
    seg3d.set_vacuum(1.0)
    # forces of the pressure surface alone: the world's forces with and without pressure
    from jamgym.kernels.bonded import pressure_forces_3d

    f = np.zeros((w.n, 3))
    inv = np.arange(w.n, dtype=np.int64)
    pressure_forces_3d(np.ascontiguousarray(w.positions), f, inv, w._ptri, w.pressure)
    area = np.abs(f).sum()
    assert np.abs(f.sum(axis=0)).max() < 1e-12 * area
    # and they squeeze: the work of a uniform shrink is negative (inward forces)
    c = w.positions.mean(axis=0)
    assert (f * (w.positions - c)).sum() < 0
    seg3d.set_state(saved)


def test_vacuum_jams_the_3d_sleeve_with_overlaps_below_one_percent():
    seg = Segment(SegmentConfig(dim=3, damping_rate=20.0), seed=1)
    v0 = seg.world.bonded_energy()["pressure_volume"]
    ramp_vacuum(seg, 1.0, 0.1)
    seg.run(0.2)
    ov = seg.bead_overlaps()
    print(f"\n3D default at 80 kPa: bead overlap / r max {ov.max():.4f}, mean {ov.mean():.4f}")
    assert ov.max() <= 0.01, ov.max()
    assert np.isfinite(seg.world.positions).all()
    # the membrane squeezes the sleeve: the enclosed volume shrinks
    assert seg.world.bonded_energy()["pressure_volume"] < v0
    # still straight: the tip stays on the axis within 1 % of L
    assert np.abs(seg.tip_lateral()).max() < 0.01 * seg.config.length


# ---------------------------------------------------------------------------- bare core
BARE = {"dim": 3, "sleeve": False, "gravity": (0.0, 0.0, 0.0), "axis": (1.0, 0.0, 0.0),
        "n_core": 41, "damping_rate": 20.0}


def _settle(seg: Segment, t_max: float = 6.0) -> None:
    for _ in range(int(t_max / 0.2)):
        x0 = seg.tip_position().copy()
        seg.run(0.2)
        if np.linalg.norm(seg.tip_position() - x0) < 1e-9:
            return
    raise AssertionError("did not settle")


@pytest.mark.parametrize("plane", [0.0, 2.0])
def test_bare_3d_core_small_tip_load_in_two_planes(plane):
    cfg = SegmentConfig(**BARE, bend_direction=plane)
    seg = Segment(cfg)
    f = 1e-3
    seg.set_tip_force(f * seg.normal)
    _settle(seg)
    v = f * cfg.length**3 / (3 * cfg.EI)
    assert seg.tip_deflection() == pytest.approx(v, rel=0.01)
    # in the load's plane only
    lat = seg.tip_lateral()
    assert np.hypot(*lat) == pytest.approx(abs(seg.tip_deflection()), rel=1e-6)


def test_bare_3d_core_torsion_and_stretch():
    cfg = SegmentConfig(**BARE)
    seg = Segment(cfg)
    torque = 1e-4
    seg.set_tip_torque(torque)
    seg.set_tip_force(1e-2 * seg.frame[0])
    for _ in range(40):
        a0 = seg.tip_twist()
        seg.run(0.2)
        if abs(seg.tip_twist() - a0) < 1e-10:
            break
    # the tip edge's material frame sits at its midpoint, s = L - dx/2: T s / GJ there
    # (and within 1.3 % of T L / GJ at 41 nodes)
    assert seg.tip_twist() == pytest.approx(torque * (cfg.length - 0.5 * cfg.dx) / cfg.GJ,
                                            rel=1e-3)
    assert seg.tip_twist() == pytest.approx(torque * cfg.length / cfg.GJ, rel=0.015)
    stretch = (seg.tip_position() - seg.core_positions()[0]) @ seg.frame[0] - cfg.length
    assert stretch == pytest.approx(1e-2 * cfg.length / cfg.EA, rel=0.01)


# ---------------------------------------------------------------------------- actuation
def test_tendons_pull_in_the_bending_direction():
    cfg = SegmentConfig(dim=3, sleeve=False, gravity=(0.0, 0.0, 0.0), damping_rate=40.0,
                        bend_direction=math.radians(135.0))
    seg = Segment(cfg)
    seg.set_tendon_tension(0.05)
    t = seg.tendon_tensions
    assert t == pytest.approx([0.0, 0.05 * math.cos(math.radians(45)),
                               0.05 * math.cos(math.radians(45)), 0.0], abs=1e-15)
    seg.run(1.0)
    lat = seg.tip_lateral()
    # bends toward bend_direction (the tendons' resultant), not along a tendon
    assert math.degrees(math.atan2(lat[1], lat[0])) == pytest.approx(135.0, abs=0.5)
    assert seg.tip_deflection() > 0.01 * cfg.length
    with pytest.raises(ValueError, match="4 finite values"):
        seg.set_tendon_tensions([1.0, 2.0])
    with pytest.raises(ValueError, match="3 finite components"):
        seg.set_tip_force([1.0, 0.0])


def test_3d_state_restores_bit_for_bit(seg3d):
    seg3d.set_vacuum(0.3)
    seg3d.set_tendon_tension(0.2)
    seg3d.run(0.005)
    s = seg3d.get_state()
    seg3d.run(0.01)
    a = seg3d.world.positions.copy()
    seg3d.set_state(s)
    seg3d.run(0.01)
    assert np.array_equal(seg3d.world.positions, a)


def test_prestrained_tube_carries_a_pure_hoop_tension():
    """``membrane_prestrain`` eps gives the tube's spring net the eigenstrain of a pure
    hoop stress: on the built tube the springs pull each interior node toward the axis
    with the Laplace pressure ``E t eps / R`` (continuum membrane theory) and carry no net
    axial force across a ring (a prestrained tube must not load the caps along the axis).
    An isotropic eigenstrain would carry ``E t eps / (1 - nu) = 1.5 E t eps`` axially."""
    eps = 0.1
    cfg = SegmentConfig(dim=3, membrane_prestrain=eps)
    assert SegmentConfig(dim=3).to_dict() == {k: v for k, v in cfg.to_dict().items()
                                              if k != "membrane_prestrain"}
    # the shipped env states are keyed by the config's repr: at 0 the field stays out
    assert "membrane_prestrain" not in repr(SegmentConfig(dim=3))
    assert "membrane_prestrain=0.1" in repr(cfg)
    seg = Segment(cfg, seed=0)
    mesh, tube = seg._tube, seg.parts.membrane
    x = np.array(seg.world.positions)
    x[tube] = seg._local(*mesh.points.T)  # the tube as built, before the sleeve relaxed
    w = seg.world
    in_tube = np.zeros(w.n, dtype=bool)
    in_tube[tube] = True
    sel = in_tube[w._bidx[:, 0]] & in_tube[w._bidx[:, 1]]
    i, j = w._bidx[sel, 0], w._bidx[sel, 1]
    k, l0 = w._bpar[sel, 0], w._bpar[sel, 2]
    e = x[j] - x[i]
    length = np.linalg.norm(e, axis=1)
    f = (k * (length - l0) / length)[:, None] * e  # tension pulls i toward j
    node = np.zeros_like(x)
    np.add.at(node, i, f)
    np.add.at(node, j, -f)
    a = np.asarray(cfg.axis)
    R, L = cfg.membrane_radius_m, cfg.length
    T = cfg.membrane_youngs_modulus * cfg.membrane_thickness * eps  # hoop tension, N/m
    area = 2.0 * math.pi * R * (L / mesh.n_rings) / mesh.n_around
    base = x[seg.parts.core[0]]
    for ring in range(2, mesh.n_rings - 1):
        ids = tube[mesh.ring(ring)]
        rel = x[ids] - base
        radial = rel - np.outer(rel @ a, a)
        radial /= np.linalg.norm(radial, axis=1, keepdims=True)
        inward = -np.einsum("ij,ij->i", node[ids], radial) / area
        np.testing.assert_allclose(inward, T / R, rtol=0.02)
        np.testing.assert_allclose(node[ids] @ a, 0.0, atol=0.01 * T * area / R)
    # axial force across the plane between the middle rings
    mid = mesh.n_rings // 2
    s_i, s_j = (x[i] - base) @ a, (x[j] - base) @ a
    plane = (mid + 0.5) * L / mesh.n_rings
    cross = (s_i - plane) * (s_j - plane) < 0
    axial = float(np.abs((f[cross] @ a).sum()))
    assert axial < 0.01 * T * 2.0 * math.pi * R, (axial, T * 2.0 * math.pi * R)
    assert cfg.prestress_pressure == pytest.approx(T / R)
