"""Kernels for packing generation: harmonic soft-sphere energy, FIRE minimisation, contacts.

Particles interact by the frictionless harmonic repulsion of O'Hern et al. (PRE 68, 011306,
2003), ``V = 1/2 (1 - r_ij / sigma_ij)^2`` for ``r_ij < sigma_ij = r_i + r_j`` (energy unit
eps = 1, unit masses). Positions are (n, 3) arrays whose z column stays zero in 2D. The box
``[lo, hi]`` is periodic on the axes with ``period[a] > 0``; region walls are selected by an
integer code with a flat parameter vector (see :func:`wall_forces`), so that new region
shapes only add a branch there. Neighbours come from a cell list with a Verlet skin, so one
force evaluation costs O(n).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .contact import min_image, pair_geometry
from .neighbor import _axis_cells, wrap_periodic

# Region wall codes understood by wall_forces.
WALLS_NONE, WALLS_BOX, WALLS_SHELL = 0, 1, 2
# fire_minimize stop reasons.
STOP_ZERO_ENERGY, STOP_OVERLAP, STOP_FORCE, STOP_MAX_ITER = 0, 1, 2, 3


@njit(cache=True)
def wrap(x, lo, period):
    """Wrap coordinates on periodic axes (``period[a] > 0``) into [lo, lo + period)."""
    wrap_periodic(x, period, lo)


@njit(cache=True)
def neighbor_list(x, rad, skin, lo, hi, period):
    """Half list (CSR ``start``/``nbr``, j > i) of pairs closer than r_i + r_j + skin.

    Cells of edge >= 2 r_max + skin tile ``[lo, hi]`` (particles outside are clamped into the
    edge cells, so walls may be soft); periodic axes use the minimum image. O(n).
    """
    n = x.shape[0]
    rmax = 0.0
    for i in range(n):
        if rad[i] > rmax:
            rmax = rad[i]
    cs = 2.0 * rmax + skin
    counts = np.ones(3, dtype=np.int64)
    edge = np.ones(3)
    for a in range(3):
        span = hi[a] - lo[a]
        if span > 0.0:
            counts[a] = max(int(span / cs), 1)
            edge[a] = span / counts[a]
    while counts[0] * counts[1] * counts[2] > 4 * n + 64:
        for a in range(3):
            if counts[a] > 1:
                counts[a] = max(counts[a] // 2, 1)
                edge[a] = (hi[a] - lo[a]) / counts[a]
    ncell = counts[0] * counts[1] * counts[2]
    cell = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = 0
        for a in range(3):
            k = int(math.floor((x[i, a] - lo[a]) / edge[a]))
            if period[a] > 0.0:
                k %= counts[a]
            elif k < 0:
                k = 0
            elif k >= counts[a]:
                k = counts[a] - 1
            c = c * counts[a] + k
        cell[i] = c
    cstart = np.zeros(ncell + 1, dtype=np.int64)
    for i in range(n):
        cstart[cell[i] + 1] += 1
    for c in range(ncell):
        cstart[c + 1] += cstart[c]
    fill = cstart[:-1].copy()
    members = np.empty(n, dtype=np.int64)
    for i in range(n):
        members[fill[cell[i]]] = i
        fill[cell[i]] += 1

    start = np.empty(n + 1, dtype=np.int64)
    cap = 16 * n + 16
    nbr = np.empty(cap, dtype=np.int64)
    ox = np.empty(3, dtype=np.int64)
    oy = np.empty(3, dtype=np.int64)
    oz = np.empty(3, dtype=np.int64)
    nx_, ny_, nz_ = counts[0], counts[1], counts[2]
    px, py, pz = period[0], period[1], period[2]
    m = 0
    for i in range(n):
        start[i] = m
        c = cell[i]
        cz = c % nz_
        cy = (c // nz_) % ny_
        cx = c // (nz_ * ny_)
        nox = _axis_cells(cx, nx_, px > 0.0, ox)
        noy = _axis_cells(cy, ny_, py > 0.0, oy)
        noz = _axis_cells(cz, nz_, pz > 0.0, oz)
        for a in range(nox):
            for b in range(noy):
                for d in range(noz):
                    cc = (ox[a] * ny_ + oy[b]) * nz_ + oz[d]
                    for p in range(cstart[cc], cstart[cc + 1]):
                        j = members[p]
                        if j <= i:
                            continue
                        d2 = pair_geometry(x, i, j, period)[3]
                        cut = rad[i] + rad[j] + skin
                        if d2 < cut * cut:
                            if m == cap:
                                grown = np.empty(2 * cap, dtype=np.int64)
                                grown[:cap] = nbr
                                nbr = grown
                                cap *= 2
                            nbr[m] = j
                            m += 1
    start[n] = m
    return start, nbr[:m]


@njit(cache=True)
def pair_forces(x, rad, period, start, nbr, f):
    """Harmonic pair forces (added to ``f``); returns (energy, max overlap / sigma_ij)."""
    px, py, pz = period[0], period[1], period[2]
    e = 0.0
    omax = 0.0
    for i in range(x.shape[0]):
        xi0 = x[i, 0]
        xi1 = x[i, 1]
        xi2 = x[i, 2]
        ri = rad[i]
        fx = 0.0
        fy = 0.0
        fz = 0.0
        for k in range(start[i], start[i + 1]):
            j = nbr[k]
            dx, dy, dz = min_image(x[j, 0] - xi0, x[j, 1] - xi1, x[j, 2] - xi2, px, py, pz)
            s = ri + rad[j]
            r2 = dx * dx + dy * dy + dz * dz
            if r2 >= s * s:
                continue
            r = math.sqrt(r2)
            if r < 1e-12 * s:  # coincident centres: push apart along x
                dx = 1e-12 * s
                dy = 0.0
                dz = 0.0
                r = dx
            ov = (s - r) / s
            e += 0.5 * ov * ov
            if ov > omax:
                omax = ov
            g = ov / (s * r)  # |F| / r, |F| = (1 - r/s) / s
            fx -= g * dx
            fy -= g * dy
            fz -= g * dz
            f[j, 0] += g * dx
            f[j, 1] += g * dy
            f[j, 2] += g * dz
        f[i, 0] += fx
        f[i, 1] += fy
        f[i, 2] += fz
    return e, omax


@njit(cache=True)
def wall_forces(x, rad, code, wp, f):
    """Region wall forces (added to ``f``); returns (energy, max wall overlap / r_i).

    ``code`` WALLS_NONE: no walls. WALLS_BOX: plane walls at ``wp[0:3]`` (lo) and
    ``wp[3:6]`` (hi) on the axes with ``wp[6 + a] > 0``. WALLS_SHELL: the cylindrical shell
    around the x axis between radii ``wp[2]`` and ``wp[3]``, closed by end planes at
    ``x = wp[0]`` and ``x = wp[1]``. A particle of radius r at distance h < r from a wall
    has ``V = 1/2 ((r - h) / 2r)^2`` (the contact law with its mirror image of equal size,
    per wall).
    """
    e = 0.0
    omax = 0.0
    if code == WALLS_SHELL:
        for i in range(x.shape[0]):
            r = rad[i]
            inv = 1.0 / (2.0 * r)
            rho = math.sqrt(x[i, 1] * x[i, 1] + x[i, 2] * x[i, 2])
            ey = x[i, 1] / rho if rho > 0.0 else 1.0
            ez = x[i, 2] / rho if rho > 0.0 else 0.0
            # (overlap, direction of the push): two end planes, inner and outer cylinder
            for w in range(4):
                if w == 0:
                    d = r - (x[i, 0] - wp[0])
                elif w == 1:
                    d = r - (wp[1] - x[i, 0])
                elif w == 2:
                    d = r - (rho - wp[2])
                else:
                    d = r - (wp[3] - rho)
                if d <= 0.0:
                    continue
                ov = d * inv
                e += 0.5 * ov * ov
                g = ov * inv
                if w == 0:
                    f[i, 0] += g
                elif w == 1:
                    f[i, 0] -= g
                elif w == 2:
                    f[i, 1] += g * ey
                    f[i, 2] += g * ez
                else:
                    f[i, 1] -= g * ey
                    f[i, 2] -= g * ez
                if d / r > omax:
                    omax = d / r
    if code == WALLS_BOX:
        for i in range(x.shape[0]):
            r = rad[i]
            inv = 1.0 / (2.0 * r)
            for a in range(3):
                if wp[6 + a] <= 0.0:
                    continue
                d = r - (x[i, a] - wp[a])
                if d > 0.0:
                    ov = d * inv
                    e += 0.5 * ov * ov
                    f[i, a] += ov * inv
                    if d / r > omax:
                        omax = d / r
                d = r - (wp[3 + a] - x[i, a])
                if d > 0.0:
                    ov = d * inv
                    e += 0.5 * ov * ov
                    f[i, a] -= ov * inv
                    if d / r > omax:
                        omax = d / r
    return e, omax


@njit(cache=True)
def total_forces(x, rad, period, start, nbr, code, wp, f):
    """Zero ``f`` and fill it; returns (energy, max relative overlap, max |F|)."""
    f[:] = 0.0
    e, om = pair_forces(x, rad, period, start, nbr, f)
    ew, omw = wall_forces(x, rad, code, wp, f)
    fmax2 = 0.0
    for i in range(x.shape[0]):
        s = f[i, 0] * f[i, 0] + f[i, 1] * f[i, 1] + f[i, 2] * f[i, 2]
        if s > fmax2:
            fmax2 = s
    return e + ew, max(om, omw), math.sqrt(fmax2)


@njit(cache=True)
def fire_minimize(x, rad, lo, hi, period, code, wp, skin, dt_start, dt_max, dt_min,
                  energy_stop, overlap_stop, ftol, rtol, max_iter, n_delay, alpha0):
    """Minimise the energy over ``x`` (in place) with FIRE 2.0 (Guenole et al. 2020).

    Stops when the energy is <= ``energy_stop`` (STOP_ZERO_ENERGY), the largest relative
    overlap is <= ``overlap_stop`` (STOP_OVERLAP), the largest net force is <=
    ``max(ftol, rtol * sqrt(2 E / n))`` (STOP_FORCE: a force-balanced minimum; near a
    jammed minimum the net forces vanish relative to the contact forces ~ sqrt(2E/n), while
    an unjamming state keeps unbalanced forces of that size), or after ``max_iter``
    iterations (STOP_MAX_ITER). Returns (energy, max overlap, max |F|, iterations, reason).
    Semi-implicit Euler steps with unit masses, back-step on uphill motion, Verlet skin;
    ``alpha0`` is the initial velocity-mixing parameter, ``n_delay`` the number of downhill
    steps before the time step may grow.
    """
    n = x.shape[0]
    f = np.zeros((n, 3))
    v = np.zeros((n, 3))
    wrap(x, lo, period)
    xref = x.copy()
    start, nbr = neighbor_list(x, rad, skin, lo, hi, period)
    e, om, fm = total_forces(x, rad, period, start, nbr, code, wp, f)
    dt = dt_start
    alpha = alpha0
    npos = 0
    half2 = 0.25 * skin * skin
    it = 0
    reason = STOP_MAX_ITER
    while it < max_iter:
        if e <= energy_stop:
            reason = STOP_ZERO_ENERGY
            break
        if om <= overlap_stop:
            reason = STOP_OVERLAP
            break
        if fm <= max(ftol, rtol * math.sqrt(2.0 * e / n)):
            reason = STOP_FORCE
            break
        p = 0.0
        for i in range(n):
            p += f[i, 0] * v[i, 0] + f[i, 1] * v[i, 1] + f[i, 2] * v[i, 2]
        if p > 0.0:
            npos += 1
            if npos > n_delay:
                dt = min(dt * 1.1, dt_max)
                alpha *= 0.99
        else:
            npos = 0
            if it >= n_delay:
                dt = max(dt * 0.5, dt_min)
                alpha = alpha0
            for i in range(n):
                for a in range(3):
                    x[i, a] -= 0.5 * dt * v[i, a]
                    v[i, a] = 0.0
        for i in range(n):
            for a in range(3):
                v[i, a] += dt * f[i, a]
        if p > 0.0:
            vn = 0.0
            fn = 0.0
            for i in range(n):
                for a in range(3):
                    vn += v[i, a] * v[i, a]
                    fn += f[i, a] * f[i, a]
            if fn > 0.0:
                c = alpha * math.sqrt(vn / fn)
                for i in range(n):
                    for a in range(3):
                        v[i, a] = (1.0 - alpha) * v[i, a] + c * f[i, a]
        dmax2 = 0.0
        for i in range(n):
            d2 = 0.0
            for a in range(3):
                x[i, a] += dt * v[i, a]
                d = x[i, a] - xref[i, a]
                d2 += d * d
            if d2 > dmax2:
                dmax2 = d2
        if dmax2 > half2:
            wrap(x, lo, period)
            xref[:, :] = x
            start, nbr = neighbor_list(x, rad, skin, lo, hi, period)
        e, om, fm = total_forces(x, rad, period, start, nbr, code, wp, f)
        it += 1
    wrap(x, lo, period)
    return e, om, fm, it, reason


@njit(cache=True)
def contacts(x, rad, lo, hi, period, code, wp):
    """Overlapping pairs and walls of a configuration.

    Returns (pairs (m, 2), overlaps / sigma_ij (m,), wall contacts per particle (n,),
    max relative overlap incl. walls, virial sum_ij F_ij r_ij over pairs).
    """
    n = x.shape[0]
    start, nbr = neighbor_list(x, rad, 0.0, lo, hi, period)
    m = start[n]
    pairs = np.empty((m, 2), dtype=np.int64)
    ov = np.empty(m)
    k = 0
    omax = 0.0
    virial = 0.0
    for i in range(n):
        for q in range(start[i], start[i + 1]):
            j = nbr[q]
            s = rad[i] + rad[j]
            r = math.sqrt(pair_geometry(x, i, j, period)[3])
            if r >= s:
                continue
            pairs[k, 0] = i
            pairs[k, 1] = j
            ov[k] = (s - r) / s
            omax = max(omax, ov[k])
            virial += ov[k] / s * r
            k += 1
    nwall = np.zeros(n, dtype=np.int64)
    if code == WALLS_SHELL:
        for i in range(n):
            rho = math.sqrt(x[i, 1] * x[i, 1] + x[i, 2] * x[i, 2])
            for d in (rad[i] - (x[i, 0] - wp[0]), rad[i] - (wp[1] - x[i, 0]),
                      rad[i] - (rho - wp[2]), rad[i] - (wp[3] - rho)):
                if d > 0.0:
                    nwall[i] += 1
                    omax = max(omax, d / rad[i])
    if code == WALLS_BOX:
        for i in range(n):
            for a in range(3):
                if wp[6 + a] <= 0.0:
                    continue
                for d in (rad[i] - (x[i, a] - wp[a]), rad[i] - (wp[3 + a] - x[i, a])):
                    if d > 0.0:
                        nwall[i] += 1
                        omax = max(omax, d / rad[i])
    return pairs[:k], ov[:k], nwall, omax, virial
