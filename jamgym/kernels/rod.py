"""Discrete elastic rods in 3D (Bergou et al., SIGGRAPH 2008; Bergou et al. 2010):
bending (isotropic or with two principal stiffnesses) and twist on a chain of particles
with one twist angle per edge.

Every edge ``e`` (nodes a -> b) carries a reference frame (director ``u``, tangent ``t``)
that is parallel-transported in time as the edge turns, and a twist angle ``theta``: the
material director is ``u`` rotated by ``theta`` about ``t``. Every joint ``j`` between
edges e1 -> e2 (at their shared node) stores

- bending ``E_b = EI |kb|^2 / (2 lbar)``, ``kb = 2 e1 x e2 / (|e1||e2| + e1.e2)`` (the
  curvature binormal; ``|kb| = 2 tan(phi/2)``, as in the planar kernel), or, where the
  joint's two stiffnesses EI1 != EI2, the anisotropic form of Bergou et al. (2008, material
  curvatures, with a straight rest shape)::

      E_b = 1 / (4 lbar) sum_{i = e1, e2} (EI1 kappa_i1^2 + EI2 kappa_i2^2),
      kappa_i = (kb . m2_i, -kb . m1_i)

  with edge i's material directors ``m1 = cos(theta) u + sin(theta) t x u``,
  ``m2 = t x m1``. ``kappa_1 = kb . m2`` is the curvature of the centreline toward m1
  (bending in the plane of t and m1, rotation about m2), so EI1 is the stiffness against
  deflection along m1, EI2 along m2 (a rectangle of width b along m1, height h along m2:
  EI1 = E h b^3 / 12). ``kb`` is normal to both tangents, so ``kappa_i1^2 + kappa_i2^2 =
  |kb|^2`` and EI1 = EI2 is exactly the isotropic energy. Its gradient: the twist torque
  ``-dE_b/dtheta_i = -(EI1 - EI2) kappa_i1 kappa_i2 / (2 lbar)`` (``dm1/dtheta = m2``,
  ``dm2/dtheta = -m1``), and the forces through ``kb`` alone, ``dE_b/de = (dkb/de)^T w``,
  ``w = 1/(2 lbar) sum_i (EI1 kappa_i1 m2_i - EI2 kappa_i2 m1_i)`` (``w = EI kb / lbar``
  when isotropic): the time-parallel-transported frame of an edge moves as
  ``dm = -t (m . dt)``, normal to ``kb``, so the frames contribute nothing (exact at the
  frames' update, as the twist term's ``dm_ref/de = kb / (2 |e|)``), and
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
    rjpar  float (nj, 13): EI1 (N m^2), GJ (N m^2), lbar (m), clamp edge vector (3),
                           clamp director (3), clamp theta, reference twist of the last
                           evaluation (rad; kept continuous in time, past +-pi), twist
                           offset (rad: the closing joint of a ring closed with a twist),
                           EI2 (N m^2; == EI1: isotropic)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

S_TH, S_OM, S_TAU, S_TEXT, S_I, S_U, S_T = 0, 1, 2, 3, 4, 5, 8
J_EI, J_GJ, J_LBAR, J_E, J_U, J_TH, J_MREF, J_OFF, J_EI2 = 0, 1, 2, 3, 6, 9, 10, 11, 12
N_STATE = 11
N_JPAR = 13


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
def _material_curvature(kx, ky, kz, u, t, th, m1, m2):
    """Material directors ``m1 = cos(th) u + sin(th) t x u``, ``m2 = t x m1`` of an edge
    (written to m1, m2) and its material curvature ``(kb . m2, -kb . m1)``."""
    c = math.cos(th)
    s = math.sin(th)
    vx = t[1] * u[2] - t[2] * u[1]
    vy = t[2] * u[0] - t[0] * u[2]
    vz = t[0] * u[1] - t[1] * u[0]
    m1[0] = c * u[0] + s * vx
    m1[1] = c * u[1] + s * vy
    m1[2] = c * u[2] + s * vz
    m2[0] = c * vx - s * u[0]
    m2[1] = c * vy - s * u[1]
    m2[2] = c * vz - s * u[2]
    return (kx * m2[0] + ky * m2[1] + kz * m2[2],
            -(kx * m1[0] + ky * m1[1] + kz * m1[2]))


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
    m1a = np.empty(3)
    m2a = np.empty(3)
    m1b = np.empty(3)
    m2b = np.empty(3)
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
        lbar = rjpar[j, J_LBAR]
        ei1 = rjpar[j, J_EI]
        ei2 = rjpar[j, J_EI2]
        if ei1 == ei2:  # isotropic: dE/dkb = w = EI kb / lbar
            ei = ei1 / lbar
            wx = ei * kx
            wy = ei * ky
            wz = ei * kz
            wk = ei * (kx * kx + ky * ky + kz * kz)
            energy += 0.5 * wk
        else:  # material curvatures of both edges; w = dE/dkb at fixed frames
            q2s = rstate[q2]
            ka1, ka2 = _material_curvature(kx, ky, kz, u1, t1, th1, m1a, m2a)
            kb1, kb2 = _material_curvature(kx, ky, kz, q2s[S_U:S_U + 3], q2s[S_T:S_T + 3],
                                           q2s[S_TH], m1b, m2b)
            h = 0.5 / lbar
            energy += 0.5 * h * (ei1 * (ka1 * ka1 + kb1 * kb1) + ei2 * (ka2 * ka2 + kb2 * kb2))
            wx = h * (ei1 * (ka1 * m2a[0] + kb1 * m2b[0]) - ei2 * (ka2 * m1a[0] + kb2 * m1b[0]))
            wy = h * (ei1 * (ka1 * m2a[1] + kb1 * m2b[1]) - ei2 * (ka2 * m1a[1] + kb2 * m1b[1]))
            wz = h * (ei1 * (ka1 * m2a[2] + kb1 * m2b[2]) - ei2 * (ka2 * m1a[2] + kb2 * m1b[2]))
            wk = wx * kx + wy * ky + wz * kz
            # -dE/dtheta_i = -(EI1 - EI2) kappa_i1 kappa_i2 / (2 lbar)
            rstate[q2, S_TAU] -= h * (ei1 - ei2) * kb1 * kb2
            if q1 >= 0:
                rstate[q1, S_TAU] -= h * (ei1 - ei2) * ka1 * ka2
        # bending: dE/de1 = 2/chi (e2 x w) - (w . kb)/chi (|e2| e1/|e1| + e2)
        g1x = 2.0 / chi * (e2[1] * wz - e2[2] * wy) - wk / chi * (l2 * e1[0] / l1 + e2[0])
        g1y = 2.0 / chi * (e2[2] * wx - e2[0] * wz) - wk / chi * (l2 * e1[1] / l1 + e2[1])
        g1z = 2.0 / chi * (e2[0] * wy - e2[1] * wx) - wk / chi * (l2 * e1[2] / l1 + e2[2])
        #          dE/de2 = 2/chi (w x e1) - (w . kb)/chi (|e1| e2/|e2| + e1)
        g2x = 2.0 / chi * (wy * e1[2] - wz * e1[1]) - wk / chi * (l1 * e2[0] / l2 + e1[0])
        g2y = 2.0 / chi * (wz * e1[0] - wx * e1[2]) - wk / chi * (l1 * e2[1] / l2 + e1[1])
        g2z = 2.0 / chi * (wx * e1[1] - wy * e1[0]) - wk / chi * (l1 * e2[2] / l2 + e1[2])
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
