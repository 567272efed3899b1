"""Time integration and the compiled run loop (forces, integration, neighbour rebuilds).

Two schemes: semi-implicit (symplectic) Euler, the proposal's ``v += dt a; x += dt v``,
and velocity Verlet in the kick-drift-kick form LAMMPS uses for DEM (damping forces see
the half-step velocity). Fixed particles keep their (prescribed) velocity and move with it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .bonded import bonded_forces, user_to_internal
from .contact import pair_forces, wall_candidates, wall_forces, walls_moved
from .neighbor import (
    build_pairs,
    cell_index,
    counting_sort,
    grid_shape,
    permute_rows,
    transfer_history,
    wrap_periodic,
)
from .parallel import compute_forces_par, drift_par, kick_par, reverse_index
from .rod import advance_twist

EULER, VERLET = 0, 1
OK, NONFINITE = 0, 2


@njit(cache=True)
def _permute_1d(a, order):
    tmp = a.copy()
    for i in range(order.shape[0]):
        a[i] = tmp[order[i]]


@njit(cache=True)
def _exclusion_csr(excl, ids, n):
    """CSR (i -> sorted j > i) of excluded pairs given in user ids, in internal indices."""
    inv = np.empty(n, dtype=np.int64)
    for k in range(n):
        inv[ids[k]] = k
    m = excl.shape[0]
    es = np.zeros(n + 1, dtype=np.int64)
    a = np.empty(m, dtype=np.int64)
    b = np.empty(m, dtype=np.int64)
    for q in range(m):
        i = inv[excl[q, 0]]
        j = inv[excl[q, 1]]
        if i > j:
            i, j = j, i
        a[q] = i
        b[q] = j
        es[i + 1] += 1
    for i in range(n):
        es[i + 1] += es[i]
    fill = es[:-1].copy()
    ej = np.empty(m, dtype=np.int64)
    for q in range(m):
        ej[fill[a[q]]] = b[q]
        fill[a[q]] += 1
    return es, ej


@njit(cache=True)
def rebuild(x, v, w, f, t, fext, xref, rad, inv_m, inv_I, fixed, ids, whist, wrhist,
            start, nbr, hist, rhist, skin, period, box_lo, dim2, sort, excl, max_cells):
    """Rebuild the Verlet list (optionally sorting particles by cell) keeping history.

    ``whist``/``wrhist`` are the wall histories viewed as (n, 3 * n_walls). Returns the new
    (start, nbr, hist, rhist) arrays.
    """
    n = x.shape[0]
    wrap_periodic(x, period, box_lo)
    rmax = 0.0
    for i in range(n):
        if rad[i] > rmax:
            rmax = rad[i]
    lo, edge, counts = grid_shape(x, rmax, skin, period, box_lo, dim2, max_cells)
    ncell = counts[0] * counts[1] * counts[2]
    cell = cell_index(x, lo, edge, counts, period)
    order, cstart = counting_sort(cell, ncell)
    old_to_new = np.empty(n, dtype=np.int64)
    if sort:
        tmp = np.empty((n, 3))
        permute_rows(x, order, tmp)
        permute_rows(v, order, tmp)
        permute_rows(w, order, tmp)
        permute_rows(f, order, tmp)
        permute_rows(t, order, tmp)
        permute_rows(fext, order, tmp)
        permute_rows(xref, order, tmp)
        if whist.shape[1] > 0:
            tmpw = np.empty_like(whist)
            permute_rows(whist, order, tmpw)
            permute_rows(wrhist, order, tmpw)
        _permute_1d(rad, order)
        _permute_1d(inv_m, order)
        _permute_1d(inv_I, order)
        _permute_1d(fixed, order)
        _permute_1d(ids, order)
        _permute_1d(cell, order)
        for k in range(n):
            old_to_new[order[k]] = k
            order[k] = k  # members of each cell are now contiguous
    else:
        for k in range(n):
            old_to_new[k] = k
    es, ej = _exclusion_csr(excl, ids, n)
    cap = max(nbr.shape[0], 8)
    new_start = np.empty(n + 1, dtype=np.int64)
    new_nbr = np.empty(cap, dtype=np.int64)
    m = build_pairs(x, rad, skin, period, counts, cell, cstart, order, es, ej, new_start,
                    new_nbr)
    if m < 0:
        cap = int(-m * 1.25) + 8
        new_nbr = np.empty(cap, dtype=np.int64)
        m = build_pairs(x, rad, skin, period, counts, cell, cstart, order, es, ej,
                        new_start, new_nbr)
    new_hist = np.zeros((cap, 3))
    new_rhist = np.zeros((cap, 3))
    transfer_history(start, nbr, hist, rhist, old_to_new, new_start, new_nbr, new_hist,
                     new_rhist)
    for i in range(n):
        for c in range(3):
            xref[i, c] = x[i, c]
    return new_start, new_nbr, new_hist, new_rhist


@njit(cache=True)
def compute_forces(x, v, w, f, t, fext, rad, inv_m, fixed, start, nbr, hist, rhist, period,
                   wp, wn, wv, whist, wrhist, cp, wcp, dt, wmask):
    """f = external + contact forces, t = contact torques (walls: the ``wmask`` candidates,
    see :func:`contact.wall_candidates`)."""
    n = x.shape[0]
    for i in range(n):
        f[i, 0] = fext[i, 0]
        f[i, 1] = fext[i, 1]
        f[i, 2] = fext[i, 2]
        t[i, 0] = 0.0
        t[i, 1] = 0.0
        t[i, 2] = 0.0
    if start[x.shape[0]] > 0:
        pair_forces(x, v, w, rad, inv_m, start, nbr, hist, rhist, period, cp, dt, f, t)
    if wp.shape[0] > 0:
        wall_forces(x, v, w, rad, inv_m, fixed, wp, wn, wv, whist, wrhist, wcp, dt, f, t,
                    wmask)


@njit(cache=True)
def kick(v, w, f, t, inv_m, inv_I, fixed, g, h, dim2, vmax2):
    """v += h (f/m + g), w += h t/I for free particles.

    Returns the first particle whose state is non-finite or whose speed squared exceeds
    ``vmax2`` (a diverging simulation), or -1.
    """
    n = v.shape[0]
    bad = -1
    for i in range(n):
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
        if bad < 0 and not (abs(s) < 1e300 and vv <= vmax2):
            bad = i
    return bad


@njit(cache=True)
def drift(x, v, xref, h, half_skin2, dim2):
    """x += h v for all particles; returns (moved beyond half skin?, non-finite index)."""
    n = x.shape[0]
    far = False
    bad = -1
    for i in range(n):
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
            far = True
            if not (d2 < 1e300) and bad < 0:
                bad = i
    return far, bad


@njit(cache=True)
def _forces(parallel, x, v, w, f, t, fext, rad, inv_m, fixed, start, nbr, hist, rhist,
            period, wp, wn, wv, whist3, wrhist3, cp, wcp, dt, rstart, rk, pf, rows, wmask):
    if parallel:
        compute_forces_par(x, v, w, f, t, fext, rad, inv_m, fixed, start, nbr, hist, rhist,
                           period, wp, wn, wv, whist3, wrhist3, cp, wcp, dt, rstart, rk, pf,
                           rows, wmask)
    else:
        compute_forces(x, v, w, f, t, fext, rad, inv_m, fixed, start, nbr, hist, rhist,
                       period, wp, wn, wv, whist3, wrhist3, cp, wcp, dt, wmask)


@njit(cache=True)
def _kick(parallel, v, w, f, t, inv_m, inv_I, fixed, g, h, dim2, vmax2):
    if parallel:
        return kick_par(v, w, f, t, inv_m, inv_I, fixed, g, h, dim2, vmax2)
    return kick(v, w, f, t, inv_m, inv_I, fixed, g, h, dim2, vmax2)


@njit(cache=True)
def _drift(parallel, x, v, xref, h, half_skin2, dim2):
    if parallel:
        return drift_par(x, v, xref, h, half_skin2, dim2)
    return drift(x, v, xref, h, half_skin2, dim2)


@njit(cache=True)
def _aux(parallel, start, nbr, n):
    """Reverse index and scratch for the parallel force kernel (empty when serial)."""
    if parallel:
        rstart, rk = reverse_index(start, nbr, n)
        return rstart, rk, np.empty((nbr.shape[0], 6)), np.empty((n, 6))
    return (np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64), np.empty((0, 6)),
            np.empty((0, 6)))


@njit(cache=True)
def run_loop(nsteps, integrator, dim2, dt, g, x, v, w, f, t, fext, xref, rad, inv_m, inv_I,
             fixed, ids, whist, wrhist, start, nbr, hist, rhist, skin, period, box_lo, sort,
             excl, max_cells, wp, wn, wv, whist3, wrhist3, cp, wcp, need_rebuild,
             have_forces, parallel, bonded, bscal, vmax2):
    """Advance ``nsteps`` steps.

    Returns (status, steps done, internal index of the first non-finite particle or -1,
    number of rebuilds, need_rebuild, start, nbr, hist, rhist). ``whist``/``wrhist`` are
    (n, 3 n_walls) views of the (n, n_walls, 3) wall histories ``whist3``/``wrhist3``.
    ``bonded``/``bscal`` are the bonded tables (see :func:`bonded.bonded_forces`).
    """
    has_bonded = bscal[1] > 0.0
    has_rod = bonded[9].shape[0] > 0
    has_bonded = has_bonded or bonded[0].shape[0] > 0 or bonded[2].shape[0] > 0 \
        or bonded[4].shape[0] > 0 or bonded[6].shape[0] > 0 or has_rod \
        or bonded[13].shape[0] > 0
    half_skin2 = 0.25 * skin * skin
    nreb = 0
    bad = -1
    if need_rebuild:
        start, nbr, hist, rhist = rebuild(x, v, w, f, t, fext, xref, rad, inv_m, inv_I, fixed,
                                          ids, whist, wrhist, start, nbr, hist, rhist, skin,
                                          period, box_lo, dim2, sort, excl, max_cells)
        nreb += 1
        need_rebuild = False
    rstart, rk, pf, rows = _aux(parallel, start, nbr, x.shape[0])
    inv = user_to_internal(ids)
    # wall candidates (derived data, rebuilt here on every call: never part of the state)
    nw = wp.shape[0]
    wmask = np.zeros(x.shape[0], dtype=np.int64)
    wpref = wp.copy()
    walls_move = False
    for k in range(nw):
        if wv[k, 0] != 0.0 or wv[k, 1] != 0.0 or wv[k, 2] != 0.0:
            walls_move = True
    if nw > 0:
        wall_candidates(xref, rad, fixed, wp, wn, skin, wmask, whist3, wrhist3)
    if integrator == VERLET and not have_forces:
        # evaluate the forces of the current state without advancing the contact history
        # (the first in-loop evaluation advances it)
        h0 = hist.copy()
        r0 = rhist.copy()
        wh0 = whist3.copy()
        wr0 = wrhist3.copy()
        _forces(parallel, x, v, w, f, t, fext, rad, inv_m, fixed, start, nbr, hist, rhist,
                period, wp, wn, wv, whist3, wrhist3, cp, wcp, dt, rstart, rk, pf, rows, wmask)
        hist[:] = h0
        rhist[:] = r0
        whist3[:] = wh0
        wrhist3[:] = wr0
        if has_bonded:
            bonded_forces(x, v, f, inv_m, fixed, inv, bonded, bscal)
    for step in range(nsteps):
        if integrator == VERLET:
            bad = _kick(parallel, v, w, f, t, inv_m, inv_I, fixed, g, 0.5 * dt, dim2, vmax2)
            far, bad2 = _drift(parallel, x, v, xref, dt, half_skin2, dim2)
            if bad2 >= 0:
                bad = bad2
            if bad >= 0:
                return NONFINITE, step, bad, nreb, need_rebuild, start, nbr, hist, rhist
            for k in range(nw):
                for c in range(3):
                    wp[k, c] += dt * wv[k, c]
            if far:
                start, nbr, hist, rhist = rebuild(
                    x, v, w, f, t, fext, xref, rad, inv_m, inv_I, fixed, ids, whist, wrhist,
                    start, nbr, hist, rhist, skin, period, box_lo, dim2, sort, excl, max_cells)
                nreb += 1
                rstart, rk, pf, rows = _aux(parallel, start, nbr, x.shape[0])
                inv = user_to_internal(ids)
            if nw > 0 and (far or (walls_move and walls_moved(wp, wn, wpref, 0.5 * skin))):
                wall_candidates(xref, rad, fixed, wp, wn, skin, wmask, whist3, wrhist3)
                wpref[:] = wp
            _forces(parallel, x, v, w, f, t, fext, rad, inv_m, fixed, start, nbr, hist, rhist,
                    period, wp, wn, wv, whist3, wrhist3, cp, wcp, dt, rstart, rk, pf, rows, wmask)
            if has_bonded:
                bonded_forces(x, v, f, inv_m, fixed, inv, bonded, bscal)
            bad = _kick(parallel, v, w, f, t, inv_m, inv_I, fixed, g, 0.5 * dt, dim2, vmax2)
            if bad >= 0:
                return NONFINITE, step, bad, nreb, need_rebuild, start, nbr, hist, rhist
            if has_rod:
                advance_twist(bonded[11], dt, bscal[1])
        else:
            _forces(parallel, x, v, w, f, t, fext, rad, inv_m, fixed, start, nbr, hist, rhist,
                    period, wp, wn, wv, whist3, wrhist3, cp, wcp, dt, rstart, rk, pf, rows, wmask)
            if has_bonded:
                bonded_forces(x, v, f, inv_m, fixed, inv, bonded, bscal)
            bad = _kick(parallel, v, w, f, t, inv_m, inv_I, fixed, g, dt, dim2, vmax2)
            far, bad2 = _drift(parallel, x, v, xref, dt, half_skin2, dim2)
            if bad2 >= 0 and bad < 0:
                bad = bad2
            if bad >= 0:
                return NONFINITE, step, bad, nreb, need_rebuild, start, nbr, hist, rhist
            if has_rod:
                advance_twist(bonded[11], dt, bscal[1])
            for k in range(nw):
                for c in range(3):
                    wp[k, c] += dt * wv[k, c]
            rebuilt = False
            if far:
                if step + 1 < nsteps:
                    start, nbr, hist, rhist = rebuild(
                        x, v, w, f, t, fext, xref, rad, inv_m, inv_I, fixed, ids, whist,
                        wrhist, start, nbr, hist, rhist, skin, period, box_lo, dim2, sort,
                        excl, max_cells)
                    nreb += 1
                    rstart, rk, pf, rows = _aux(parallel, start, nbr, x.shape[0])
                    inv = user_to_internal(ids)
                    rebuilt = True
                else:
                    # the next call rebuilds, then marks the walls: a marking from xref
                    # now, with particles already past half a skin, could be wrong
                    need_rebuild = True
            if nw > 0 and (rebuilt or (not far and walls_move
                                       and walls_moved(wp, wn, wpref, 0.5 * skin))):
                wall_candidates(xref, rad, fixed, wp, wn, skin, wmask, whist3, wrhist3)
                wpref[:] = wp
    return OK, nsteps, bad, nreb, need_rebuild, start, nbr, hist, rhist
