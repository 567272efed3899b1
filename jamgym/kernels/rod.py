"""Discrete elastic rods in 3D (Bergou et al., SIGGRAPH 2008; Bergou et al. 2010):
isotropic bending and twist on a chain of particles with one twist angle per edge.

Every edge ``e`` (nodes a -> b) carries a reference frame (director ``u``, tangent ``t``)
that is parallel-transported in time as the edge turns, and a twist angle ``theta``: the
material director is ``u`` rotated by ``theta`` about ``t``. Every joint ``j`` between
edges e1 -> e2 (at their shared node) stores

- bending ``E_b = EI |kb|^2 / (2 lbar)``, ``kb = 2 e1 x e2 / (|e1||e2| + e1.e2)`` (the
  curvature binormal; ``|kb| = 2 tan(phi/2)``, as in the planar kernel), and
- twist ``E_t = GJ m^2 / (2 lbar)``, ``m = theta2 - theta1 + m_ref (+ offset)`` with the
  reference
  twist ``m_ref`` the signed angle, about t2, from the space-parallel transport of u1 onto
  edge 2 to u2 (the offset closes a ring with a given total twist).

A joint whose first edge is ``-1`` is a clamp: its first edge is the fixed vector, director
and twist angle stored in the joint (the clamped base of a cantilever).

Tables (user particle indices; ``inv`` maps them to internal order)::

    redge  int64 (ne, 2): node a, node b of each edge
    rjoint int64 (nj, 2): edge 1 (or -1: clamp), edge 2
    rstate float (ne, 11): theta, omega (rad/s), torque (N m, accumulated), external
                           torque (N m), twist inertia (kg m^2; 0: theta fixed),
                           u (3), t (3)
    rjpar  float (nj, 12): EI (N m^2), GJ (N m^2), lbar (m), clamp edge vector (3),
                           clamp director (3), clamp theta, reference twist of the last
                           evaluation (rad; kept continuous in time, past +-pi), twist
                           offset (rad: the closing joint of a ring closed with a twist)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

S_TH, S_OM, S_TAU, S_TEXT, S_I, S_U, S_T = 0, 1, 2, 3, 4, 5, 8
J_EI, J_GJ, J_LBAR, J_E, J_U, J_TH, J_MREF, J_OFF = 0, 1, 2, 3, 6, 9, 10, 11
N_STATE = 11
N_JPAR = 12


@njit(cache=True)
def transport(v, t1, t2, out):
    """Parallel transport of ``v`` from unit tangent ``t1`` to unit tangent ``t2`` (the
    rotation about ``t1 x t2`` that takes t1 to t2), written to ``out``."""
    bx = t1[1] * t2[2] - t1[2] * t2[1]
    by = t1[2] * t2[0] - t1[0] * t2[2]
    bz = t1[0] * t2[1] - t1[1] * t2[0]
    s = math.sqrt(bx * bx + by * by + bz * bz)
    c = t1[0] * t2[0] + t1[1] * t2[1] + t1[2] * t2[2]
    if s < 1e-14:
        if c > 0.0:
            out[0] = v[0]
            out[1] = v[1]
            out[2] = v[2]
            return
    nx = bx / s
    ny = by / s
    nz = bz / s
    nv = nx * v[0] + ny * v[1] + nz * v[2]
    cx = ny * v[2] - nz * v[1]
    cy = nz * v[0] - nx * v[2]
    cz = nx * v[1] - ny * v[0]
    out[0] = v[0] * c + cx * s + nx * nv * (1.0 - c)
    out[1] = v[1] * c + cy * s + ny * nv * (1.0 - c)
    out[2] = v[2] * c + cz * s + nz * nv * (1.0 - c)


@njit(cache=True)
def update_frames(x, inv, redge, rstate):
    """Parallel-transport every edge's reference director from its stored tangent to the
    current one (time-parallel transport), keep it orthonormal, store the new tangent, and
    reset the torque accumulator to the external torque."""
    t2 = np.empty(3)
    u = np.empty(3)
    for e in range(redge.shape[0]):
        a = inv[redge[e, 0]]
        b = inv[redge[e, 1]]
        ex = x[b, 0] - x[a, 0]
        ey = x[b, 1] - x[a, 1]
        ez = x[b, 2] - x[a, 2]
        ln = math.sqrt(ex * ex + ey * ey + ez * ez)
        t2[0] = ex / ln
        t2[1] = ey / ln
        t2[2] = ez / ln
        transport(rstate[e, S_U:S_U + 3], rstate[e, S_T:S_T + 3], t2, u)
        d = u[0] * t2[0] + u[1] * t2[1] + u[2] * t2[2]
        ux = u[0] - d * t2[0]
        uy = u[1] - d * t2[1]
        uz = u[2] - d * t2[2]
        un = math.sqrt(ux * ux + uy * uy + uz * uz)
        rstate[e, S_U] = ux / un
        rstate[e, S_U + 1] = uy / un
        rstate[e, S_U + 2] = uz / un
        rstate[e, S_T] = t2[0]
        rstate[e, S_T + 1] = t2[1]
        rstate[e, S_T + 2] = t2[2]
        rstate[e, S_TAU] = rstate[e, S_TEXT]


@njit(cache=True)
def _ref_twist(u1, t1, u2, t2, p):
    """Signed angle about t2 from the transport of u1 (edge 1) onto edge 2 to u2."""
    transport(u1, t1, t2, p)
    cx = p[1] * u2[2] - p[2] * u2[1]
    cy = p[2] * u2[0] - p[0] * u2[2]
    cz = p[0] * u2[1] - p[1] * u2[0]
    return math.atan2(cx * t2[0] + cy * t2[1] + cz * t2[2],
                      p[0] * u2[0] + p[1] * u2[1] + p[2] * u2[2])


@njit(cache=True)
def rod_forces(x, f, inv, redge, rjoint, rstate, rjpar):
    """Bending and twist forces on the nodes (added to ``f``) and twist torques on the
    edges (accumulated in ``rstate[:, S_TAU]``); frames must be current
    (:func:`update_frames`). Returns the elastic energy, J."""
    e1 = np.empty(3)
    e2 = np.empty(3)
    t1 = np.empty(3)
    u1 = np.empty(3)
    p = np.empty(3)
    energy = 0.0
    for j in range(rjoint.shape[0]):
        q1 = rjoint[j, 0]
        q2 = rjoint[j, 1]
        b = inv[redge[q2, 0]]
        c = inv[redge[q2, 1]]
        if q1 >= 0:
            a = inv[redge[q1, 0]]
            for k in range(3):
                e1[k] = x[b, k] - x[a, k]
                t1[k] = rstate[q1, S_T + k]
                u1[k] = rstate[q1, S_U + k]
            th1 = rstate[q1, S_TH]
        else:
            a = -1
            for k in range(3):
                e1[k] = rjpar[j, J_E + k]
                u1[k] = rjpar[j, J_U + k]
            l1c = math.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
            for k in range(3):
                t1[k] = e1[k] / l1c
            th1 = rjpar[j, J_TH]
        for k in range(3):
            e2[k] = x[c, k] - x[b, k]
        l1 = math.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
        l2 = math.sqrt(e2[0] * e2[0] + e2[1] * e2[1] + e2[2] * e2[2])
        chi = l1 * l2 + e1[0] * e2[0] + e1[1] * e2[1] + e1[2] * e2[2]
        kx = 2.0 * (e1[1] * e2[2] - e1[2] * e2[1]) / chi
        ky = 2.0 * (e1[2] * e2[0] - e1[0] * e2[2]) / chi
        kz = 2.0 * (e1[0] * e2[1] - e1[1] * e2[0]) / chi
        k2 = kx * kx + ky * ky + kz * kz
        lbar = rjpar[j, J_LBAR]
        ei = rjpar[j, J_EI] / lbar
        # bending: dE/de1 = EI/lbar [2/chi (e2 x kb) - |kb|^2/chi (|e2| e1/|e1| + e2)]
        g1x = ei * (2.0 / chi * (e2[1] * kz - e2[2] * ky) - k2 / chi * (l2 * e1[0] / l1 + e2[0]))
        g1y = ei * (2.0 / chi * (e2[2] * kx - e2[0] * kz) - k2 / chi * (l2 * e1[1] / l1 + e2[1]))
        g1z = ei * (2.0 / chi * (e2[0] * ky - e2[1] * kx) - k2 / chi * (l2 * e1[2] / l1 + e2[2]))
        #          dE/de2 = EI/lbar [2/chi (kb x e1) - |kb|^2/chi (|e1| e2/|e2| + e1)]
        g2x = ei * (2.0 / chi * (ky * e1[2] - kz * e1[1]) - k2 / chi * (l1 * e2[0] / l2 + e1[0]))
        g2y = ei * (2.0 / chi * (kz * e1[0] - kx * e1[2]) - k2 / chi * (l1 * e2[1] / l2 + e1[1]))
        g2z = ei * (2.0 / chi * (kx * e1[1] - ky * e1[0]) - k2 / chi * (l1 * e2[2] / l2 + e1[2]))
        energy += 0.5 * ei * k2
        gj = rjpar[j, J_GJ] / lbar
        if gj > 0.0:
            mref = _ref_twist(u1, t1, rstate[q2, S_U:S_U + 3], rstate[q2, S_T:S_T + 3], p)
            # atan2 wraps at +-pi; the reference twist of a moving rod drifts past it, so
            # keep it continuous: the 2 pi branch nearest to its last value
            mref += 2.0 * math.pi * round((rjpar[j, J_MREF] - mref) / (2.0 * math.pi))
            rjpar[j, J_MREF] = mref
            m = rstate[q2, S_TH] - th1 + mref + rjpar[j, J_OFF]
            gm = gj * m
            energy += 0.5 * gm * m
            rstate[q2, S_TAU] -= gm
            if q1 >= 0:
                rstate[q1, S_TAU] += gm
            # dm_ref/de1 = kb / (2|e1|), dm_ref/de2 = kb / (2|e2|)
            g1x += gm * kx / (2.0 * l1)
            g1y += gm * ky / (2.0 * l1)
            g1z += gm * kz / (2.0 * l1)
            g2x += gm * kx / (2.0 * l2)
            g2y += gm * ky / (2.0 * l2)
            g2z += gm * kz / (2.0 * l2)
        # e1 = xb - xa, e2 = xc - xb: F_a = dE/de1, F_b = dE/de2 - dE/de1, F_c = -dE/de2
        # (a clamp's e1 is fixed: F_b = dE/de2)
        if a >= 0:
            f[a, 0] += g1x
            f[a, 1] += g1y
            f[a, 2] += g1z
            f[b, 0] -= g1x
            f[b, 1] -= g1y
            f[b, 2] -= g1z
        f[b, 0] += g2x
        f[b, 1] += g2y
        f[b, 2] += g2z
        f[c, 0] -= g2x
        f[c, 1] -= g2y
        f[c, 2] -= g2z
    return energy


@njit(cache=True)
def advance_twist(rstate, dt, rate):
    """Semi-implicit Euler step of the twist angles: ``I omega' = torque - I rate omega``
    (``rate``: the background damping rate, 1/s); edges with zero inertia stay fixed."""
    for e in range(rstate.shape[0]):
        inertia = rstate[e, S_I]
        if inertia <= 0.0:
            continue
        om = rstate[e, S_OM] + dt * (rstate[e, S_TAU] / inertia - rate * rstate[e, S_OM])
        rstate[e, S_OM] = om
        rstate[e, S_TH] += dt * om
