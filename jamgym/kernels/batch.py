"""Many independent worlds advanced in one call, in parallel over worlds.

Each world runs the serial :func:`integrate.run_loop` on its own arrays (one thread per
world), so a batched world follows exactly the trajectory it would follow alone. The
per-world arrays come in as Numba typed lists (one list per ``run_loop`` argument) and the
per-world scalars as 1-D arrays.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .integrate import OK, run_loop


@njit(cache=True, parallel=True)
def run_batch(chunks, pressure, integ, dim2, dt, g, x, v, w, f, t, fext, xref, rad, inv_m,
              inv_I, fixed, ids, whist, wrhist, start, nbr, hist, rhist, skin, period, box_lo,
              sort, excl, max_cells, wp, wn, wv, whist3, wrhist3, cp, wcp, need, have, b0, b1,
              b2, b3, b4, b5, b6, b7, b8, b9, b10, b11, b12, b13, bscal, vmax2, out):
    """Advance world ``e`` by ``chunks[0] + chunks[1] + ...`` steps, for every ``e``.

    ``pressure`` is (n_worlds, n_chunks) or (n_worlds, 0): the bonded pressure
    (``bscal[e][0]``, Pa) set before each chunk. A world stops at its first non-finite step.
    ``out[e]`` receives (status, steps done, internal index of the bad particle or -1,
    rebuilds, need_rebuild, index of the chunk that failed or n_chunks); the neighbour
    tables ``start/nbr/hist/rhist[e]`` are replaced by the (possibly reallocated) new ones.
    """
    n_world = len(x)
    n_chunk = chunks.shape[0]
    for e0 in prange(n_world):
        e = np.int64(e0)
        st_e = start[e]
        nb_e = nbr[e]
        h_e = hist[e]
        rh_e = rhist[e]
        need_e = need[e]
        have_e = have[e]
        status = OK
        bad = -1
        done = 0
        nreb = 0
        failed = n_chunk
        bonded = (b0[e], b1[e], b2[e], b3[e], b4[e], b5[e], b6[e], b7[e], b8[e], b9[e], b10[e],
                  b11[e], b12[e], b13[e])
        for c in range(n_chunk):
            if pressure.shape[1] > 0:
                bscal[e][0] = pressure[e, c]
            st, dn, bd, nr, need_e, st_e, nb_e, h_e, rh_e = run_loop(
                chunks[c], integ[e], dim2[e], dt[e], g[e], x[e], v[e], w[e], f[e], t[e],
                fext[e], xref[e], rad[e], inv_m[e], inv_I[e], fixed[e], ids[e], whist[e],
                wrhist[e], st_e, nb_e, h_e, rh_e, skin[e], period[e], box_lo[e], sort[e],
                excl[e], max_cells[e], wp[e], wn[e], wv[e], whist3[e], wrhist3[e], cp[e],
                wcp[e], need_e, have_e, False, bonded, bscal[e], vmax2[e])
            have_e = True
            done += dn
            nreb += nr
            if st != OK:
                status = st
                bad = bd
                failed = c
                break
        start[e] = st_e
        nbr[e] = nb_e
        hist[e] = h_e
        rhist[e] = rh_e
        out[e, 0] = status
        out[e, 1] = done
        out[e, 2] = bad
        out[e, 3] = nreb
        out[e, 4] = 1 if need_e else 0
        out[e, 5] = failed
