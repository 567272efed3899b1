"""Multi-core (``prange``) versions of the force and integration kernels, free of races.

Pair forces are computed in two phases: each pair row i (owned by one thread) updates its
history, sums the forces on i and stores the reaction on j per pair; then each particle j
gathers the stored reactions through a reverse index. Summation order per particle does
not depend on the thread count, so results are identical for any number of threads.

The per-pair body is written out here as in ``contact.pair_forces`` on purpose: factoring
it into an ``inline="always"`` helper that returns the forces as a tuple measured 1.3x
slower for pairs and 4x slower for walls (Numba 0.68), so the hot loops stay hand-inlined.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .contact import FASTMATH, contact_params, interact, pair_geometry, wall_contact


@njit(cache=True)
def reverse_index(start, nbr, n):
    """CSR over j of the pair slots k with nbr[k] == j (ascending k)."""
    m = start[n]
    rstart = np.zeros(n + 1, dtype=np.int64)
    for k in range(m):
        rstart[nbr[k] + 1] += 1
    for j in range(n):
        rstart[j + 1] += rstart[j]
    fill = rstart[:-1].copy()
    rk = np.empty(m, dtype=np.int64)
    for i in range(n):
        for k in range(start[i], start[i + 1]):
            j = nbr[k]
            rk[fill[j]] = k
            fill[j] += 1
    return rstart, rk


@njit(cache=True, parallel=True, fastmath=FASTMATH)
def pair_forces_par(x, v, w, rad, inv_m, start, nbr, hist, rhist, period, cp, dt, f, t,
                    rstart, rk, pf, rows):
    """Two-phase pair forces, bit-identical to :func:`contact.pair_forces`.

    ``pf`` (capacity, 6) holds each pair's force and torque on j, ``rows`` (n, 6) each
    row's sum on i.
    """
    n = rad.shape[0]
    pp = contact_params(cp)
    rolling = pp[8] > 0.0
    for i in prange(n):
        ri = rad[i]
        fxi = 0.0
        fyi = 0.0
        fzi = 0.0
        txi = 0.0
        tyi = 0.0
        tzi = 0.0
        for k in range(start[i], start[i + 1]):
            j = nbr[k]
            dx, dy, dz, d2 = pair_geometry(x, i, j, period)
            rj = rad[j]
            rs = ri + rj
            if d2 >= rs * rs or inv_m[i] + inv_m[j] == 0.0:  # not touching, or both fixed
                for c in range(3):
                    if hist[k, c] != 0.0:
                        hist[k, c] = 0.0
                    if rolling:
                        rhist[k, c] = 0.0
                for c in range(6):
                    pf[k, c] = 0.0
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
            ax = ci * w[i, 0] + cj * w[j, 0]
            ay = ci * w[i, 1] + cj * w[j, 1]
            az = ci * w[i, 2] + cj * w[j, 2]
            vrx = v[j, 0] - v[i, 0] - (ay * nz - az * ny)
            vry = v[j, 1] - v[i, 1] - (az * nx - ax * nz)
            vrz = v[j, 2] - v[i, 2] - (ax * ny - ay * nx)
            m_eff = 1.0 / (inv_m[i] + inv_m[j])
            r_eff = ri * rj / rs
            g0 = 0.0
            g1 = 0.0
            g2 = 0.0
            if rolling:
                g0 = rhist[k, 0]
                g1 = rhist[k, 1]
                g2 = rhist[k, 2]
            fn, ftx, fty, ftz, h0, h1, h2, g0, g1, g2 = interact(
                pp, dt, nx, ny, nz, delta, m_eff, r_eff, vrx, vry, vrz,
                w[i, 0] - w[j, 0], w[i, 1] - w[j, 1], w[i, 2] - w[j, 2],
                hist[k, 0], hist[k, 1], hist[k, 2], g0, g1, g2)
            hist[k, 0] = h0
            hist[k, 1] = h1
            hist[k, 2] = h2
            fx = fn * nx + ftx
            fy = fn * ny + fty
            fz = fn * nz + ftz
            cx = ny * ftz - nz * fty
            cy = nz * ftx - nx * ftz
            cz = nx * fty - ny * ftx
            fxi -= fx
            fyi -= fy
            fzi -= fz
            txi += g0 - ci * cx
            tyi += g1 - ci * cy
            tzi += g2 - ci * cz
            pf[k, 0] = fx
            pf[k, 1] = fy
            pf[k, 2] = fz
            pf[k, 3] = -cj * cx - g0
            pf[k, 4] = -cj * cy - g1
            pf[k, 5] = -cj * cz - g2
            if rolling:
                rhist[k, 0] = g0
                rhist[k, 1] = g1
                rhist[k, 2] = g2
        rows[i, 0] = fxi
        rows[i, 1] = fyi
        rows[i, 2] = fzi
        rows[i, 3] = txi
        rows[i, 4] = tyi
        rows[i, 5] = tzi
    # same summation order as the serial kernel: reactions in row order, then own row
    for j in prange(n):
        s0 = f[j, 0]
        s1 = f[j, 1]
        s2 = f[j, 2]
        s3 = t[j, 0]
        s4 = t[j, 1]
        s5 = t[j, 2]
        for q in range(rstart[j], rstart[j + 1]):
            k = rk[q]
            s0 += pf[k, 0]
            s1 += pf[k, 1]
            s2 += pf[k, 2]
            s3 += pf[k, 3]
            s4 += pf[k, 4]
            s5 += pf[k, 5]
        f[j, 0] = s0 + rows[j, 0]
        f[j, 1] = s1 + rows[j, 1]
        f[j, 2] = s2 + rows[j, 2]
        t[j, 0] = s3 + rows[j, 3]
        t[j, 1] = s4 + rows[j, 4]
        t[j, 2] = s5 + rows[j, 5]


@njit(cache=True, parallel=True, fastmath=FASTMATH)
def wall_forces_par(x, v, w, rad, inv_m, fixed, wp, wn, wv, whist, wrhist, wcp, dt, f, t,
                    wmask):
    """Particle-wall forces, one particle per iteration (no races); the candidate pairs
    of ``wmask`` only, as :func:`contact.wall_forces`."""
    n = rad.shape[0]
    nw = wp.shape[0]
    pp = contact_params(wcp)
    rolling = pp[8] > 0.0
    for i in prange(n):
        m = wmask[i]
        if m == 0:
            continue
        for k in range(nw):
            if k < 63 and ((m >> k) & 1) == 0:
                continue
            delta, nx, ny, nz, c, vrx, vry, vrz = wall_contact(x, v, w, rad, i, wp, wn, wv, k)
            if delta <= 0.0:
                for q in range(3):
                    whist[i, k, q] = 0.0
                    if rolling:
                        wrhist[i, k, q] = 0.0
                continue
            g0 = 0.0
            g1 = 0.0
            g2 = 0.0
            if rolling:
                g0 = wrhist[i, k, 0]
                g1 = wrhist[i, k, 1]
                g2 = wrhist[i, k, 2]
            fn, ftx, fty, ftz, h0, h1, h2, g0, g1, g2 = interact(
                pp, dt, nx, ny, nz, delta, 1.0 / inv_m[i], rad[i], vrx, vry, vrz,
                w[i, 0], w[i, 1], w[i, 2],
                whist[i, k, 0], whist[i, k, 1], whist[i, k, 2], g0, g1, g2)
            whist[i, k, 0] = h0
            whist[i, k, 1] = h1
            whist[i, k, 2] = h2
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


@njit(cache=True, parallel=True)
def compute_forces_par(x, v, w, f, t, fext, rad, inv_m, fixed, start, nbr, hist, rhist,
                       period, wp, wn, wv, whist, wrhist, cp, wcp, dt, rstart, rk, pf, rows,
                       wmask):
    """Parallel f = external + contact forces, t = contact torques."""
    n = x.shape[0]
    for i in prange(n):
        for c in range(3):
            f[i, c] = fext[i, c]
            t[i, c] = 0.0
    pair_forces_par(x, v, w, rad, inv_m, start, nbr, hist, rhist, period, cp, dt, f, t,
                    rstart, rk, pf, rows)
    if wp.shape[0] > 0:
        wall_forces_par(x, v, w, rad, inv_m, fixed, wp, wn, wv, whist, wrhist, wcp, dt, f, t,
                        wmask)


@njit(cache=True, parallel=True)
def kick_par(v, w, f, t, inv_m, inv_I, fixed, g, h, dim2, vmax2):
    """Parallel velocity kick; returns the first non-finite (or faster than
    ``sqrt(vmax2)``) particle index or -1."""
    n = v.shape[0]
    nbad = 0
    for i in prange(n):
        if fixed[i]:
            continue
        im = inv_m[i]
        ii = inv_I[i]
        v[i, 0] += h * (f[i, 0] * im + g[0])
        v[i, 1] += h * (f[i, 1] * im + g[1])
        if dim2:
            w[i, 2] += h * t[i, 2] * ii
            s = v[i, 0] + v[i, 1] + w[i, 2]
        else:
            v[i, 2] += h * (f[i, 2] * im + g[2])
            w[i, 0] += h * t[i, 0] * ii
            w[i, 1] += h * t[i, 1] * ii
            w[i, 2] += h * t[i, 2] * ii
            s = v[i, 0] + v[i, 1] + v[i, 2] + w[i, 0] + w[i, 1] + w[i, 2]
        vv = v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2]
        if not (abs(s) < 1e300 and vv <= vmax2):
            nbad += 1
    if nbad == 0:
        return -1
    for i in range(n):
        if fixed[i]:
            continue
        s = v[i, 0] + v[i, 1] + v[i, 2] + w[i, 0] + w[i, 1] + w[i, 2]
        vv = v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2]
        if not (abs(s) < 1e300 and vv <= vmax2):
            return i
    return -1


@njit(cache=True, parallel=True)
def drift_par(x, v, xref, h, half_skin2, dim2):
    """Parallel drift; returns (moved beyond half skin?, first non-finite index or -1)."""
    n = x.shape[0]
    nfar = 0
    nbad = 0
    for i in prange(n):
        x[i, 0] += h * v[i, 0]
        x[i, 1] += h * v[i, 1]
        dx = x[i, 0] - xref[i, 0]
        dy = x[i, 1] - xref[i, 1]
        d2 = dx * dx + dy * dy
        if not dim2:
            x[i, 2] += h * v[i, 2]
            dz = x[i, 2] - xref[i, 2]
            d2 += dz * dz
        if not (d2 <= half_skin2):
            nfar += 1
            if not (d2 < 1e300):
                nbad += 1
    bad = -1
    if nbad > 0:
        for i in range(n):
            s = x[i, 0] + x[i, 1] + x[i, 2]
            if not (abs(s) < 1e300):
                bad = i
                break
    return nfar > 0, bad
