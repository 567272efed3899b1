"""Contact force kernels: particle-particle (Verlet half list) and particle-wall.

All arrays are flat float64 struct-of-arrays with three components per vector, also in
2D (the z components then stay zero). Conventions for a pair (i, j): the unit normal
``n`` points from i to j, ``delta = r_i + r_j - |x_j - x_i|`` is the overlap, and the
tangential history ``h`` is the elastic tangential displacement of j's contact point
relative to i's (it changes sign when i and j swap roles).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..config import (
    DAMP_RATE,
    DAMP_RESTITUTION,
    MODEL_HERTZ,
    P_DAMP,
    P_DAMP_MODE,
    P_GAMMA_N,
    P_GAMMA_T,
    P_KN,
    P_KT,
    P_LIMIT,
    P_MODEL,
    P_MU,
    P_MU_R,
)

#: Floating-point flags of the force loops: ``contract`` lets LLVM fuse ``a * b + c`` into
#: fused multiply-adds (FMA; one rounding instead of two). It changes results only in the
#: last bits, keeps IEEE NaN/inf semantics (divergence is still detected) and is
#: deterministic; it makes the pair loop ~20 % faster (benchmarks/README.md). Every loop that
#: evaluates :func:`interact` (serial, parallel, report) uses the same flags.
FASTMATH = {"contract"}  # a set: what Numba accepts (not a frozenset)


@njit(cache=True, inline="always")
def contact_params(cp):
    """The parameter vector ``cp`` unpacked once per force loop, as the tuple
    :func:`interact` takes.

    The force loops read it before their first contact: LLVM cannot tell that the force
    and history stores inside the loop leave ``cp`` unchanged, so it re-loaded every field
    per contact when :func:`interact` read ``cp`` itself (the pair loop ran 8-19 % slower,
    benchmarks/README.md).
    """
    return (cp[P_MODEL] == MODEL_HERTZ, cp[P_KN], cp[P_KT], cp[P_DAMP_MODE], cp[P_DAMP],
            cp[P_GAMMA_N], cp[P_GAMMA_T], cp[P_MU], cp[P_MU_R], cp[P_LIMIT] != 0.0)


@njit(cache=True, inline="always")
def interact(pp, dt, nx, ny, nz, delta, m_eff, r_eff, vrx, vry, vrz, wrx, wry, wrz,
             h0, h1, h2, g0, g1, g2):
    """One contact's forces and updated history.

    Args: ``pp`` the parameters from :func:`contact_params`; ``n`` unit normal i->j;
    ``delta`` overlap (m, > 0); ``m_eff`` (kg) and ``r_eff`` (m) the reduced mass and
    radius; ``vr`` velocity of j's contact point relative to i's (m/s); ``wr = omega_i -
    omega_j`` (rad/s); ``h`` tangential history (m); ``g`` rolling torque on i (N m).
    Returns ``fn`` (N, repulsive > 0, acting on j along +n), the tangential force on j
    ``ft`` (N), the new ``h`` and the new ``g``.
    """
    hertz, kn, kt, mode, damp, gamma_n, gamma_t, mu, mur, limit = pp
    vn = vrx * nx + vry * ny + vrz * nz  # > 0 separating
    vtx = vrx - vn * nx
    vty = vry - vn * ny
    vtz = vrz - vn * nz
    if hertz:
        sq = math.sqrt(r_eff * delta)
        sn = 2.0 * kn * sq
        st = 8.0 * kt * sq
        fel = (2.0 / 3.0) * sn * delta
        cn = 0.0
        ct = 0.0
        if mode == DAMP_RESTITUTION:
            cn = damp * math.sqrt(sn * m_eff)
            ct = damp * math.sqrt(st * m_eff)
        elif mode == DAMP_RATE:
            cn = gamma_n * m_eff
        ct += gamma_t * m_eff
    else:
        sn = kn
        st = kt
        fel = sn * delta
        cn = 0.0
        if mode == DAMP_RESTITUTION:
            cn = 2.0 * damp * math.sqrt(sn * m_eff)
        elif mode == DAMP_RATE:
            cn = gamma_n * m_eff
        ct = gamma_t * m_eff
    fn = fel - cn * vn
    if limit and fn < 0.0:
        fn = 0.0
    afn = abs(fn)

    # tangential spring: rotate the history into the current tangent plane, keep its length
    # (projection alone, as LAMMPS does, loses length as contacts roll and lets jammed
    # packings creep: measured 1.6 mm instead of < 1 mm drift of a locked segment)
    hn = h0 * nx + h1 * ny + h2 * nz
    if hn != 0.0:
        old = h0 * h0 + h1 * h1 + h2 * h2
        h0 -= hn * nx
        h1 -= hn * ny
        h2 -= hn * nz
        new = h0 * h0 + h1 * h1 + h2 * h2
        if new > 0.0:
            s = math.sqrt(old / new)
            h0 *= s
            h1 *= s
            h2 *= s
    h0 += vtx * dt
    h1 += vty * dt
    h2 += vtz * dt
    ftx = -st * h0 - ct * vtx
    fty = -st * h1 - ct * vty
    ftz = -st * h2 - ct * vtz
    ft2 = ftx * ftx + fty * fty + ftz * ftz
    fmax = mu * afn
    if ft2 > fmax * fmax:
        s = fmax / math.sqrt(ft2)
        ftx *= s
        fty *= s
        ftz *= s
        if st > 0.0:
            h0 = -(ftx + ct * vtx) / st
            h1 = -(fty + ct * vty) / st
            h2 = -(ftz + ct * vtz) / st

    # rolling resistance (elastic-plastic spring, Ai et al. 2011): torque g on i
    if mur > 0.0:
        gn = g0 * nx + g1 * ny + g2 * nz
        g0 -= gn * nx
        g1 -= gn * ny
        g2 -= gn * nz
        wn = wrx * nx + wry * ny + wrz * nz
        kr = 2.25 * sn * mur * mur * r_eff * r_eff
        g0 -= kr * (wrx - wn * nx) * dt
        g1 -= kr * (wry - wn * ny) * dt
        g2 -= kr * (wrz - wn * nz) * dt
        gmax = mur * r_eff * afn
        g2n = g0 * g0 + g1 * g1 + g2 * g2
        if g2n > gmax * gmax:
            s = gmax / math.sqrt(g2n)
            g0 *= s
            g1 *= s
            g2 *= s
    return fn, ftx, fty, ftz, h0, h1, h2, g0, g1, g2


@njit(cache=True, inline="always")
def min_image(dx, dy, dz, px, py, pz):
    """The separation (m) wrapped to its minimum image along each axis with a period
    (``p > 0``, m)."""
    if px > 0.0:
        dx -= px * np.rint(dx / px)
    if py > 0.0:
        dy -= py * np.rint(dy / py)
    if pz > 0.0:
        dz -= pz * np.rint(dz / pz)
    return dx, dy, dz


@njit(cache=True, inline="always")
def pair_geometry(x, i, j, period):
    """Minimum-image separation x_j - x_i and its squared length."""
    dx, dy, dz = min_image(x[j, 0] - x[i, 0], x[j, 1] - x[i, 1], x[j, 2] - x[i, 2],
                           period[0], period[1], period[2])
    return dx, dy, dz, dx * dx + dy * dy + dz * dz


@njit(cache=True, fastmath=FASTMATH)
def pair_forces(x, v, w, rad, inv_m, start, nbr, hist, rhist, period, cp, dt, f, t):
    """Accumulate pair contact forces ``f`` (N) and torques ``t`` (N m) over a half list.

    Updates the tangential (``hist``) and rolling (``rhist``) history of every listed
    pair; pairs not in contact get zero history.
    """
    n = rad.shape[0]
    pp = contact_params(cp)
    rolling = pp[8] > 0.0
    need_r = pp[0] or rolling  # the reduced radius enters Hertz and rolling only
    px = period[0]
    py = period[1]
    pz = period[2]
    for i in range(n):
        # row i's own values in locals: loaded once per row, not per pair (as pp above)
        ri = rad[i]
        xi = x[i, 0]
        yi = x[i, 1]
        zi = x[i, 2]
        imi = inv_m[i]
        vxi = v[i, 0]
        vyi = v[i, 1]
        vzi = v[i, 2]
        wxi = w[i, 0]
        wyi = w[i, 1]
        wzi = w[i, 2]
        fxi = 0.0
        fyi = 0.0
        fzi = 0.0
        txi = 0.0
        tyi = 0.0
        tzi = 0.0
        for k in range(start[i], start[i + 1]):
            j = nbr[k]
            dx, dy, dz = min_image(x[j, 0] - xi, x[j, 1] - yi, x[j, 2] - zi, px, py, pz)
            d2 = dx * dx + dy * dy + dz * dz
            rj = rad[j]
            rs = ri + rj
            # two fixed (infinite-mass) particles exert no force on each other; skipping them
            # also avoids m_eff = 1 / 0
            if d2 >= rs * rs or imi + inv_m[j] == 0.0:
                if hist[k, 0] != 0.0 or hist[k, 1] != 0.0 or hist[k, 2] != 0.0:
                    hist[k, 0] = 0.0
                    hist[k, 1] = 0.0
                    hist[k, 2] = 0.0
                if rolling:
                    rhist[k, 0] = 0.0
                    rhist[k, 1] = 0.0
                    rhist[k, 2] = 0.0
                continue
            d = math.sqrt(d2)
            # coincident centres have no normal: NaN forces, reported as divergence
            inv_d = 1.0 / d if d > 0.0 else np.nan
            nx = dx * inv_d
            ny = dy * inv_d
            nz = dz * inv_d
            delta = rs - d
            ci = ri - 0.5 * delta
            cj = rj - 0.5 * delta
            # velocity of j's contact point minus i's: v_j - v_i - (ci w_i + cj w_j) x n
            wxj = w[j, 0]
            wyj = w[j, 1]
            wzj = w[j, 2]
            ax = ci * wxi + cj * wxj
            ay = ci * wyi + cj * wyj
            az = ci * wzi + cj * wzj
            vrx = v[j, 0] - vxi - (ay * nz - az * ny)
            vry = v[j, 1] - vyi - (az * nx - ax * nz)
            vrz = v[j, 2] - vzi - (ax * ny - ay * nx)
            m_eff = 1.0 / (imi + inv_m[j])
            r_eff = ri * rj / rs if need_r else 0.0
            g0 = 0.0
            g1 = 0.0
            g2 = 0.0
            if rolling:
                g0 = rhist[k, 0]
                g1 = rhist[k, 1]
                g2 = rhist[k, 2]
            fn, ftx, fty, ftz, h0, h1, h2, g0, g1, g2 = interact(
                pp, dt, nx, ny, nz, delta, m_eff, r_eff, vrx, vry, vrz,
                wxi - wxj, wyi - wyj, wzi - wzj,
                hist[k, 0], hist[k, 1], hist[k, 2], g0, g1, g2)
            hist[k, 0] = h0
            hist[k, 1] = h1
            hist[k, 2] = h2
            fx = fn * nx + ftx
            fy = fn * ny + fty
            fz = fn * nz + ftz
            fxi -= fx
            fyi -= fy
            fzi -= fz
            f[j, 0] += fx
            f[j, 1] += fy
            f[j, 2] += fz
            # n x ft; torque on i: g - ci n x ft, on j: -g - cj n x ft
            cx = ny * ftz - nz * fty
            cy = nz * ftx - nx * ftz
            cz = nx * fty - ny * ftx
            txi += g0 - ci * cx
            tyi += g1 - ci * cy
            tzi += g2 - ci * cz
            t[j, 0] += -cj * cx - g0
            t[j, 1] += -cj * cy - g1
            t[j, 2] += -cj * cz - g2
            if rolling:
                rhist[k, 0] = g0
                rhist[k, 1] = g1
                rhist[k, 2] = g2
        f[i, 0] += fxi
        f[i, 1] += fyi
        f[i, 2] += fzi
        t[i, 0] += txi
        t[i, 1] += tyi
        t[i, 2] += tzi


@njit(cache=True, inline="always")
def wall_distance(x, i, wp, wn, k):
    """Signed distance (m) of the centre x[i] from wall k, positive on its domain side."""
    return (x[i, 0] - wp[k, 0]) * wn[k, 0] + (x[i, 1] - wp[k, 1]) * wn[k, 1] \
        + (x[i, 2] - wp[k, 2]) * wn[k, 2]


@njit(cache=True, inline="always")
def wall_contact(x, v, w, rad, i, wp, wn, wv, k):
    """Geometry of particle i against wall k: (delta, n (particle->wall), c, vr)."""
    dist = wall_distance(x, i, wp, wn, k)
    delta = rad[i] - dist
    nx = -wn[k, 0]
    ny = -wn[k, 1]
    nz = -wn[k, 2]
    c = dist
    # wall point velocity minus particle contact point velocity (v_i + w_i x c n)
    vrx = wv[k, 0] - v[i, 0] - c * (w[i, 1] * nz - w[i, 2] * ny)
    vry = wv[k, 1] - v[i, 1] - c * (w[i, 2] * nx - w[i, 0] * nz)
    vrz = wv[k, 2] - v[i, 2] - c * (w[i, 0] * ny - w[i, 1] * nx)
    return delta, nx, ny, nz, c, vrx, vry, vrz


@njit(cache=True)
def wall_candidates(xref, rad, fixed, wp, wn, skin, wmask, whist, wrhist):
    """Mark, per particle, the walls it may touch before the next neighbour rebuild.

    Bit k of ``wmask[i]`` is set when free particle i, at its reference position ``xref``
    (where the last rebuild left it), is closer than ``rad + skin`` (m) to wall k at its
    present position. Until a particle moves half a skin from ``xref`` (which triggers a
    rebuild) and the wall moves half a skin along its normal (which triggers a new call),
    their gap closes by less than ``skin``, so every touching pair has its bit set and
    :func:`wall_forces` may skip the rest. The skipped pairs are not touching now either,
    so their histories ``whist``/``wrhist`` (n, n_walls, 3) are zeroed here, as the next
    force evaluation would have done. With more than 63 walls every wall is a candidate.
    """
    n = rad.shape[0]
    nw = wp.shape[0]
    reach = skin * (1.0 + 1e-9)  # a margin for round-off in the displacement tests
    for i in range(n):
        m = np.int64(0)
        if nw > 63:
            m = np.int64(-1)
        else:
            for k in range(nw):
                if wall_distance(xref, i, wp, wn, k) < rad[i] + reach:
                    m |= np.int64(1) << np.int64(k)
                else:
                    for c in range(3):
                        whist[i, k, c] = 0.0
                        wrhist[i, k, c] = 0.0
        wmask[i] = 0 if fixed[i] else m


@njit(cache=True)
def walls_moved(wp, wn, wpref, half_skin):
    """Has some wall moved more than ``half_skin`` (m) along its normal from ``wpref``?"""
    for k in range(wp.shape[0]):
        d = (wp[k, 0] - wpref[k, 0]) * wn[k, 0] + (wp[k, 1] - wpref[k, 1]) * wn[k, 1] \
            + (wp[k, 2] - wpref[k, 2]) * wn[k, 2]
        if abs(d) > half_skin:
            return True
    return False


@njit(cache=True, fastmath=FASTMATH)
def wall_forces(x, v, w, rad, inv_m, fixed, wp, wn, wv, whist, wrhist, wcp, dt, f, t, wmask):
    """Accumulate particle-wall contact forces and torques (walls are rigid, infinite mass).

    Only the pairs marked in ``wmask`` (:func:`wall_candidates`) are evaluated; fixed
    particles have no bits set.
    """
    n = rad.shape[0]
    nw = wp.shape[0]
    pp = contact_params(wcp)
    rolling = pp[8] > 0.0
    for i in range(n):
        m = wmask[i]
        if m == 0:
            continue
        for k in range(nw):
            if k < 63 and ((m >> k) & 1) == 0:
                continue
            delta, nx, ny, nz, c, vrx, vry, vrz = wall_contact(x, v, w, rad, i, wp, wn, wv, k)
            if delta <= 0.0:
                whist[i, k, 0] = 0.0
                whist[i, k, 1] = 0.0
                whist[i, k, 2] = 0.0
                if rolling:
                    wrhist[i, k, 0] = 0.0
                    wrhist[i, k, 1] = 0.0
                    wrhist[i, k, 2] = 0.0
                continue
            m_eff = 1.0 / inv_m[i]
            g0 = 0.0
            g1 = 0.0
            g2 = 0.0
            if rolling:
                g0 = wrhist[i, k, 0]
                g1 = wrhist[i, k, 1]
                g2 = wrhist[i, k, 2]
            fn, ftx, fty, ftz, h0, h1, h2, g0, g1, g2 = interact(
                pp, dt, nx, ny, nz, delta, m_eff, rad[i], vrx, vry, vrz,
                w[i, 0], w[i, 1], w[i, 2],
                whist[i, k, 0], whist[i, k, 1], whist[i, k, 2], g0, g1, g2)
            whist[i, k, 0] = h0
            whist[i, k, 1] = h1
            whist[i, k, 2] = h2
            # force on the particle is minus the force on the wall ("j")
            f[i, 0] -= fn * nx + ftx
            f[i, 1] -= fn * ny + fty
            f[i, 2] -= fn * nz + ftz
            t[i, 0] -= c * (ny * ftz - nz * fty)
            t[i, 1] -= c * (nz * ftx - nx * ftz)
            t[i, 2] -= c * (nx * fty - ny * ftx)
            if rolling:
                wrhist[i, k, 0] = g0
                wrhist[i, k, 1] = g1
                wrhist[i, k, 2] = g2
                t[i, 0] += g0
                t[i, 1] += g1
                t[i, 2] += g2


@njit(cache=True, fastmath=FASTMATH)
def pair_report(x, v, w, rad, inv_m, start, nbr, hist, rhist, period, cp, dt, out_ij, out_f):
    """List touching pairs without changing any history.

    Writes ``out_ij[m] = (i, j)`` and ``out_f[m] = (delta, fn, nx, ny, nz, ftx, fty, ftz,
    elastic energy)`` for each touching pair; returns the count. The forces are those the
    next step would apply (history advanced by one step, not stored).
    """
    n = rad.shape[0]
    pp = contact_params(cp)
    m = 0
    for i in range(n):
        for k in range(start[i], start[i + 1]):
            j = nbr[k]
            dx, dy, dz, d2 = pair_geometry(x, i, j, period)
            rs = rad[i] + rad[j]
            if d2 >= rs * rs or inv_m[i] + inv_m[j] == 0.0:  # not touching, or both fixed
                continue
            d = math.sqrt(d2)
            inv_d = 1.0 / d if d > 0.0 else np.nan
            nx = dx * inv_d
            ny = dy * inv_d
            nz = dz * inv_d
            delta = rs - d
            ci = rad[i] - 0.5 * delta
            cj = rad[j] - 0.5 * delta
            ax = ci * w[i, 0] + cj * w[j, 0]
            ay = ci * w[i, 1] + cj * w[j, 1]
            az = ci * w[i, 2] + cj * w[j, 2]
            vrx = v[j, 0] - v[i, 0] - (ay * nz - az * ny)
            vry = v[j, 1] - v[i, 1] - (az * nx - ax * nz)
            vrz = v[j, 2] - v[i, 2] - (ax * ny - ay * nx)
            m_eff = 1.0 / (inv_m[i] + inv_m[j])
            r_eff = rad[i] * rad[j] / rs
            fn, ftx, fty, ftz, h0, h1, h2, g0, g1, g2 = interact(
                pp, dt, nx, ny, nz, delta, m_eff, r_eff, vrx, vry, vrz,
                w[i, 0] - w[j, 0], w[i, 1] - w[j, 1], w[i, 2] - w[j, 2],
                hist[k, 0], hist[k, 1], hist[k, 2], rhist[k, 0], rhist[k, 1], rhist[k, 2])
            out_ij[m, 0] = i
            out_ij[m, 1] = j
            out_f[m, 0] = delta
            out_f[m, 1] = fn
            out_f[m, 2] = nx
            out_f[m, 3] = ny
            out_f[m, 4] = nz
            out_f[m, 5] = ftx
            out_f[m, 6] = fty
            out_f[m, 7] = ftz
            out_f[m, 8] = elastic_energy(cp, delta, r_eff, hist[k, 0], hist[k, 1], hist[k, 2])
            m += 1
    return m


@njit(cache=True, fastmath=FASTMATH)
def wall_report(x, v, w, rad, inv_m, fixed, wp, wn, wv, whist, wrhist, wcp, dt, out_ij, out_f):
    """List particle-wall contacts (same columns as :func:`pair_report`); returns the count."""
    n = rad.shape[0]
    pp = contact_params(wcp)
    m = 0
    for i in range(n):
        if fixed[i]:
            continue
        for k in range(wp.shape[0]):
            delta, nx, ny, nz, c, vrx, vry, vrz = wall_contact(x, v, w, rad, i, wp, wn, wv, k)
            if delta <= 0.0:
                continue
            fn, ftx, fty, ftz, h0, h1, h2, g0, g1, g2 = interact(
                pp, dt, nx, ny, nz, delta, 1.0 / inv_m[i], rad[i], vrx, vry, vrz,
                w[i, 0], w[i, 1], w[i, 2], whist[i, k, 0], whist[i, k, 1], whist[i, k, 2],
                wrhist[i, k, 0], wrhist[i, k, 1], wrhist[i, k, 2])
            out_ij[m, 0] = i
            out_ij[m, 1] = k
            out_f[m, 0] = delta
            out_f[m, 1] = fn
            out_f[m, 2] = nx
            out_f[m, 3] = ny
            out_f[m, 4] = nz
            out_f[m, 5] = ftx
            out_f[m, 6] = fty
            out_f[m, 7] = ftz
            out_f[m, 8] = elastic_energy(wcp, delta, rad[i], whist[i, k, 0], whist[i, k, 1],
                                         whist[i, k, 2])
            m += 1
    return m


@njit(cache=True)
def elastic_energy(cp, delta, r_eff, h0, h1, h2):
    """Elastic energy (J) stored in one contact: normal spring plus tangential spring."""
    h2s = h0 * h0 + h1 * h1 + h2 * h2
    if cp[P_MODEL] == MODEL_HERTZ:
        sq = math.sqrt(r_eff * delta)
        # 8/15 E* sqrt(R*) delta^(5/2); tangential 1/2 (8 G* sqrt(R* delta)) |h|^2
        return (8.0 / 15.0) * cp[P_KN] * sq * delta * delta + 4.0 * cp[P_KT] * sq * h2s
    return 0.5 * cp[P_KN] * delta * delta + 0.5 * cp[P_KT] * h2s
