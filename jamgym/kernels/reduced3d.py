"""Kernels of the 3D reduced-order segment (:class:`jamgym.ReducedSegment` with
``ReducedConfig(dim=3)``).

The planar kernel (:mod:`jamgym.kernels.reduced`) in space: a chain of ``N`` nodes (node 0
fixed, the first edge's direction clamped along the axis as the DEM core's) with

- axial Kelvin-Voigt springs ``k (l - L0) + k tau_a dl/dt`` between neighbours,
- an elastoplastic hinge at nodes ``0 .. N-2`` with the discrete curvature vector of the
  DEM's rod, ``kappa = kb / lbar`` with the curvature binormal
  ``kb = 2 e1 x e2 / (|e1| |e2| + e1 . e2)`` (``|kb| = 2 tan(phi/2)``, the planar
  kernel's curvature for a bend in a plane), the moment vector
  ``M = EI_c kappa + sigma + tau_b (EI_c + EI_s) dkappa/dt`` and the isotropic sleeve
  moment ``sigma = EI_s (kappa - kp)`` bounded by linear kinematic hardening
  ``|sigma - H q| <= M_y`` (radial return; ``kp`` plastic curvature, ``q`` back-curvature,
  3-vectors in the world frame), and the fading of ``q`` below full vacuum; in parallel
  the sleeve's confinement, ``M_c tanh(EI_B |kappa| / M_c)`` along ``kappa`` (the planar
  kernel's :func:`jamgym.kernels.reduced.confinement`),
- mass-proportional damping, gravity (on the true masses), a tip force, and any number of
  tendons, each pulling the tip toward its fixed anchor (a linear spring within
  ``TENDON_REG`` node spacings of it).

The chain has no material frame: it is torsion-free (the DEM core's twist, which only
tip torques and out-of-plane dynamics excite, is not modelled), and the plastic
curvature is kept in the world frame (exact for bends in a fixed plane; an approximation
when a locked bend is carried into another plane).

Inertia: ``mass_scaling`` times the true node masses (the payload included), plus the
added mass; weight and background damping use the true and the scaled mass as the DEM
does (``m_i = s m``, damping ``-rate m_i v``).

Time stepping: as the planar kernel (theta-method, Newton with a banded LU of the
``3 (N - 1)`` free coordinates, half bandwidth 8, step limiter, line search, sub-step
retries). Jacobian: the springs' and tendons' analytic, the hinges' material part
``B^T C B / lbar`` analytic (``B = dkb/dx``, ``C`` the consistent elastoplastic tangent
of the radial return and the dashpot's); the hinges' geometric part ``d(B^T)/dx M``,
whose size relative to the material part is about ``|kb|`` (0.01-0.05 here), is left out
by default (``par[P_GEOM] = 0``: Newton's convergence is then linear at about that rate,
the solution the same; measured 1.5 times faster per step than with it) and by forward
differences of ``B^T M`` at fixed ``M`` with ``par[P_GEOM] = 1`` (the exact Jacobian).

Arrays: ``x``, ``v`` (N, 3); ``kp``, ``q`` (N-1, 3) 1/m; ``st`` (2,); ``mass`` (N,) true
masses, kg (the payload included); ``lbar`` (N-1,) m; ``tend`` (K, 4): anchor (m) and
tension (N) of each tendon; ``par`` the float64 parameter vector (``P_*`` columns).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .reduced import band_solve_w, confinement, confinement_energy

(P_DT, P_THETA, P_EIC, P_EIS, P_H, P_MY, P_KAX, P_DX, P_TAUB, P_TAUA, P_ALPHA, P_GX, P_GY,
 P_GZ, P_FX, P_FY, P_FZ, P_CX, P_CY, P_CZ, P_RELAX, P_EPS, P_EPSRATE, P_TOL, P_VMAX,
 P_MAXIT, P_COMPACT, P_ADDED, P_MSCALE, P_GEOM, P_EIB, P_MC) = range(32)
N_PAR = 32

OK, NONFINITE, NO_CONVERGENCE = 0, 1, 2
BW = 8  # half bandwidth of the Jacobian in coordinates (a hinge couples 3 nodes)
#: within this many node spacings of its anchor a tendon acts as a linear spring
TENDON_REG = 0.5
#: largest Newton update of a node coordinate per iteration, in node spacings
MAX_UPDATE = 0.25
#: a step whose Newton solve fails is retried as up to 2^MAX_SPLIT sub-steps
MAX_SPLIT = 4
#: forward-difference step of the hinge Jacobian, in node spacings (its relative error,
#: about this size, leaves Newton's convergence practically quadratic)
FD_STEP = 1e-7
#: below this many Newton tolerances an update is taken whole, without the line search
#: (the residual is then at its round-off floor, where a line search only stalls)
NEAR = 1e3


@njit(cache=True)
def inertial_mass(par, mass, j):
    """Inertial mass of node ``j``, kg: the scaled mass and the added mass (half at the
    tip)."""
    added = par[P_ADDED] if j < mass.shape[0] - 1 else 0.5 * par[P_ADDED]
    return par[P_MSCALE] * mass[j] + added


@njit(cache=True)
def return_map3(kap, kp, q, eis, hard, my, sig, kpn, qn):
    """Radial return of the isotropic sleeve law at the curvature vector ``kap`` (1/m)
    from ``(kp, q)``: the moment into ``sig`` (N m) and the new state into ``kpn``, ``qn``
    (linear kinematic hardening: elastic while ``|EI_s (kappa - kp) - H q| <= M_y``)."""
    xi0 = eis * (kap[0] - kp[0]) - hard * q[0]
    xi1 = eis * (kap[1] - kp[1]) - hard * q[1]
    xi2 = eis * (kap[2] - kp[2]) - hard * q[2]
    nx = math.sqrt(xi0 * xi0 + xi1 * xi1 + xi2 * xi2)
    den = eis + hard
    dg = 0.0
    if nx - my > 0.0 and den > 0.0 and nx > 0.0:
        dg = (nx - my) / (den * nx)  # per unit of xi
    kpn[0] = kp[0] + dg * xi0
    kpn[1] = kp[1] + dg * xi1
    kpn[2] = kp[2] + dg * xi2
    qn[0] = q[0] + dg * xi0
    qn[1] = q[1] + dg * xi1
    qn[2] = q[2] + dg * xi2
    for d in range(3):
        sig[d] = eis * (kap[d] - kpn[d])


@njit(cache=True)
def _edges(x, i, par, e1, e2):
    """The edge vectors of the hinge at node ``i`` (node 0's first edge: the clamp)."""
    for d in range(3):
        e1[d] = par[P_CX + d] if i == 0 else x[i, d] - x[i - 1, d]
        e2[d] = x[i + 1, d] - x[i, d]


@njit(cache=True)
def binormal(e1, e2, kb):
    """Curvature binormal ``2 e1 x e2 / (|e1||e2| + e1.e2)`` into ``kb``; returns the
    denominator."""
    den = math.sqrt((e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
                    * (e2[0] * e2[0] + e2[1] * e2[1] + e2[2] * e2[2])) \
        + e1[0] * e2[0] + e1[1] * e2[1] + e1[2] * e2[2]
    kb[0] = 2.0 * (e1[1] * e2[2] - e1[2] * e2[1]) / den
    kb[1] = 2.0 * (e1[2] * e2[0] - e1[0] * e2[2]) / den
    kb[2] = 2.0 * (e1[0] * e2[1] - e1[1] * e2[0]) / den
    return den


@njit(cache=True)
def curvatures3(x, lbar, par, out):
    """Discrete curvature vector ``kb / lbar`` (1/m) of every hinge into ``out`` (N-1, 3)."""
    e1 = np.empty(3)
    e2 = np.empty(3)
    kb = np.empty(3)
    for i in range(lbar.shape[0]):
        _edges(x, i, par, e1, e2)
        binormal(e1, e2, kb)
        for d in range(3):
            out[i, d] = kb[d] / lbar[i]


@njit(cache=True)
def _skew(a, r, c):
    """Entry (r, c) of the cross-product matrix ``[a]x`` (``[a]x b = a x b``)."""
    if r == c:
        return 0.0
    if r == 0:
        return -a[2] if c == 1 else a[1]
    if r == 1:
        return a[2] if c == 0 else -a[0]
    return -a[1] if c == 0 else a[0]


@njit(cache=True)
def _bmat(x, i, par, w, B):
    """Curvature binormal of hinge ``i`` at ``x`` into ``w[2, :3]`` (the edges into
    ``w[0:2, :3]``) and its Jacobian ``dkb/dx`` over the hinge's nodes i-1, i, i+1 into
    ``B`` (3, 9) (zeros for the clamp's node i-1)."""
    e1 = w[0]
    e2 = w[1]
    kb = w[2]
    _edges(x, i, par, e1, e2)
    den = binormal(e1, e2, kb)
    l1 = math.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
    l2 = math.sqrt(e2[0] * e2[0] + e2[1] * e2[1] + e2[2] * e2[2])
    # dkb/de1 = (-2 [e2]x - kb (|e2|/|e1| e1 + e2)^T) / D
    # dkb/de2 = ( 2 [e1]x - kb (|e1|/|e2| e2 + e1)^T) / D
    for r in range(3):
        for c in range(3):
            j1 = (-2.0 * _skew(e2, r, c) - kb[r] * (l2 / l1 * e1[c] + e2[c])) / den
            j2 = (2.0 * _skew(e1, r, c) - kb[r] * (l1 / l2 * e2[c] + e1[c])) / den
            B[r, c] = -j1 if i > 0 else 0.0
            B[r, 3 + c] = j1 - j2
            B[r, 6 + c] = j2
    return den


@njit(cache=True)
def _hinge(par, h, lb, i, xt, x1, kp, q, kap0, w, f9, jac):
    """The residual contribution ``theta dE/dx`` of hinge ``i`` on its three nodes
    (``f9``: nodes i-1, i, i+1, 3 coordinates each; the clamp's node i-1 gets nothing)
    at the trial positions ``xt`` (and the step's end ``x1`` for the dashpot); with
    ``jac``, its Jacobian over the step increment into ``w[15:24]`` (9, 9), without the
    geometric part (added by :func:`_assemble`). ``w``: work space (32, 9); ``w[9:12]``
    receives ``dkb/dx`` at ``xt`` and ``w[8, :3]`` the moment."""
    th = par[P_THETA]
    eic = par[P_EIC]
    eis = par[P_EIS]
    hard = par[P_H]
    my = par[P_MY]
    B = w[9:12]
    _bmat(xt, i, par, w, B)
    kap = w[4]
    for d in range(3):
        kap[d] = w[2, d] / lb
    # the step's end: the trial itself for implicit Euler (x1 == xt bit for bit)
    kap1 = w[3]
    Bp = B
    if th == 1.0:
        for d in range(3):
            kap1[d] = kap[d]
    else:
        if jac:
            Bp = w[24:27]
            _bmat(x1, i, par, w, Bp)
        else:
            _edges(x1, i, par, w[0], w[1])
            binormal(w[0], w[1], w[2])
        for d in range(3):
            kap1[d] = w[2, d] / lb
    sig = w[5]
    kpn = w[6]
    qn = w[7]
    return_map3(kap, kp, q, eis, hard, my, sig, kpn, qn)
    M = w[8]
    eib = par[P_EIB]
    kn = math.sqrt(kap[0] * kap[0] + kap[1] * kap[1] + kap[2] * kap[2])
    _, csec, ctan = confinement(kn, eib, par[P_MC])
    cd = par[P_TAUB] * (eic + eib + eis) / h
    for d in range(3):
        M[d] = (eic + csec) * kap[d] + sig[d] + cd * (kap1[d] - kap0[d])
    for a in range(9):
        f9[a] = th * (B[0, a] * M[0] + B[1, a] * M[1] + B[2, a] * M[2])
    if not jac:
        return
    # material tangent C = EI_c I + C_s + C_B (confinement) of the moment in kappa
    C = w[12:15]
    xi0 = eis * (kap[0] - kp[0]) - hard * q[0]
    xi1 = eis * (kap[1] - kp[1]) - hard * q[1]
    xi2 = eis * (kap[2] - kp[2]) - hard * q[2]
    nx = math.sqrt(xi0 * xi0 + xi1 * xi1 + xi2 * xi2)
    den = eis + hard
    plastic = nx - my > 0.0 and den > 0.0 and nx > 0.0
    for r in range(3):
        for c in range(3):
            C[r, c] = (eic + eis + csec) if r == c else 0.0
    if kn > 0.0 and ctan != csec:  # the confinement: secant across kappa, tangent along
        for r in range(3):
            for c in range(3):
                C[r, c] += (ctan - csec) * kap[r] * kap[c] / (kn * kn)
    if plastic:
        n0 = xi0 / nx
        n1 = xi1 / nx
        n2 = xi2 / nx
        dg = (nx - my) / den
        a1 = eis * eis / den
        a2 = eis * eis * dg / nx
        nn_ = (n0, n1, n2)
        for r in range(3):
            for c in range(3):
                nrc = nn_[r] * nn_[c]
                C[r, c] -= a1 * nrc + a2 * ((1.0 if r == c else 0.0) - nrc)
    CB = w[27:30]  # C B, then K = th (th B^T C B + cd B^T Bp) / lb
    for r in range(3):
        for b in range(9):
            CB[r, b] = C[r, 0] * B[0, b] + C[r, 1] * B[1, b] + C[r, 2] * B[2, b]
    K = w[15:24]
    for a in range(9):
        for b in range(9):
            sm = 0.0
            sd = 0.0
            for r in range(3):
                sm += B[r, a] * CB[r, b]
                sd += B[r, a] * Bp[r, b]
            K[a, b] = th * (th * sm + cd * sd) / lb


@njit(cache=True)
def _geom(par, i, xt, M, w, out9):
    """``theta dkb/dx(xt)^T M`` of hinge ``i`` for a fixed moment ``M`` (the geometric part
    of the hinge's Jacobian, by differences of it)."""
    B = w[27:30]
    _bmat(xt, i, par, w, B)
    th = par[P_THETA]
    for a in range(9):
        out9[a] = th * (B[0, a] * M[0] + B[1, a] * M[1] + B[2, a] * M[2])


@njit(cache=True)
def _band_add(A, r, c, val):
    A[r, BW + c - r] += val


@njit(cache=True)
def band_solve(A, b):
    """The planar kernel's banded solve at this kernel's half bandwidth ``BW``."""
    return band_solve_w(A, b, BW)


@njit(cache=True)
def _assemble(par, tend, h, mass, lbar, x0, v0, dX, kp0, q0, kap0, len0, L0, xt, x1, A, R,
              w, f9, fp, jac):
    """Residual ``R`` and (if ``jac``) banded Jacobian ``A`` of the theta-step at the
    increment ``dX``."""
    nn = x0.shape[0]
    th = par[P_THETA]
    k = par[P_KAX]
    taua = par[P_TAUA]
    alpha = par[P_ALPHA]
    A[:, :] = 0.0
    for j in range(nn):
        for d in range(3):
            xt[j, d] = x0[j, d] + th * dX[j, d]
            x1[j, d] = x0[j, d] + dX[j, d]
    for j in range(1, nn):
        m = mass[j]
        mi = inertial_mass(par, mass, j)
        md = par[P_MSCALE] * m
        for d in range(3):
            r = 3 * (j - 1) + d
            R[r] = mi * (dX[j, d] - h * v0[j, d]) / (h * h) \
                + th * (alpha * md * dX[j, d] / h - m * par[P_GX + d])
            A[r, BW] += mi / (h * h) + th * alpha * md / h
    r0 = 3 * (nn - 2)
    for d in range(3):
        R[r0 + d] -= th * par[P_FX + d]
    # tendons toward their anchors
    rreg = TENDON_REG * par[P_DX]
    u = w[0]
    for t in range(tend.shape[0]):
        T = tend[t, 3]
        if T == 0.0:
            continue
        rr = 0.0
        for d in range(3):
            u[d] = tend[t, d] - xt[nn - 1, d]
            rr += u[d] * u[d]
        rr = math.sqrt(rr)
        if rr > rreg:
            for d in range(3):
                u[d] /= rr
                R[r0 + d] -= th * T * u[d]
            c = th * th * T / rr
            for a in range(3):
                for b in range(3):
                    _band_add(A, r0 + a, r0 + b, c * ((1.0 if a == b else 0.0) - u[a] * u[b]))
        else:
            c = T / rreg
            for d in range(3):
                R[r0 + d] -= th * c * u[d]
                _band_add(A, r0 + d, r0 + d, th * th * c)
    # axial Kelvin-Voigt springs
    for e in range(nn - 1):
        ln = 0.0
        l1 = 0.0
        for d in range(3):
            u[d] = xt[e + 1, d] - xt[e, d]
            ln += u[d] * u[d]
            z = x1[e + 1, d] - x1[e, d]
            l1 += z * z
        ln = math.sqrt(ln)
        l1 = math.sqrt(l1)
        for d in range(3):
            u[d] /= ln
        f = k * (ln - L0) + k * taua * (l1 - len0[e]) / h
        ri = 3 * (e - 1)
        rj = 3 * e
        for d in range(3):
            if e > 0:
                R[ri + d] -= th * f * u[d]
            R[rj + d] += th * f * u[d]
        a = th * (th * k + k * taua / h)
        gterm = th * th * max(f, 0.0) / ln
        for p in range(2):
            if p == 0 and e == 0:
                continue
            rp = ri if p == 0 else rj
            for s in range(2):
                if s == 0 and e == 0:
                    continue
                rs = ri if s == 0 else rj
                sg = 1.0 if p == s else -1.0
                for a1 in range(3):
                    for b1 in range(3):
                        kab = a * u[a1] * u[b1] + gterm * ((1.0 if a1 == b1 else 0.0)
                                                           - u[a1] * u[b1])
                        _band_add(A, rp + a1, rs + b1, sg * kab)
    # elastoplastic hinges: exact forces and material tangent; the geometric part of the
    # Jacobian (the moment fixed) by forward differences
    eps = FD_STEP * par[P_DX]
    K = w[15:24]
    M = w[8]
    for i in range(nn - 1):
        lb = lbar[i]
        _hinge(par, h, lb, i, xt, x1, kp0[i], q0[i], kap0[i], w, f9, jac)
        for p in range(3):
            node = i - 1 + p
            if node < 1:
                continue
            for d in range(3):
                R[3 * (node - 1) + d] += f9[3 * p + d]
        if not jac:
            continue
        if par[P_GEOM] == 0.0:
            for p in range(3):
                node = i - 1 + p
                if node < 1:
                    continue
                cs = 3 * (node - 1)
                for p2 in range(3):
                    node2 = i - 1 + p2
                    if node2 < 1:
                        continue
                    rr2 = 3 * (node2 - 1)
                    for d in range(3):
                        for d2 in range(3):
                            _band_add(A, rr2 + d2, cs + d, K[3 * p2 + d2, 3 * p + d])
            continue
        _geom(par, i, xt, M, w, f9)
        for p in range(3):
            node = i - 1 + p
            if node < 1:
                continue
            cs = 3 * (node - 1)
            for d in range(3):
                s0 = xt[node, d]
                xt[node, d] = s0 + eps
                inv = th / (xt[node, d] - s0)
                _geom(par, i, xt, M, w, fp)
                xt[node, d] = s0
                for p2 in range(3):
                    node2 = i - 1 + p2
                    if node2 < 1:
                        continue
                    rr2 = 3 * (node2 - 1)
                    for d2 in range(3):
                        _band_add(A, rr2 + d2, cs + d,
                                  K[3 * p2 + d2, 3 * p + d]
                                  + (fp[3 * p2 + d2] - f9[3 * p2 + d2]) * inv)


@njit(cache=True)
def _residual_norm(R, ndof):
    n = 0.0
    for r in range(ndof):
        n += R[r] * R[r]
    return n


@njit(cache=True)
def theta_step(h, par, tend, mass, lbar, x, v, kp, q, st, dX, trial, xt, x1, A, R, rhs, kap0,
               len0, kpr, qr, w, f9, fp):
    """One theta-step of ``h`` seconds in place (the other arrays are work space). Returns
    (status, node or -1); on failure ``x, v, kp, q, st`` are unchanged."""
    nn = x.shape[0]
    nh = nn - 1
    ndof = 3 * (nn - 1)
    th = par[P_THETA]
    tol = par[P_TOL]
    maxit = int(par[P_MAXIT])
    cap = MAX_UPDATE * par[P_DX]
    relax = par[P_RELAX]
    decay = math.exp(-relax * h)
    eps_target = par[P_EPS]
    kept = par[P_COMPACT] * st[1]
    if kept > eps_target:
        eps_target = kept
    eps_state = eps_target + (st[0] - eps_target) * math.exp(-par[P_EPSRATE] * h)
    L0 = par[P_DX] * (1.0 - eps_state)
    curvatures3(x, lbar, par, kap0)
    for i in range(nh):
        for d in range(3):
            kpr[i, d] = kp[i, d]
            qr[i, d] = q[i, d] * decay if relax > 0.0 else q[i, d]
    for e in range(nh):
        s = 0.0
        for d in range(3):
            z = x[e + 1, d] - x[e, d]
            s += z * z
        len0[e] = math.sqrt(s)
    for j in range(nn):
        for d in range(3):
            dX[j, d] = h * v[j, d] if j > 0 else 0.0
    converged = False
    _assemble(par, tend, h, mass, lbar, x, v, dX, kpr, qr, kap0, len0, L0, xt, x1, A, R, w,
              f9, fp, True)
    n0 = _residual_norm(R, ndof)
    for _ in range(maxit):
        for r in range(ndof):
            rhs[r] = -R[r]
        if not band_solve(A, rhs):
            break
        big = 0.0
        for r in range(ndof):
            if not abs(rhs[r]) <= big:
                big = abs(rhs[r]) if math.isfinite(rhs[r]) else math.inf
        if not math.isfinite(big):
            break
        if big <= tol:
            for j in range(1, nn):
                for d in range(3):
                    dX[j, d] += rhs[3 * (j - 1) + d]
            converged = True
            break
        # backtracking on |R|^2 (the Jacobian only at the first trial, usually accepted)
        s = 1.0 if big <= cap else cap / big
        n1 = n0
        with_jac = True
        for _ls in range(12):
            for j in range(1, nn):
                for d in range(3):
                    trial[j, d] = dX[j, d] + s * rhs[3 * (j - 1) + d]
            with_jac = _ls == 0
            _assemble(par, tend, h, mass, lbar, x, v, trial, kpr, qr, kap0, len0, L0, xt, x1,
                      A, R, w, f9, fp, with_jac)
            n1 = _residual_norm(R, ndof)
            if big <= NEAR * tol or n1 <= (1.0 - 1e-4 * s) * n0 or not math.isfinite(n1):
                break
            s *= 0.5
        if not with_jac:
            _assemble(par, tend, h, mass, lbar, x, v, trial, kpr, qr, kap0, len0, L0, xt, x1,
                      A, R, w, f9, fp, True)
        for j in range(1, nn):
            for d in range(3):
                dX[j, d] = trial[j, d]
        n0 = n1
        if not math.isfinite(n0):
            break
    if not converged:
        return NO_CONVERGENCE, -1
    vmax = par[P_VMAX]
    for j in range(1, nn):
        for d in range(3):
            vn = (dX[j, d] / h - (1.0 - th) * v[j, d]) / th
            if not (abs(vn) <= vmax and math.isfinite(dX[j, d])):
                return NONFINITE, j
    st[0] = eps_state
    if eps_state > st[1]:
        st[1] = eps_state
    for j in range(1, nn):
        for d in range(3):
            v[j, d] = (dX[j, d] / h - (1.0 - th) * v[j, d]) / th
            x[j, d] = x[j, d] + dX[j, d]
    # plastic update at the end-of-step curvature
    curvatures3(x, lbar, par, kap0)
    sig = w[5]
    for i in range(nh):
        return_map3(kap0[i], kpr[i], qr[i], par[P_EIS], par[P_H], par[P_MY], sig, kp[i], q[i])
    return OK, -1


@njit(cache=True)
def run_reduced3(n_steps, par, tend, mass, lbar, x, v, kp, q, st, stats):
    """Advance ``n_steps`` steps of ``par[P_DT]`` in place (as the planar
    ``run_reduced``: failed Newton solves retried as 2..2^MAX_SPLIT sub-steps, counted in
    ``stats[0]``). Returns (status, steps done, node or -1)."""
    nn = x.shape[0]
    nh = nn - 1
    ndof = 3 * (nn - 1)
    h = par[P_DT]
    dX = np.zeros((nn, 3))
    trial = np.zeros((nn, 3))
    xt = np.empty((nn, 3))
    x1 = np.empty((nn, 3))
    A = np.empty((ndof, 2 * BW + 1))
    R = np.empty(ndof)
    rhs = np.empty(ndof)
    kap0 = np.empty((nh, 3))
    len0 = np.empty(nh)
    kpr = np.empty((nh, 3))
    qr = np.empty((nh, 3))
    w = np.zeros((32, 9))
    f9 = np.empty(9)
    fp = np.empty(9)
    bx = np.empty((nn, 3))
    bv = np.empty((nn, 3))
    bkp = np.empty((nh, 3))
    bq = np.empty((nh, 3))
    for step in range(n_steps):
        status, bad = theta_step(h, par, tend, mass, lbar, x, v, kp, q, st, dX, trial, xt, x1,
                                 A, R, rhs, kap0, len0, kpr, qr, w, f9, fp)
        if status == NO_CONVERGENCE:
            bx[:, :] = x
            bv[:, :] = v
            bkp[:, :] = kp
            bq[:, :] = q
            bst = st[0]
            bst1 = st[1]
            for level in range(1, MAX_SPLIT + 1):
                nsub = 1 << level
                for _ in range(nsub):
                    status, bad = theta_step(h / nsub, par, tend, mass, lbar, x, v, kp, q, st,
                                             dX, trial, xt, x1, A, R, rhs, kap0, len0, kpr,
                                             qr, w, f9, fp)
                    if status != OK:
                        break
                if status == OK:
                    stats[0] += 1
                    break
                x[:, :] = bx
                v[:, :] = bv
                kp[:, :] = bkp
                q[:, :] = bq
                st[0] = bst
                st[1] = bst1
        if status != OK:
            return status, step, bad
    return OK, n_steps, -1


@njit(cache=True)
def reduced_energy3(par, tend, mass, lbar, x, v, kp, q, st, out):
    """Energies (J) into ``out``: kinetic, axial, bending (core, confinement and sleeve
    elastic), hardening, gravity (``-m g.x``, true masses), load (tip force and
    tendons)."""
    nn = x.shape[0]
    kin = 0.0
    grav = 0.0
    for j in range(nn):
        mi = inertial_mass(par, mass, j)
        for d in range(3):
            kin += 0.5 * mi * v[j, d] * v[j, d]
            grav -= mass[j] * par[P_GX + d] * x[j, d]
    L0 = par[P_DX] * (1.0 - st[0])
    ax = 0.0
    for e in range(nn - 1):
        s = 0.0
        for d in range(3):
            z = x[e + 1, d] - x[e, d]
            s += z * z
        z = math.sqrt(s) - L0
        ax += 0.5 * par[P_KAX] * z * z
    kap = np.empty((nn - 1, 3))
    curvatures3(x, lbar, par, kap)
    bend = 0.0
    hardn = 0.0
    for i in range(nn - 1):
        for d in range(3):
            bend += 0.5 * lbar[i] * (par[P_EIC] * kap[i, d] ** 2
                                     + par[P_EIS] * (kap[i, d] - kp[i, d]) ** 2)
            hardn += 0.5 * lbar[i] * par[P_H] * q[i, d] ** 2
        kn = math.sqrt(kap[i, 0] ** 2 + kap[i, 1] ** 2 + kap[i, 2] ** 2)
        bend += lbar[i] * confinement_energy(kn, par[P_EIB], par[P_MC])
    load = 0.0
    for d in range(3):
        load -= par[P_FX + d] * x[nn - 1, d]
    rreg = TENDON_REG * par[P_DX]
    for t in range(tend.shape[0]):
        if tend[t, 3] == 0.0:
            continue
        s = 0.0
        for d in range(3):
            s += (tend[t, d] - x[nn - 1, d]) ** 2
        r = math.sqrt(s)
        load += tend[t, 3] * (r if r > rreg else 0.5 * (r * r / rreg + rreg))
    out[0] = kin
    out[1] = ax
    out[2] = bend
    out[3] = hardn
    out[4] = grav
    out[5] = load


@njit(cache=True, parallel=True)
def run_reduced3_batch(n_steps, par, tend, mass, lbar, x, v, kp, q, st, stats, out):
    """:func:`run_reduced3` on every segment of the typed lists, in parallel over segments
    (each on one thread: the same bits as alone); ``out[e]``: (status, steps, node)."""
    for e0 in prange(len(x)):
        e = np.int64(e0)
        status, done, bad = run_reduced3(n_steps, par[e], tend[e], mass[e], lbar[e], x[e],
                                         v[e], kp[e], q[e], st[e], stats[e])
        out[e, 0] = status
        out[e, 1] = done
        out[e, 2] = bad
