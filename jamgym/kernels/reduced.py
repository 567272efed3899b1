"""Kernels of the planar reduced-order segment (:class:`jamgym.ReducedSegment`).

A chain of ``N`` nodes (node 0 fixed, the base tangent clamped as in the DEM core) with

- axial Kelvin-Voigt springs ``k (l - L0) + k tau_a dl/dt`` between neighbours,
- an elastoplastic hinge at nodes ``0 .. N-2`` (node 0's first edge is the clamp
  direction): discrete curvature ``kappa = 2 tan(phi/2) / lbar`` (the DEM's), moment
  ``M = EI_c kappa + sigma + tau_b (EI_c + EI_s) dkappa/dt``, the sleeve moment
  ``sigma = EI_s (kappa - kp)`` bounded by linear kinematic hardening
  ``|sigma - H q| <= M_y`` (return mapping; ``kp`` plastic curvature, ``q`` hardening
  back-curvature), and, below full vacuum, the fading of the hardening memory ``q -> 0``
  at a rate (1/s; the return mapping then lets the sleeve flow down to ``M_y``),
- mass-proportional damping, gravity, a tip force and a tendon pulling the tip toward a
  fixed anchor with its tension (within ``TENDON_REG`` node spacings of the anchor, where
  the direction becomes singular, a linear spring of the same force at that distance).

Time stepping: the theta-method (``theta = 1`` implicit Euler, ``0.5`` implicit midpoint)
on every force, solved by Newton's method with the consistent (elastoplastic) tangent and a
banded LU (half bandwidth 5) of the ``2 (N - 1)`` free coordinates, each update limited
to ``MAX_UPDATE`` node spacings, with a backtracking line search on the residual: the step
is not bound by the stiffness. Per step, with ``dX = x1 - x0``::

    m (dX - h v0) / h^2 - theta F(x0 + theta dX, dX / h) = 0,   v1 = (dX/h - (1-theta) v0)/theta

Inside the solve the return mapping acts at the curvature of ``x0 + theta dX`` from the
plastic state of the step's start (backward Euler for theta = 1); the plastic state is then
updated at the end-of-step curvature. Dashpots use ``(kappa(x1) - kappa(x0)) / h`` and
``(l(x1) - l(x0)) / h``. A step whose Newton solve fails is retried as up to
``2^MAX_SPLIT`` sub-steps.

Arrays: ``x``, ``v`` (N, 2) m, m/s; ``kp``, ``q`` (N-1,) 1/m; ``st`` (2,): the axial
shortening strain and the largest shortening strain so far (the compaction memory: the
strain relaxes toward ``max(eps(v), compaction * largest)``); ``mass`` (N,) kg (the payload
included; the added mass ``par[P_ADDED]`` per node, half at the tip, is inertial only);
``lbar`` (N-1,) m; ``par`` the float64 parameter vector (``P_*`` columns).

The sleeve's confinement, in parallel with core and elastoplastic sleeve at every hinge:
a stateless elastic moment that saturates, ``M_c tanh(EI_B kappa / M_c)`` (stiffness
``EI_B = par[P_EIB]`` at small curvature, at most ``M_c = par[P_MC]``; ``inf``: linear),
:func:`confinement`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

(P_DT, P_THETA, P_EIC, P_EIS, P_H, P_MY, P_KAX, P_DX, P_TAUB, P_TAUA, P_ALPHA, P_GX, P_GY,
 P_FX, P_FY, P_T, P_AX, P_AY, P_CX, P_CY, P_RELAX, P_EPS, P_EPSRATE, P_TOL, P_VMAX,
 P_MAXIT, P_COMPACT, P_ADDED, P_EIB, P_MC) = range(30)
N_PAR = 30

OK, NONFINITE, NO_CONVERGENCE = 0, 1, 2
BW = 5  # half bandwidth of the Jacobian in coordinates (a hinge couples 3 nodes)
#: within this many node spacings of its anchor the tendon acts as a linear spring
TENDON_REG = 0.5
#: largest Newton update of a node per iteration, in node spacings (a step limiter)
MAX_UPDATE = 0.25
#: a step whose Newton solve fails is retried as up to 2^MAX_SPLIT sub-steps
MAX_SPLIT = 4


@njit(cache=True)
def confinement(kn, eib, mc):
    """The confinement's moment magnitude at the curvature magnitude ``kn >= 0`` (1/m):
    ``(M, M / kn, dM/dkn)`` in (N m, N m^2, N m^2), ``M = mc tanh(eib kn / mc)`` (``mc``
    infinite: ``eib kn``)."""
    if eib == 0.0:
        return 0.0, 0.0, 0.0
    if not mc < math.inf:
        return eib * kn, eib, eib
    x = eib * kn / mc
    t = math.tanh(x)
    sec = eib if x < 1e-8 else mc * t / kn
    return mc * t, sec, eib * (1.0 - t * t)


@njit(cache=True)
def confinement_energy(kn, eib, mc):
    """Energy per unit length of the confinement at the curvature magnitude ``kn``, J/m:
    ``(mc^2 / eib) log cosh(eib kn / mc)`` (``mc`` infinite: ``eib kn^2 / 2``)."""
    if eib == 0.0:
        return 0.0
    if not mc < math.inf:
        return 0.5 * eib * kn * kn
    x = eib * kn / mc
    if x < 1e-2:  # the series: log cosh x = x^2/2 - x^4/12 + x^6/45 - ...
        x2 = x * x
        lc = x2 * (0.5 - x2 * (1.0 / 12.0 - x2 / 45.0))
    else:
        lc = x + math.log1p(math.exp(-2.0 * x)) - math.log(2.0)
    return mc * mc / eib * lc


@njit(cache=True)
def inertial_mass(par, mass, j):
    """Inertial mass of node ``j``, kg: its mass and the added mass (half at the tip)."""
    added = par[P_ADDED] if j < mass.shape[0] - 1 else 0.5 * par[P_ADDED]
    return mass[j] + added


@njit(cache=True)
def return_map(kappa, kp, q, eis, hard, my):
    """Sleeve return mapping at curvature ``kappa`` (1/m) from the plastic state
    ``(kp, q)``: returns (sigma N m, tangent dsigma/dkappa N m^2, new kp, new q).

    Linear kinematic hardening: elastic while ``|EI_s (kappa - kp) - H q| <= M_y``; beyond,
    ``kp`` and ``q`` grow by ``(|xi| - M_y) / (EI_s + H)`` along ``sign(xi)``."""
    sig = eis * (kappa - kp)
    xi = sig - hard * q
    f = abs(xi) - my
    den = eis + hard
    if f > 0.0 and den > 0.0:
        dg = f / den
        s = 1.0 if xi > 0.0 else -1.0
        kp2 = kp + dg * s
        q2 = q + dg * s
        return eis * (kappa - kp2), eis * hard / den, kp2, q2
    return sig, eis, kp, q


@njit(cache=True)
def hinge_angle(x, i, cx, cy):
    """tan(phi/2) and the edge vectors (e1, e2) of the hinge at node ``i``."""
    if i == 0:
        e1x = cx
        e1y = cy
    else:
        e1x = x[i, 0] - x[i - 1, 0]
        e1y = x[i, 1] - x[i - 1, 1]
    e2x = x[i + 1, 0] - x[i, 0]
    e2y = x[i + 1, 1] - x[i, 1]
    cross = e1x * e2y - e1y * e2x
    dot = e1x * e2x + e1y * e2y
    t = cross / (math.sqrt((e1x * e1x + e1y * e1y) * (e2x * e2x + e2y * e2y)) + dot)
    return t, e1x, e1y, e2x, e2y


@njit(cache=True)
def curvatures(x, lbar, cx, cy, out):
    """Discrete curvature ``2 tan(phi/2) / lbar`` (1/m) of every hinge into ``out``."""
    for i in range(lbar.shape[0]):
        t, _, _, _, _ = hinge_angle(x, i, cx, cy)
        out[i] = 2.0 * t / lbar[i]


@njit(cache=True)
def _band_add(A, r, c, val):
    if r >= 0 and c >= 0:
        A[r, BW + c - r] += val


@njit(cache=True)
def band_solve_w(A, b, bw):
    """Solve the banded system of half bandwidth ``bw`` in place (LU without pivoting;
    ``A[i, bw + j - i]`` holds entry (i, j)); ``b`` becomes the solution. Returns False on
    a zero pivot. (Shared with the 3D kernel.)"""
    n = b.shape[0]
    for k in range(n):
        piv = A[k, bw]
        if piv == 0.0 or not math.isfinite(piv):
            return False
        for i in range(k + 1, min(n, k + bw + 1)):
            lik = A[i, bw + k - i] / piv
            if lik != 0.0:
                for j in range(k, min(n, k + bw + 1)):
                    A[i, bw + j - i] -= lik * A[k, bw + j - k]
                b[i] -= lik * b[k]
    for k in range(n - 1, -1, -1):
        s = b[k]
        for j in range(k + 1, min(n, k + bw + 1)):
            s -= A[k, bw + j - k] * b[j]
        b[k] = s / A[k, bw]
    return True


@njit(cache=True)
def band_solve(A, b):
    """:func:`band_solve_w` at this kernel's half bandwidth ``BW``."""
    return band_solve_w(A, b, BW)


@njit(cache=True)
def _assemble(par, h, mass, lbar, x0, v0, dX, kp0, q0, kap0, len0, L0, xt, x1, A, R):
    """Residual ``R`` and banded Jacobian ``A`` of the theta-step at the increment ``dX``
    (step ``h``, s; axial rest length ``L0``, m)."""
    nn = x0.shape[0]
    th = par[P_THETA]
    eic = par[P_EIC]
    eib = par[P_EIB]
    mc = par[P_MC]
    eis = par[P_EIS]
    hard = par[P_H]
    my = par[P_MY]
    k = par[P_KAX]
    taub = par[P_TAUB]
    taua = par[P_TAUA]
    alpha = par[P_ALPHA]
    cx = par[P_CX]
    cy = par[P_CY]
    A[:, :] = 0.0
    for j in range(nn):
        for d in range(2):
            xt[j, d] = x0[j, d] + th * dX[j, d]
            x1[j, d] = x0[j, d] + dX[j, d]
    # inertia (with the added mass: inertial, weightless), mass damping, gravity
    for j in range(1, nn):
        m = mass[j]
        mi = inertial_mass(par, mass, j)
        for d in range(2):
            r = 2 * (j - 1) + d
            g = par[P_GX] if d == 0 else par[P_GY]
            R[r] = mi * (dX[j, d] - h * v0[j, d]) / (h * h) \
                + th * (alpha * m * dX[j, d] / h - m * g)
            A[r, BW] += mi / (h * h) + th * alpha * m / h
    # tip force
    R[2 * (nn - 2)] -= th * par[P_FX]
    R[2 * (nn - 2) + 1] -= th * par[P_FY]
    # tendon toward the anchor
    T = par[P_T]
    if T != 0.0:
        dx = par[P_AX] - xt[nn - 1, 0]
        dy = par[P_AY] - xt[nn - 1, 1]
        rr = math.sqrt(dx * dx + dy * dy)
        rreg = TENDON_REG * par[P_DX]
        r0 = 2 * (nn - 2)
        if rr > rreg:
            ux = dx / rr
            uy = dy / rr
            R[r0] -= th * T * ux
            R[r0 + 1] -= th * T * uy
            c = th * th * T / rr
            _band_add(A, r0, r0, c * (1.0 - ux * ux))
            _band_add(A, r0, r0 + 1, -c * ux * uy)
            _band_add(A, r0 + 1, r0, -c * ux * uy)
            _band_add(A, r0 + 1, r0 + 1, c * (1.0 - uy * uy))
        else:  # the tip at the anchor: a linear spring T / rreg (no singular direction)
            c = T / rreg
            R[r0] -= th * c * dx
            R[r0 + 1] -= th * c * dy
            _band_add(A, r0, r0, th * th * c)
            _band_add(A, r0 + 1, r0 + 1, th * th * c)
    # axial Kelvin-Voigt springs, edge e = (e, e + 1)
    for e in range(nn - 1):
        dx = xt[e + 1, 0] - xt[e, 0]
        dy = xt[e + 1, 1] - xt[e, 1]
        ln = math.sqrt(dx * dx + dy * dy)
        ux = dx / ln
        uy = dy / ln
        l1x = x1[e + 1, 0] - x1[e, 0]
        l1y = x1[e + 1, 1] - x1[e, 1]
        l1 = math.sqrt(l1x * l1x + l1y * l1y)
        f = k * (ln - L0) + k * taua * (l1 - len0[e]) / h
        ri = 2 * (e - 1)  # node e (fixed when e == 0)
        rj = 2 * e
        if e > 0:
            R[ri] -= th * f * ux
            R[ri + 1] -= th * f * uy
        R[rj] += th * f * ux
        R[rj + 1] += th * f * uy
        a = th * (th * k + k * taua / h)
        gterm = th * th * max(f, 0.0) / ln
        kxx = a * ux * ux + gterm * (1.0 - ux * ux)
        kxy = a * ux * uy - gterm * ux * uy
        kyy = a * uy * uy + gterm * (1.0 - uy * uy)
        for p in range(2):
            rp = ri if p == 0 else rj
            if p == 0 and e == 0:
                continue
            for s in range(2):
                rs = ri if s == 0 else rj
                if s == 0 and e == 0:
                    continue
                sg = 1.0 if p == s else -1.0
                _band_add(A, rp, rs, sg * kxx)
                _band_add(A, rp, rs + 1, sg * kxy)
                _band_add(A, rp + 1, rs, sg * kxy)
                _band_add(A, rp + 1, rs + 1, sg * kyy)
    # elastoplastic hinges
    gr = np.empty(6)
    hs = np.empty((6, 6))
    rows = np.empty(3, dtype=np.int64)
    for i in range(nn - 1):
        lb = lbar[i]
        t, e1x, e1y, e2x, e2y = hinge_angle(xt, i, cx, cy)
        kap = 2.0 * t / lb
        t1, _, _, _, _ = hinge_angle(x1, i, cx, cy)
        kap1 = 2.0 * t1 / lb
        sig, tang, _, _ = return_map(kap, kp0[i], q0[i], eis, hard, my)
        _, csec, ctan = confinement(abs(kap), eib, mc)
        M = (eic + csec) * kap + sig + taub * (eic + eib + eis) * (kap1 - kap0[i]) / h
        hp = 1.0 + t * t
        hpp = t * hp
        clamp = i == 0
        l1s = e1x * e1x + e1y * e1y
        l2s = e2x * e2x + e2y * e2y
        g1x = -e1y / l1s
        g1y = e1x / l1s
        g2x = -e2y / l2s
        g2y = e2x / l2s
        if clamp:
            g1x = 0.0
            g1y = 0.0
        # dphi/dx for nodes a, b, c
        gr[0] = g1x
        gr[1] = g1y
        gr[2] = -g1x - g2x
        gr[3] = -g1y - g2y
        gr[4] = g2x
        gr[5] = g2y
        # Hessian of phi: -S1 S1^T (x) H(e1) + S2 S2^T (x) H(e2), H(e) of atan2(ey, ex)
        hs[:, :] = 0.0
        r4 = l2s * l2s
        h2xx = 2.0 * e2x * e2y / r4
        h2xy = (e2y * e2y - e2x * e2x) / r4
        for p in range(3):
            s2p = 0.0 if p == 0 else (-1.0 if p == 1 else 1.0)
            for s in range(3):
                s2s = 0.0 if s == 0 else (-1.0 if s == 1 else 1.0)
                c = s2p * s2s
                hs[2 * p, 2 * s] += c * h2xx
                hs[2 * p, 2 * s + 1] += c * h2xy
                hs[2 * p + 1, 2 * s] += c * h2xy
                hs[2 * p + 1, 2 * s + 1] -= c * h2xx
        if not clamp:
            r4 = l1s * l1s
            h1xx = 2.0 * e1x * e1y / r4
            h1xy = (e1y * e1y - e1x * e1x) / r4
            for p in range(2):
                s1p = -1.0 if p == 0 else 1.0
                for s in range(2):
                    c = -s1p * (-1.0 if s == 0 else 1.0)
                    hs[2 * p, 2 * s] += c * h1xx
                    hs[2 * p, 2 * s + 1] += c * h1xy
                    hs[2 * p + 1, 2 * s] += c * h1xy
                    hs[2 * p + 1, 2 * s + 1] -= c * h1xx
        for p in range(3):
            node = i - 1 + p
            rows[p] = 2 * (node - 1) if node >= 1 else -1
        mh = M * hp
        cgg = th * th * ((eic + ctan + tang) * hp * hp / lb + M * hpp) \
            + th * taub * (eic + eib + eis) * hp * hp / (h * lb)
        cgh = th * th * mh
        for p in range(3):
            rp = rows[p]
            if rp < 0:
                continue
            for d in range(2):
                R[rp + d] += th * mh * gr[2 * p + d]
            for s in range(3):
                rs = rows[s]
                if rs < 0:
                    continue
                for d in range(2):
                    for d2 in range(2):
                        a = 2 * p + d
                        b = 2 * s + d2
                        _band_add(A, rp + d, rs + d2, cgg * gr[a] * gr[b] + cgh * hs[a, b])


@njit(cache=True)
def theta_step(h, par, mass, lbar, x, v, kp, q, st, dX, trial, xt, x1, A, R, rhs, kap0, len0,
               kpr, qr):
    """One theta-step of ``h`` seconds in place (the other arrays are work space). Returns
    (status, node or -1); on failure ``x, v, kp, q, st`` are unchanged."""
    nn = x.shape[0]
    nh = nn - 1
    ndof = 2 * (nn - 1)
    th = par[P_THETA]
    cx = par[P_CX]
    cy = par[P_CY]
    tol = par[P_TOL]
    maxit = int(par[P_MAXIT])
    cap = MAX_UPDATE * par[P_DX]
    relax = par[P_RELAX]
    decay = math.exp(-relax * h)
    eps_target = par[P_EPS]
    # compaction: a fraction of the largest shortening so far stays after venting
    kept = par[P_COMPACT] * st[1]
    if kept > eps_target:
        eps_target = kept
    # shortening lag and fading hardening memory (exact exponentials over the step)
    eps_state = eps_target + (st[0] - eps_target) * math.exp(-par[P_EPSRATE] * h)
    L0 = par[P_DX] * (1.0 - eps_state)
    curvatures(x, lbar, cx, cy, kap0)
    for i in range(nh):
        kpr[i] = kp[i]
        qr[i] = q[i] * decay if relax > 0.0 else q[i]
    for e in range(nh):
        dx = x[e + 1, 0] - x[e, 0]
        dy = x[e + 1, 1] - x[e, 1]
        len0[e] = math.sqrt(dx * dx + dy * dy)
    for j in range(nn):
        dX[j, 0] = h * v[j, 0] if j > 0 else 0.0
        dX[j, 1] = h * v[j, 1] if j > 0 else 0.0
    converged = False
    _assemble(par, h, mass, lbar, x, v, dX, kpr, qr, kap0, len0, L0, xt, x1, A, R)
    n0 = 0.0
    for r in range(ndof):
        n0 += R[r] * R[r]
    for _ in range(maxit):
        for r in range(ndof):
            rhs[r] = -R[r]
        if not band_solve(A, rhs):
            break
        big = 0.0
        for r in range(ndof):
            if not abs(rhs[r]) <= big:  # also catches NaN
                big = abs(rhs[r]) if math.isfinite(rhs[r]) else math.inf
        if not math.isfinite(big):
            break
        if big <= tol:
            for j in range(1, nn):
                for d in range(2):
                    dX[j, d] += rhs[2 * (j - 1) + d]
            converged = True
            break
        # backtracking on |R|^2 (the elastoplastic residual has kinks where Newton could
        # cycle), each update at most ``cap`` per coordinate
        s = 1.0 if big <= cap else cap / big
        n1 = n0
        for _ls in range(12):
            for j in range(1, nn):
                for d in range(2):
                    trial[j, d] = dX[j, d] + s * rhs[2 * (j - 1) + d]
            _assemble(par, h, mass, lbar, x, v, trial, kpr, qr, kap0, len0, L0, xt, x1, A, R)
            n1 = 0.0
            for r in range(ndof):
                n1 += R[r] * R[r]
            if n1 <= (1.0 - 1e-4 * s) * n0 or not math.isfinite(n1):
                break
            s *= 0.5
        for j in range(1, nn):
            dX[j, 0] = trial[j, 0]
            dX[j, 1] = trial[j, 1]
        n0 = n1
        if not math.isfinite(n0):
            break
    if not converged:
        return NO_CONVERGENCE, -1
    vmax = par[P_VMAX]
    for j in range(1, nn):
        for d in range(2):
            vn = (dX[j, d] / h - (1.0 - th) * v[j, d]) / th
            if not (abs(vn) <= vmax and math.isfinite(dX[j, d])):
                return NONFINITE, j
    st[0] = eps_state
    if eps_state > st[1]:
        st[1] = eps_state
    for j in range(1, nn):
        for d in range(2):
            v[j, d] = (dX[j, d] / h - (1.0 - th) * v[j, d]) / th
            x[j, d] = x[j, d] + dX[j, d]
    # plastic update at the end-of-step curvature
    eis = par[P_EIS]
    hard = par[P_H]
    my = par[P_MY]
    for i in range(nh):
        t, _, _, _, _ = hinge_angle(x, i, cx, cy)
        _, _, kpn, qn = return_map(2.0 * t / lbar[i], kpr[i], qr[i], eis, hard, my)
        kp[i] = kpn
        q[i] = qn
    return OK, -1


@njit(cache=True)
def run_reduced(n_steps, par, mass, lbar, x, v, kp, q, st, stats):
    """Advance ``n_steps`` steps of ``par[P_DT]`` in place. A step whose Newton solve does
    not converge (in ``par[P_MAXIT]`` iterations to ``par[P_TOL]`` m) is retried as 2, 4,
    ... ``2^MAX_SPLIT`` equal sub-steps (``stats[0]`` counts the steps split so). Returns
    (status, steps done, node or -1): a failed step (non-finite, faster than
    ``par[P_VMAX]`` m/s, or not converged even split) leaves the arrays at the last good
    step."""
    nn = x.shape[0]
    nh = nn - 1
    ndof = 2 * (nn - 1)
    h = par[P_DT]
    dX = np.zeros((nn, 2))
    trial = np.zeros((nn, 2))
    xt = np.empty((nn, 2))
    x1 = np.empty((nn, 2))
    A = np.empty((ndof, 2 * BW + 1))
    R = np.empty(ndof)
    rhs = np.empty(ndof)
    kap0 = np.empty(nh)
    len0 = np.empty(nh)
    kpr = np.empty(nh)
    qr = np.empty(nh)
    bx = np.empty((nn, 2))
    bv = np.empty((nn, 2))
    bkp = np.empty(nh)
    bq = np.empty(nh)
    for step in range(n_steps):
        status, bad = theta_step(h, par, mass, lbar, x, v, kp, q, st, dX, trial, xt, x1, A,
                                 R, rhs, kap0, len0, kpr, qr)
        if status == NO_CONVERGENCE:
            bx[:, :] = x
            bv[:, :] = v
            bkp[:] = kp
            bq[:] = q
            bst = st[0]
            bst1 = st[1]
            for level in range(1, MAX_SPLIT + 1):
                nsub = 1 << level
                for _ in range(nsub):
                    status, bad = theta_step(h / nsub, par, mass, lbar, x, v, kp, q, st, dX,
                                             trial, xt, x1, A, R, rhs, kap0, len0, kpr, qr)
                    if status != OK:
                        break
                if status == OK:
                    stats[0] += 1
                    break
                x[:, :] = bx
                v[:, :] = bv
                kp[:] = bkp
                q[:] = bq
                st[0] = bst
                st[1] = bst1
        if status != OK:
            return status, step, bad
    return OK, n_steps, -1


@njit(cache=True)
def reduced_energy(par, mass, lbar, x, v, kp, q, st, out):
    """Energies (J) into ``out``: kinetic, axial, bending (core, confinement and sleeve
    elastic), hardening (``H q^2 lbar / 2``), gravity (``-m g.x``), load (``-F.x_tip + T
    |a - x_tip|``).
    """
    nn = x.shape[0]
    kin = 0.0
    grav = 0.0
    for j in range(nn):
        kin += 0.5 * inertial_mass(par, mass, j) * (v[j, 0] * v[j, 0] + v[j, 1] * v[j, 1])
        grav -= mass[j] * (par[P_GX] * x[j, 0] + par[P_GY] * x[j, 1])
    L0 = par[P_DX] * (1.0 - st[0])
    ax = 0.0
    for e in range(nn - 1):
        dx = x[e + 1, 0] - x[e, 0]
        dy = x[e + 1, 1] - x[e, 1]
        d = math.sqrt(dx * dx + dy * dy) - L0
        ax += 0.5 * par[P_KAX] * d * d
    bend = 0.0
    hardn = 0.0
    for i in range(nn - 1):
        t, _, _, _, _ = hinge_angle(x, i, par[P_CX], par[P_CY])
        kap = 2.0 * t / lbar[i]
        bend += 0.5 * lbar[i] * (par[P_EIC] * kap * kap + par[P_EIS] * (kap - kp[i]) ** 2) \
            + lbar[i] * confinement_energy(abs(kap), par[P_EIB], par[P_MC])
        hardn += 0.5 * lbar[i] * par[P_H] * q[i] * q[i]
    tx = x[nn - 1, 0]
    ty = x[nn - 1, 1]
    load = -(par[P_FX] * tx + par[P_FY] * ty)
    if par[P_T] != 0.0:
        r = math.sqrt((par[P_AX] - tx) ** 2 + (par[P_AY] - ty) ** 2)
        rreg = TENDON_REG * par[P_DX]
        load += par[P_T] * (r if r > rreg else 0.5 * (r * r / rreg + rreg))
    out[0] = kin
    out[1] = ax
    out[2] = bend
    out[3] = hardn
    out[4] = grav
    out[5] = load


@njit(cache=True, parallel=True)
def run_reduced_batch(n_steps, par, mass, lbar, x, v, kp, q, st, stats, out):
    """:func:`run_reduced` on every segment ``e`` of the typed lists, in parallel over
    segments (each on one thread: the same bits as alone); ``out[e]`` receives (status,
    steps done, node or -1)."""
    for e0 in prange(len(x)):
        e = np.int64(e0)
        status, done, bad = run_reduced(n_steps, par[e], mass[e], lbar[e], x[e], v[e], kp[e],
                                        q[e], st[e], stats[e])
        out[e, 0] = status
        out[e, 1] = done
        out[e, 2] = bad
