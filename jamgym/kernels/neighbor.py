"""Neighbour search: cell lists, spatial sorting and Verlet half lists with history transfer.

A rebuild bins particles into cells of edge >= the largest pair cutoff (2 r_max + skin),
optionally reorders all per-particle arrays by cell (memory locality), lists every pair
(i < j) closer than ``r_i + r_j + skin`` and carries the contact history of pairs that
were already listed over to the new list. Cost is linear in the particle count.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .contact import pair_geometry


@njit(cache=True)
def grid_shape(x, rmax, skin, period, box_lo, dim2, max_cells):
    """Cell grid (origin, cell edge per axis, cell counts) covering all particles."""
    n = x.shape[0]
    lo = np.zeros(3)
    edge = np.ones(3)
    counts = np.ones(3, dtype=np.int64)
    cs = 2.0 * rmax + skin
    span = np.zeros(3)
    for a in range(3):
        if dim2 and a == 2:
            lo[a] = 0.0
            span[a] = 0.0
            continue
        if period[a] > 0.0:
            lo[a] = box_lo[a]
            span[a] = period[a]
        else:
            mn = np.inf
            mx = -np.inf
            for i in range(n):
                xa = x[i, a]
                if not math.isfinite(xa):
                    continue
                if xa < mn:
                    mn = xa
                if xa > mx:
                    mx = xa
            if mn > mx:  # no (finite) particles
                mn = 0.0
                mx = 0.0
            lo[a] = mn
            span[a] = mx - mn
    # count cells in floating point: int(span / cs) and the product of the counts can
    # overflow int64 when particles are far apart (e.g. one flew away)
    while True:
        total = 1.0
        for a in range(3):
            if not (dim2 and a == 2):
                if period[a] > 0.0:
                    total *= max(np.floor(span[a] / cs), 1.0)
                else:
                    total *= np.floor(span[a] / cs) + 1.0
        if total <= max_cells:
            break
        cs *= 1.26
    for a in range(3):
        if dim2 and a == 2:
            counts[a] = 1
            edge[a] = 1.0
        elif period[a] > 0.0:
            counts[a] = max(int(span[a] / cs), 1)
            edge[a] = span[a] / counts[a]
        else:
            counts[a] = int(span[a] / cs) + 1
            edge[a] = cs
    return lo, edge, counts


@njit(cache=True)
def wrap_periodic(x, period, box_lo):
    """Wrap coordinates on periodic axes into [lo, lo + L)."""
    for a in range(3):
        p = period[a]
        if p > 0.0:
            for i in range(x.shape[0]):
                s = (x[i, a] - box_lo[a]) / p
                if s < 0.0 or s >= 1.0:
                    x[i, a] -= p * math.floor(s)


@njit(cache=True)
def cell_index(x, lo, edge, counts, period):
    """Flat cell index of every particle (clamped into the grid)."""
    n = x.shape[0]
    cell = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = 0
        for a in range(3):
            k = int(math.floor((x[i, a] - lo[a]) / edge[a]))
            if k < 0:
                k = 0 if period[a] <= 0.0 else k % counts[a]
            if k >= counts[a]:
                k = counts[a] - 1 if period[a] <= 0.0 else k % counts[a]
            c = c * counts[a] + k
        cell[i] = c
    return cell


@njit(cache=True)
def counting_sort(cell, ncell):
    """Stable permutation ``order`` sorting particles by cell, and the cell starts."""
    n = cell.shape[0]
    cstart = np.zeros(ncell + 1, dtype=np.int64)
    for i in range(n):
        cstart[cell[i] + 1] += 1
    for c in range(ncell):
        cstart[c + 1] += cstart[c]
    fill = cstart[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = cell[i]
        order[fill[c]] = i
        fill[c] += 1
    return order, cstart


@njit(cache=True)
def permute_rows(a, order, tmp):
    """In place ``a[:] = a[order]`` for a 2D array, using ``tmp`` (same shape) as scratch."""
    n = order.shape[0]
    m = a.shape[1]
    for i in range(n):
        o = order[i]
        for c in range(m):
            tmp[i, c] = a[o, c]
    for i in range(n):
        for c in range(m):
            a[i, c] = tmp[i, c]


@njit(cache=True)
def _axis_cells(c, n, periodic, out):
    if periodic:
        if n < 3:
            for k in range(n):
                out[k] = k
            return n
        out[0] = (c - 1) % n
        out[1] = c
        out[2] = (c + 1) % n
        return 3
    m = 0
    for k in range(c - 1, c + 2):
        if 0 <= k < n:
            out[m] = k
            m += 1
    return m


@njit(cache=True)
def build_pairs(x, rad, skin, period, counts, cell, cstart, members, excl_start, excl,
                start, nbr):
    """Fill the half list (CSR ``start``/``nbr``, j > i) of pairs within r_i + r_j + skin.

    ``members`` lists particle indices cell by cell (``cstart`` offsets). Pairs listed in
    the exclusion CSR (``excl_start``/``excl``, j > i, sorted) are skipped.
    Returns the pair count, or -(needed count) when ``nbr`` is too small.
    """
    n = x.shape[0]
    cap = nbr.shape[0]
    nx_ = counts[0]
    ny_ = counts[1]
    nz_ = counts[2]
    ox = np.empty(3, dtype=np.int64)
    oy = np.empty(3, dtype=np.int64)
    oz = np.empty(3, dtype=np.int64)
    m = 0
    for i in range(n):
        start[i] = m
        c = cell[i]
        cz = c % nz_
        cy = (c // nz_) % ny_
        cx = c // (nz_ * ny_)
        nox = _axis_cells(cx, nx_, period[0] > 0.0, ox)
        noy = _axis_cells(cy, ny_, period[1] > 0.0, oy)
        noz = _axis_cells(cz, nz_, period[2] > 0.0, oz)
        ri = rad[i]
        e0 = excl_start[i]
        e1 = excl_start[i + 1]
        for a in range(nox):
            for b in range(noy):
                for d in range(noz):
                    cc = (ox[a] * ny_ + oy[b]) * nz_ + oz[d]
                    for p in range(cstart[cc], cstart[cc + 1]):
                        j = members[p]
                        if j <= i:
                            continue
                        d2 = pair_geometry(x, i, j, period)[3]
                        cut = ri + rad[j] + skin
                        if d2 >= cut * cut:
                            continue
                        if e1 > e0:
                            skip = False
                            for q in range(e0, e1):
                                if excl[q] == j:
                                    skip = True
                                    break
                            if skip:
                                continue
                        if m < cap:
                            nbr[m] = j
                        m += 1
    start[n] = m
    if m > cap:
        return -m
    return m


@njit(cache=True)
def transfer_history(old_start, old_nbr, old_hist, old_rhist, old_to_new, start, nbr,
                     hist, rhist):
    """Copy the history of pairs present in both lists (old indices mapped by old_to_new).

    The new ``hist``/``rhist`` must be zeroed for the new pairs beforehand. A pair whose
    order flips (i > j after mapping) has its history negated.
    """
    n_old = old_start.shape[0] - 1
    for i in range(n_old):
        for k in range(old_start[i], old_start[i + 1]):
            if (old_hist[k, 0] == 0.0 and old_hist[k, 1] == 0.0 and old_hist[k, 2] == 0.0
                    and old_rhist[k, 0] == 0.0 and old_rhist[k, 1] == 0.0
                    and old_rhist[k, 2] == 0.0):
                continue
            a = old_to_new[i]
            b = old_to_new[old_nbr[k]]
            s = 1.0
            if a > b:
                a, b = b, a
                s = -1.0
            for q in range(start[a], start[a + 1]):
                if nbr[q] == b:
                    for c in range(3):
                        hist[q, c] = s * old_hist[k, c]
                        rhist[q, c] = s * old_rhist[k, c]
                    break
