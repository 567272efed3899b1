"""Bonded interactions: Kelvin-Voigt bonds, discrete-curvature bending, pressure loops,
tendons and background viscous damping.

Particle indices in the interaction tables are user indices; ``inv`` maps them to the
internal (cell-sorted) order.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .rod import rod_forces, update_frames

# bending table columns: EI (N m^2), rest Voronoi length (m), tan(phi0 / 2), and for a
# clamped first edge (a = -1) the fixed edge vector e1 (x, y)
B_EI, B_LBAR, B_T0, B_E1X, B_E1Y = range(5)


@njit(cache=True)
def bond_forces(x, v, f, inv, bidx, bpar):
    """Kelvin-Voigt bonds: ``F = (k (l - L0) + c dl/dt) e`` pulling i toward j.

    ``bpar[b] = (k N/m, c N s/m, L0 m, tension-only flag)``; a tension-only bond exerts
    nothing while shorter than L0.
    """
    for b in range(bidx.shape[0]):
        i = inv[bidx[b, 0]]
        j = inv[bidx[b, 1]]
        dx = x[j, 0] - x[i, 0]
        dy = x[j, 1] - x[i, 1]
        dz = x[j, 2] - x[i, 2]
        ln = math.sqrt(dx * dx + dy * dy + dz * dz)
        if bpar[b, 3] != 0.0 and ln < bpar[b, 2]:
            continue
        ex = dx / ln
        ey = dy / ln
        ez = dz / ln
        ldot = (v[j, 0] - v[i, 0]) * ex + (v[j, 1] - v[i, 1]) * ey + (v[j, 2] - v[i, 2]) * ez
        fm = bpar[b, 0] * (ln - bpar[b, 2]) + bpar[b, 1] * ldot
        f[i, 0] += fm * ex
        f[i, 1] += fm * ey
        f[i, 2] += fm * ez
        f[j, 0] -= fm * ex
        f[j, 1] -= fm * ey
        f[j, 2] -= fm * ez


@njit(cache=True)
def bend_forces_2d(x, f, inv, tidx, tpar):
    """Planar discrete-elastic-rod bending at node b of each triplet (a, b, c).

    Energy ``E = EI (kappa - kappa0)^2 lbar / 2`` with ``kappa = 2 tan(phi/2) / lbar`` and
    ``phi`` the signed turning angle between edges a->b and b->c. ``a = -1`` means a clamped
    first edge given by the table (its node is immovable).
    """
    for q in range(tidx.shape[0]):
        ua = tidx[q, 0]
        b = inv[tidx[q, 1]]
        c = inv[tidx[q, 2]]
        if ua >= 0:
            a = inv[ua]
            e1x = x[b, 0] - x[a, 0]
            e1y = x[b, 1] - x[a, 1]
        else:
            a = -1
            e1x = tpar[q, B_E1X]
            e1y = tpar[q, B_E1Y]
        e2x = x[c, 0] - x[b, 0]
        e2y = x[c, 1] - x[b, 1]
        cross = e1x * e2y - e1y * e2x
        dot = e1x * e2x + e1y * e2y
        l1 = e1x * e1x + e1y * e1y
        l2 = e2x * e2x + e2y * e2y
        # tan(phi / 2) of the signed turning angle, without atan2 and tan
        th = cross / (math.sqrt(l1 * l2) + dot)
        lbar = tpar[q, B_LBAR]
        ei = tpar[q, B_EI]
        # dE/dphi
        g = 2.0 * ei / lbar * (th - tpar[q, B_T0]) * (1.0 + th * th)
        # dphi/dxa = (-e1y, e1x)/|e1|^2, dphi/dxc = (-e2y, e2x)/|e2|^2, dphi/dxb = -(sum)
        gax = -e1y / l1
        gay = e1x / l1
        gcx = -e2y / l2
        gcy = e2x / l2
        if a >= 0:
            f[a, 0] -= g * gax
            f[a, 1] -= g * gay
        f[c, 0] -= g * gcx
        f[c, 1] -= g * gcy
        f[b, 0] += g * (gax + gcx)
        f[b, 1] += g * (gay + gcy)


@njit(cache=True)
def bend_energy_2d(x, inv, tidx, tpar):
    """Total bending energy (J) of the planar bending table.

    The triplet geometry is written out as in :func:`bend_forces_2d`: a shared
    ``inline="always"`` helper returning it as a tuple made the force kernel 2x slower.
    """
    e = 0.0
    for q in range(tidx.shape[0]):
        ua = tidx[q, 0]
        b = inv[tidx[q, 1]]
        c = inv[tidx[q, 2]]
        if ua >= 0:
            a = inv[ua]
            e1x = x[b, 0] - x[a, 0]
            e1y = x[b, 1] - x[a, 1]
        else:
            e1x = tpar[q, B_E1X]
            e1y = tpar[q, B_E1Y]
        e2x = x[c, 0] - x[b, 0]
        e2y = x[c, 1] - x[b, 1]
        cross = e1x * e2y - e1y * e2x
        dot = e1x * e2x + e1y * e2y
        th = cross / (math.sqrt((e1x * e1x + e1y * e1y) * (e2x * e2x + e2y * e2y)) + dot)
        d = th - tpar[q, B_T0]
        e += 2.0 * tpar[q, B_EI] / tpar[q, B_LBAR] * d * d
    return e


@njit(cache=True)
def pressure_forces_2d(x, f, inv, pidx, pdepth, pressure):
    """External pressure on closed counter-clockwise loops of edges (a, b).

    Each edge of length l gets the force ``-p depth l n_out`` (``n_out`` its outward
    normal), half on each end node: positive ``pressure`` squeezes the loop.
    """
    for q in range(pidx.shape[0]):
        a = inv[pidx[q, 0]]
        b = inv[pidx[q, 1]]
        ex = x[b, 0] - x[a, 0]
        ey = x[b, 1] - x[a, 1]
        s = 0.5 * pressure * pdepth[q]
        # -p depth (ey, -ex) split in two
        fx = -s * ey
        fy = s * ex
        f[a, 0] += fx
        f[a, 1] += fy
        f[b, 0] += fx
        f[b, 1] += fy


@njit(cache=True)
def pressure_forces_3d(x, f, inv, ptri, pressure):
    """External pressure on oriented triangles (a, b, c) of a surface (dim=3).

    Each triangle gets ``-p A n`` (``A n = (b - a) x (c - a) / 2``, its area-weighted
    outward normal), a third on each vertex: positive ``pressure`` squeezes. On a closed
    surface this is ``-p dV/dx`` of the enclosed volume (:func:`surface_volume`).
    """
    s = pressure / 6.0
    for q in range(ptri.shape[0]):
        a = inv[ptri[q, 0]]
        b = inv[ptri[q, 1]]
        c = inv[ptri[q, 2]]
        ux = x[b, 0] - x[a, 0]
        uy = x[b, 1] - x[a, 1]
        uz = x[b, 2] - x[a, 2]
        vx = x[c, 0] - x[a, 0]
        vy = x[c, 1] - x[a, 1]
        vz = x[c, 2] - x[a, 2]
        fx = -s * (uy * vz - uz * vy)
        fy = -s * (uz * vx - ux * vz)
        fz = -s * (ux * vy - uy * vx)
        f[a, 0] += fx
        f[a, 1] += fy
        f[a, 2] += fz
        f[b, 0] += fx
        f[b, 1] += fy
        f[b, 2] += fz
        f[c, 0] += fx
        f[c, 1] += fy
        f[c, 2] += fz


@njit(cache=True)
def surface_volume(x, inv, ptri):
    """``sum x_a . (x_b x x_c) / 6`` over the triangles: the volume a closed, outward
    oriented surface encloses (m^3)."""
    v = 0.0
    for q in range(ptri.shape[0]):
        a = inv[ptri[q, 0]]
        b = inv[ptri[q, 1]]
        c = inv[ptri[q, 2]]
        v += (x[a, 0] * (x[b, 1] * x[c, 2] - x[b, 2] * x[c, 1])
              + x[a, 1] * (x[b, 2] * x[c, 0] - x[b, 0] * x[c, 2])
              + x[a, 2] * (x[b, 0] * x[c, 1] - x[b, 1] * x[c, 0]))
    return v / 6.0


@njit(cache=True)
def tendon_forces(x, f, inv, tnode, tanchor, ttension):
    """Each tendon pulls its node toward its fixed anchor with its tension (N)."""
    for q in range(tnode.shape[0]):
        T = ttension[q]
        if T == 0.0:
            continue
        i = inv[tnode[q]]
        dx = tanchor[q, 0] - x[i, 0]
        dy = tanchor[q, 1] - x[i, 1]
        dz = tanchor[q, 2] - x[i, 2]
        ln = math.sqrt(dx * dx + dy * dy + dz * dz)
        if ln > 0.0:
            f[i, 0] += T * dx / ln
            f[i, 1] += T * dy / ln
            f[i, 2] += T * dz / ln


@njit(cache=True)
def viscous_forces(v, f, inv_m, fixed, rate):
    """Background damping ``-m rate v`` on free particles (dynamic relaxation)."""
    for i in range(v.shape[0]):
        if fixed[i] or inv_m[i] == 0.0:
            continue
        m = rate / inv_m[i]
        f[i, 0] -= m * v[i, 0]
        f[i, 1] -= m * v[i, 1]
        f[i, 2] -= m * v[i, 2]


@njit(cache=True)
def user_to_internal(ids):
    """inv[user id] = internal index."""
    inv = np.empty(ids.shape[0], dtype=np.int64)
    for k in range(ids.shape[0]):
        inv[ids[k]] = k
    return inv


@njit(cache=True)
def bonded_forces(x, v, f, inv_m, fixed, inv, bonded, scal):
    """All bonded forces, added to ``f``.

    ``bonded = (bidx, bpar, tidx, tpar, pidx, pdepth, tnode, tanchor, ttension, redge,
    rjoint, rstate, rjpar, ptri)`` (redge..rjpar: 3D rods, :mod:`kernels.rod`; their frames
    are transported and their twist torques accumulated here, the twist angles advance in
    :func:`kernels.rod.advance_twist`; ptri: 3D pressure surfaces), ``scal = (pressure Pa,
    background damping rate 1/s)``.
    """
    (bidx, bpar, tidx, tpar, pidx, pdepth, tnode, tanchor, ttension, redge, rjoint, rstate,
     rjpar, ptri) = bonded
    if bidx.shape[0] > 0:
        bond_forces(x, v, f, inv, bidx, bpar)
    if tidx.shape[0] > 0:
        bend_forces_2d(x, f, inv, tidx, tpar)
    if redge.shape[0] > 0:
        update_frames(x, inv, redge, rstate)
        rod_forces(x, f, inv, redge, rjoint, rstate, rjpar)
    if pidx.shape[0] > 0 and scal[0] != 0.0:
        pressure_forces_2d(x, f, inv, pidx, pdepth, scal[0])
    if ptri.shape[0] > 0 and scal[0] != 0.0:
        pressure_forces_3d(x, f, inv, ptri, scal[0])
    if tnode.shape[0] > 0:
        tendon_forces(x, f, inv, tnode, tanchor, ttension)
    if scal[1] > 0.0:
        viscous_forces(v, f, inv_m, fixed, scal[1])
