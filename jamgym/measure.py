"""Quasi-static measurements on a jamming segment: tip stiffness and shape locking.

Every measurement here is a pure function of its arguments (a :class:`SegmentConfig`, the
vacuum level, the packing seed and the protocol keywords): it builds a fresh
:class:`Segment`, runs a fixed deterministic protocol and returns a frozen result, so the
result can be cached under those arguments.

Protocol
    *Preparation* (:func:`prepare`): build the segment with background viscous damping
    ``-m c v`` (``config.with_(damping_rate=c)``, default ``c = 20 /s``: near critical for
    the vented hanging segment's first mode, ~9 rad/s, and a decay rate of ``c/2 = 10 /s``
    for the jammed one's, ~140 rad/s; divided by ``sqrt(mass_scaling)``, which lowers every
    frequency by that factor, so each mode keeps its damping ratio: 4 /s for the 3D
    default); ramp the vacuum linearly in ``ramp_steps`` steps over
    ``ramp_time`` (50 ms, a pneumatic-like lag); settle. Background damping only removes
    kinetic energy: it does not change a static equilibrium, but it does pick one of the
    many frictional equilibria of the packing (the same one for the same arguments).

    *Equilibrium* (:func:`settle`): the tip's transverse deflection is sampled every
    ``sample_dt`` (0.5 ms). Every ``window / 10`` the Hann-weighted mean over the last
    ``window`` s (0.1 s: two periods of the jammed segment's ~22 Hz first mode, whose
    ring-down the taper averages out) is compared with the one ``window / 2`` earlier; their
    difference over that lag is the window-averaged tip velocity ``u``. The tip is in
    equilibrium once, for ``t_ref`` s (0.2 s) of checks in a row,

    1. ``|u| t_ref <= max(rel_tol |x - x_prev|, abs_tol)``: the drift would move the tip by
       less than ``rel_tol`` (0.2 %) of the last load step's displacement (or ``abs_tol``,
       0.2 um) in ``t_ref``; for an exponential approach at rate ``1/t_ref`` or faster
       this bounds what is left to go;
    2. the translational kinetic energy of the free particles is below ``ke_tol`` (1e-3)
       of the elastic energy in contacts, bonds and bending; and
    3. the unbalanced-force ratio (:func:`unbalanced_force`: the summed net force on the
       free particles over the summed magnitudes of the external loads and contact
       forces, Yade's criterion with the loads in the scale so that a contact-free bare
       core has one) is below ``force_tol`` (1e-4).

    Measured at equilibrium in the default segment: (3) is ~3e-7 vented and ~1e-8 jammed;
    right after a load step it rises to ~2e-3, so (3) rejects a passing transient that the
    window criteria might miss.

    Spin is left out of (2): membrane and core particles keep a free spin that nothing damps
    (no rolling friction, no background damping of rotation; ~150-250 rad/s, ~2e-5 J in the
    default segment), which is not motion of the structure. The reported position is the
    window's Hann mean, not one instant; its uncertainty is the batch-means standard error
    over ``n_batches`` parts of the window (ring-down and jitter are correlated in time).
    Measured in the default segment at equilibrium: sample scatter in the window ~1e-8 m
    jammed (the ring-down decays at ``c/2``; no persistent translational jitter remains),
    translational KE / elastic energy 1e-13 (jammed) to 1e-9 (vented).

    *Stiffness* (:func:`tip_stiffness`): at the prepared equilibrium the transverse tip
    force (along ``seg.normal``) goes ``0 -> +load -> -load``, each change a raised-cosine
    ramp over ``load_ramp`` (0.1 s, about two jammed periods, so it leaves little ring-down)
    followed by settling to equilibrium. The stiffness is the inverse slope of the
    least-squares line of the three equilibrium deflections against force (the slope is
    set by the ``+-load`` points; the ``0`` point gives the residual); its uncertainty
    combines the line's residual (one degree of freedom: hysteresis, frictional slip and
    nonlinearity) and the propagated window standard errors.

    *Deflection* (:func:`steady_deflection`): at the prepared equilibrium a prescribed tip
    load (a transverse force and a payload mass) is ramped on (raised cosine over
    ``load_ramp``) and the segment settles; the result is the tip displacement from the
    unloaded equilibrium, transverse and axial, with the windows' standard errors.

    *Shape locking* (:func:`shape_locking`): rest, tendon bend, vacuum ramp, tendon
    release, each settled to equilibrium (same criterion).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._checks import check_int, check_real
from .segment import Segment, SegmentConfig
from .world import SimulationError

__all__ = ["Window", "StiffnessResult", "DeflectionResult", "ShapeLockResult", "prepare",
           "settle", "ramp_vacuum", "ramp_load", "tip_stiffness", "steady_deflection",
           "shape_locking", "shape_locking_sweep",
           "translational_kinetic_energy", "elastic_energy", "unbalanced_force"]

DEFAULT_DAMPING = 20.0  # 1/s


@dataclass(frozen=True)
class Window:
    """One equilibrium window of the tip's transverse deflection.

    Attributes:
        mean: Hann-weighted mean tip deflection over the window, m.
        stderr: batch-means standard error of ``mean``, m.
        scatter: standard deviation of the samples in the window, m (jitter, ring-down
            and drift together).
        velocity: window-averaged tip velocity (change of the window mean over half a
            window), m/s.
        drift: ``|velocity| t_ref``, the displacement the drift would add in ``t_ref``, m.
        tol: the drift tolerance the window was judged against, m.
        ke_ratio: translational kinetic energy / elastic energy at the window's end.
        unbalanced: unbalanced-force ratio at the window's end (:func:`unbalanced_force`).
        settle_time: simulated time from the start of the settling to the window's end, s.
        converged: both criteria met (False: ``max_settle`` ran out first).
    """

    mean: float
    stderr: float
    scatter: float
    velocity: float
    drift: float
    tol: float
    ke_ratio: float
    unbalanced: float
    settle_time: float
    converged: bool


@dataclass(frozen=True)
class StiffnessResult:
    """Transverse tip stiffness at one vacuum level (see the module docstring).

    Attributes:
        stiffness: dF/dx, N/m.
        stiffness_err: its one-sigma uncertainty, N/m.
        vacuum, seed, load: the arguments.
        forces: the transverse tip forces applied, N (``0, +load, -load``).
        displacements: equilibrium tip deflections at those forces, m (window means).
        displacement_errs: their standard errors, m.
        fit_residuals: deflection minus the fitted line at each force, m.
        windows: the equilibrium window of each force level.
        prepare_time: simulated time of the preparation (ramp and settling), s.
        sim_time: total simulated time, s.
    """

    stiffness: float
    stiffness_err: float
    vacuum: float
    seed: int
    load: float
    forces: tuple[float, ...]
    displacements: tuple[float, ...]
    displacement_errs: tuple[float, ...]
    fit_residuals: tuple[float, ...]
    windows: tuple[Window, ...]
    prepare_time: float
    sim_time: float

    @property
    def converged(self) -> bool:
        """Every force level reached the equilibrium criterion."""
        return all(w.converged for w in self.windows)

    @property
    def relative_err(self) -> float:
        """stiffness_err / stiffness."""
        return self.stiffness_err / self.stiffness


@dataclass(frozen=True)
class DeflectionResult:
    """Steady tip displacement under a prescribed load (see :func:`steady_deflection`).

    Attributes:
        deflection: transverse tip displacement (along ``seg.normal``) from the unloaded
            equilibrium, m.
        deflection_err: its one-sigma uncertainty (window standard errors), m.
        axial: tip displacement along the rest axis (base to tip) from the unloaded
            equilibrium, m, at the ends of the two windows (negative: the tip moves
            toward the base).
        vacuum, seed, tip_force, payload: the arguments (N, kg).
        windows: the equilibrium windows, unloaded and loaded.
        sim_time: total simulated time, s.
    """

    deflection: float
    deflection_err: float
    axial: float
    vacuum: float
    seed: int
    tip_force: float
    payload: float
    windows: tuple[Window, ...]
    sim_time: float

    @property
    def converged(self) -> bool:
        """Both states reached the equilibrium criterion."""
        return all(w.converged for w in self.windows)


@dataclass(frozen=True)
class ShapeLockResult:
    """Shape-locking protocol (see :func:`shape_locking`); deflections are transverse tip
    deflections, m.

    Attributes:
        vacuum, tension, seed: the arguments.
        rest: equilibrium deflection before the tendon is pulled.
        bent: equilibrium deflection under the tendon (vented).
        locked: equilibrium deflection after the vacuum ramp with the tendon still pulled.
        released: equilibrium deflection after the tendon is released.
        windows: the equilibrium windows reached (rest, bent, locked, released).
        sim_time: total simulated time, s.
        error: ``None``, or why the run stopped (a :class:`SimulationError` of the
            jamming or release stage in :func:`shape_locking_sweep`; the stages not
            reached are NaN).
    """

    vacuum: float
    tension: float
    seed: int
    rest: float
    bent: float
    locked: float
    released: float
    windows: tuple[Window, ...]
    sim_time: float
    error: str | None = None

    @property
    def bend(self) -> float:
        """Tip displacement produced by the tendon, m."""
        return self.bent - self.rest

    @property
    def kept(self) -> float:
        """Tip displacement left after release, m."""
        return self.released - self.rest

    @property
    def kept_fraction(self) -> float:
        """kept / bend."""
        return self.kept / self.bend

    @property
    def converged(self) -> bool:
        """Every stage ran and reached the equilibrium criterion."""
        return self.error is None and all(w.converged for w in self.windows)


# ---------------------------------------------------------------------- energies
def translational_kinetic_energy(seg: Segment) -> float:
    """Translational kinetic energy of the free particles (inertial masses), J."""
    w = seg.world
    free = ~w.fixed
    v = w.velocities[free]
    return float(0.5 * (w.masses[free] * (v * v).sum(axis=1)).sum())


def unbalanced_force(seg: Segment, contacts=None) -> float:
    """Unbalanced-force ratio: ``sum_i |F_i| / (sum_i |F_ext,i| + sum_c |F_c|)`` over the
    free particles ``i`` (net force including weights, loads and damping) and the contacts
    ``c`` (normal and tangential force). 0 at static equilibrium; 0 if nothing is loaded.
    ``contacts``: the world's :meth:`World.contacts` if already at hand."""
    w = seg.world
    free = ~w.fixed
    net = float(np.linalg.norm(w.forces[free], axis=1).sum())
    c = w.contacts() if contacts is None else contacts
    fc = float(np.hypot(c.normal_forces, np.linalg.norm(c.tangential_forces, axis=1)).sum())
    fe = float(np.linalg.norm(seg.external_forces()[free], axis=1).sum())
    scale = fc + fe
    if scale == 0.0:
        return 0.0 if net == 0.0 else math.inf
    return net / scale


def elastic_energy(seg: Segment, contacts=None) -> float:
    """Elastic energy in contacts, bonds and bending, J (the segment has no walls).
    ``contacts``: the world's :meth:`World.contacts` if already at hand."""
    w = seg.world
    be = w.bonded_energy()
    c = w.contacts() if contacts is None else contacts
    return float(c.energies.sum() + be["bond"] + be["bending"])


# ---------------------------------------------------------------------- protocol
def default_damping(config: SegmentConfig) -> float:
    """Background damping rate of the measurements, 1/s: ``DEFAULT_DAMPING /
    sqrt(mass_scaling)``, so every mode keeps the damping ratio it has in the unscaled
    segment at ``DEFAULT_DAMPING`` (mass scaling lowers every natural frequency by
    ``sqrt(mass_scaling)``; an unchanged rate would overdamp the slow modes into a crawl)."""
    return DEFAULT_DAMPING / math.sqrt(config.mass_scaling)


def _damped(config: SegmentConfig, damping_rate: float | None) -> SegmentConfig:
    rate = default_damping(config) if damping_rate is None else damping_rate
    rate = check_real("damping_rate", rate, 0.0, None)
    return config if config.damping_rate == rate else config.with_(damping_rate=rate)


def ramp_vacuum(seg: Segment, level: float, ramp_time: float = 0.05,
                ramp_steps: int = 25) -> None:
    """Ramp the vacuum linearly from its present level to ``level`` in ``ramp_steps``
    equal steps over ``ramp_time`` s (a pneumatic-like lag)."""
    level = check_real("vacuum", level, 0.0, 1.0)
    ramp_time = check_real("ramp_time", ramp_time, 0.0, None)
    ramp_steps = check_int("ramp_steps", ramp_steps, 1, None)
    v0 = seg.vacuum
    for k in range(ramp_steps):
        seg.set_vacuum(v0 + (level - v0) * (k + 1) / ramp_steps)
        seg.run(ramp_time / ramp_steps)


def ramp_load(seg: Segment, setter, start, end, duration: float = 0.1,
              steps: int = 20) -> None:
    """Move a load from ``start`` to ``end`` along a raised-cosine ramp in ``steps``
    increments over ``duration`` s, calling ``setter(value)`` at each (a smooth ramp
    slower than the structure's first period leaves little ring-down to wait out)."""
    duration = check_real("duration", duration, 0.0, None)
    steps = check_int("steps", steps, 1, None)
    start = np.asarray(start, dtype=float)
    end = np.asarray(end, dtype=float)
    if duration == 0:
        setter(end if end.ndim else float(end))
        return
    for q in range(steps):
        a = 0.5 - 0.5 * math.cos(math.pi * (q + 1) / steps)
        val = start + (end - start) * a
        setter(val if val.ndim else float(val))
        seg.run(duration / steps)


def settle(seg: Segment, ref: float | None = None, *, window: float = 0.1,
           sample_dt: float = 5e-4, min_settle: float = 0.0, max_settle: float | None = None,
           t_ref: float = 0.2, rel_tol: float = 2e-3, abs_tol: float = 2e-7,
           ke_tol: float = 1e-3, force_tol: float = 1e-4, n_batches: int = 5,
           history: list | None = None) -> Window:
    """Run ``seg`` until its tip is in equilibrium (criterion: the module docstring).

    Args:
        seg: the segment (advanced in place).
        ref: tip deflection before the last load change, m; the drift tolerance is
            ``max(rel_tol |x - ref|, abs_tol)`` (``None``: ``abs_tol`` alone).
        window: equilibrium window length, s (Hann-weighted mean; it should span a
            period of the ring-down or more).
        sample_dt: tip sampling interval, s.
        min_settle: simulated time before any window may count, s.
        max_settle: give up (``converged=False``) after this simulated time, s (default
            ``3 sqrt(mass_scaling)``: mass scaling slows every motion by that factor).
        t_ref: the drift is extrapolated over ``t_ref`` s and must stay within the
            tolerance for ``t_ref`` s of checks in a row.
        rel_tol, abs_tol: drift tolerances (relative to the step, absolute in m).
        ke_tol: bound on translational kinetic energy / elastic energy.
        force_tol: bound on the unbalanced-force ratio (:func:`unbalanced_force`).
        n_batches: batches for the standard error of the window mean.
        history: if given, a list to which every check appends
            ``(time, mean, drift, tol, ke_ratio, unbalanced)`` (time from the start of
            the settling).
    """
    window = check_real("window", window, 0.0, None, lo_open=True)
    sample_dt = check_real("sample_dt", sample_dt, 0.0, window, lo_open=True)
    n_batches = check_int("n_batches", n_batches, 2, None)
    n_step = max(1, int(round(sample_dt / seg.dt)))
    h = n_step * seg.dt
    every = max(int(round(window / h)) // (2 * n_batches), 1)  # samples between checks
    n_win = 2 * n_batches * every
    lag = n_win // 2
    n_min = n_win + lag + int(math.ceil(min_settle / h))
    if max_settle is None:
        max_settle = 3.0 * math.sqrt(seg.config.mass_scaling)
    max_settle = check_real("max_settle", max_settle, 0.0, None)
    n_max = max(int(math.ceil(max_settle / h)), n_min)
    n_hold = max(int(math.ceil(t_ref / h)), 1)
    hann = np.sin(np.pi * (np.arange(n_win) + 0.5) / n_win) ** 2
    hann /= hann.sum()
    t = np.empty(n_max)
    x = np.empty(n_max)
    t0 = seg.time
    k = 0
    k_ok = -1  # first sample of the present run of checks that met the criterion
    while True:
        seg.step(n_step)
        t[k] = seg.time - t0
        x[k] = seg.tip_deflection()
        k += 1
        done = k >= n_max
        if k < n_min or (k % every and not done):
            continue
        xw = x[k - n_win:k]
        mean = float(hann @ xw)
        before = float(hann @ x[k - n_win - lag:k - lag])
        velocity = (mean - before) / (lag * h)
        drift = float(abs(velocity) * t_ref)
        tol = abs_tol if ref is None else max(rel_tol * abs(mean - ref), abs_tol)
        con = seg.world.contacts()  # one contact report serves both criteria
        el = elastic_energy(seg, con)
        ke = translational_kinetic_energy(seg)
        ke_ratio = ke / el if el > 0 else (0.0 if ke == 0 else math.inf)
        unb = unbalanced_force(seg, con)
        meets = drift <= tol and ke_ratio <= ke_tol and unb <= force_tol
        if history is not None:
            history.append((float(t[k - 1]), mean, drift, tol, float(ke_ratio), unb))
        if not meets:
            k_ok = -1
        elif k_ok < 0:
            k_ok = k
        ok = meets and k - k_ok >= n_hold
        if ok or done:
            batches = xw.reshape(n_batches, -1).mean(axis=1)
            stderr = float(batches.std(ddof=1) / math.sqrt(n_batches))
            return Window(mean=mean, stderr=stderr, scatter=float(xw.std()),
                          velocity=float(velocity), drift=drift, tol=tol,
                          ke_ratio=float(ke_ratio), unbalanced=unb,
                          settle_time=float(t[k - 1]),
                          converged=bool(ok))


def prepare(config: SegmentConfig, vacuum: float, seed: int = 0, *,
            damping_rate: float | None = None, ramp_time: float = 0.05,
            ramp_steps: int = 25, settle_kw: dict | None = None) -> tuple[Segment, Window]:
    """A segment at ``vacuum`` in equilibrium: built with background damping
    ``damping_rate`` (1/s; ``None``: the default), the vacuum ramped over ``ramp_time``,
    then settled (:func:`settle`, keywords ``settle_kw``). Returns the segment and its
    equilibrium window."""
    vacuum = check_real("vacuum", vacuum, 0.0, 1.0)
    seg = Segment(_damped(config, damping_rate), seed=seed)
    ramp_vacuum(seg, vacuum, ramp_time, ramp_steps)
    win = settle(seg, None, **(settle_kw or {}))
    return seg, win


def _fit(forces: np.ndarray, xs: np.ndarray, errs: np.ndarray) -> tuple[float, float, np.ndarray]:
    """Least-squares line x = a + s F; returns (k = 1/s, sigma_k, residuals)."""
    fm = forces.mean()
    sxx = float(((forces - fm) ** 2).sum())
    s = float(((forces - fm) * (xs - xs.mean())).sum() / sxx)
    a = float(xs.mean() - s * fm)
    resid = xs - (a + s * forces)
    dof = len(forces) - 2
    var_fit = float((resid**2).sum() / dof / sxx) if dof > 0 else 0.0
    var_meas = float((((forces - fm) / sxx) ** 2 * errs**2).sum())
    sig_s = math.sqrt(var_fit + var_meas)
    k = 1.0 / s
    return k, abs(sig_s / s**2), resid


def tip_stiffness(config: SegmentConfig, vacuum: float, seed: int = 0, load: float = 0.02, *,
                  damping_rate: float | None = None, ramp_time: float = 0.05,
                  ramp_steps: int = 25, load_ramp: float = 0.1,
                  settle_kw: dict | None = None) -> StiffnessResult:
    """Transverse tip stiffness of ``config`` at ``vacuum`` (0..1), N/m.

    The segment is prepared (:func:`prepare`), then the tip force along ``seg.normal`` goes
    ``0 -> +load -> -load`` (N; raised-cosine ramps over ``load_ramp`` s), each level
    settled to equilibrium (:func:`settle`, keywords ``settle_kw``); the stiffness is the
    inverse slope of the fitted line of deflection against force. For the default
    hanging segment the stiffness includes the restoring moment of gravity on the hanging
    segment (a pendulum term, physical). Pure function of its arguments.
    """
    load = check_real("load", load, 0.0, None, lo_open=True)
    kw = dict(settle_kw or {})
    seg, w0 = prepare(config, vacuum, seed, damping_rate=damping_rate, ramp_time=ramp_time,
                      ramp_steps=ramp_steps, settle_kw=kw)
    t_prep = seg.time
    nrm = seg.normal
    forces = [0.0, load, -load]
    windows = [w0]
    ref = w0.mean
    prev = 0.0
    for f in forces[1:]:
        ramp_load(seg, lambda val: seg.set_tip_force(val * nrm), prev, f, load_ramp)
        prev = f
        w = settle(seg, ref, **kw)
        windows.append(w)
        ref = w.mean
    fs = np.array(forces)
    xs = np.array([w.mean for w in windows])
    es = np.array([w.stderr for w in windows])
    k, dk, resid = _fit(fs, xs, es)
    return StiffnessResult(
        stiffness=k, stiffness_err=dk, vacuum=float(vacuum), seed=int(seed), load=load,
        forces=tuple(forces), displacements=tuple(float(v) for v in xs),
        displacement_errs=tuple(float(v) for v in es),
        fit_residuals=tuple(float(v) for v in resid), windows=tuple(windows),
        prepare_time=float(t_prep), sim_time=float(seg.time))


def steady_deflection(config: SegmentConfig, vacuum: float, seed: int = 0,
                      tip_force: float = 0.2, payload: float = 0.0, *,
                      damping_rate: float | None = None, ramp_time: float = 0.05,
                      ramp_steps: int = 25, load_ramp: float = 0.1,
                      settle_kw: dict | None = None) -> DeflectionResult:
    """Steady tip displacement of ``config`` at ``vacuum`` under a transverse tip force
    ``tip_force`` (N, along ``seg.normal``) and a tip payload ``payload`` (kg).

    The segment is prepared (:func:`prepare`), both loads are ramped on together
    (raised cosine over ``load_ramp`` s) and the segment settles (:func:`settle`).
    Displacements are window means relative to the unloaded equilibrium. Pure function
    of its arguments.
    """
    tip_force = check_real("tip_force", tip_force)
    payload = check_real("payload", payload, 0.0, None)
    kw = dict(settle_kw or {})
    seg, w0 = prepare(config, vacuum, seed, damping_rate=damping_rate, ramp_time=ramp_time,
                      ramp_steps=ramp_steps, settle_kw=kw)
    axis = np.asarray(seg.config.axis)
    base = seg.world.positions[seg.parts.core[0]]
    x0 = float((seg.tip_position() - base) @ axis)
    nrm = seg.normal

    def load(a: float) -> None:
        seg.set_tip_force(a * tip_force * nrm)
        seg.set_payload(a * payload)

    ramp_load(seg, load, 0.0, 1.0, load_ramp)
    w1 = settle(seg, w0.mean, **kw)
    x1 = float((seg.tip_position() - base) @ axis)
    return DeflectionResult(
        deflection=float(w1.mean - w0.mean),
        deflection_err=float(math.hypot(w0.stderr, w1.stderr)), axial=x1 - x0,
        vacuum=float(vacuum), seed=int(seed), tip_force=float(tip_force),
        payload=float(payload), windows=(w0, w1), sim_time=float(seg.time))


def shape_locking(config: SegmentConfig, tension: float, vacuum: float = 1.0, seed: int = 0,
                  *, damping_rate: float | None = None, ramp_time: float = 0.05,
                  ramp_steps: int = 25, load_ramp: float = 0.1,
                  settle_kw: dict | None = None) -> ShapeLockResult:
    """Bend with the tendon, jam, release: does the segment keep its shape?

    The vented segment settles (rest); the tendon tension is ramped to ``tension`` N
    (raised cosine over ``load_ramp`` s) and the segment settles (bent); the vacuum is
    ramped to ``vacuum`` over ``ramp_time`` with the tendon still pulled and the segment
    settles (locked); the tendon is ramped back to zero and the segment settles
    (released). ``vacuum=0`` runs the same protocol vented (the ramp time is still spent).
    Pure function of its arguments.
    """
    return _shape_locking(config, tension, (vacuum,), seed, damping_rate, ramp_time,
                          ramp_steps, load_ramp, settle_kw, catch=False)[0]


def locking(config: SegmentConfig, vacuum: float, seed: int = 0, *, tension: float = 1.0,
            **kw: Any) -> dict[str, Any]:
    """:func:`shape_locking` with the sweep's signature ``(config, vacuum, seed)`` (for
    ``jamgym sweep --measure jamgym.measure:locking``): the deflections (m), ``bend``,
    ``kept``, ``kept_fraction``, ``converged`` and ``error``; ``tension`` in N."""
    r = shape_locking(config, tension, vacuum, seed, **kw)
    return {"tension": r.tension, "rest": r.rest, "bent": r.bent, "locked": r.locked,
            "released": r.released, "bend": r.bend, "kept": r.kept,
            "kept_fraction": r.kept_fraction, "converged": r.converged, "error": r.error,
            "sim_time": r.sim_time}


def shape_locking_sweep(config: SegmentConfig, tension: float,
                        vacuums: tuple[float, ...] = (0.0, 1.0), seed: int = 0, *,
                        damping_rate: float | None = None, ramp_time: float = 0.05,
                        ramp_steps: int = 25, load_ramp: float = 0.1,
                        settle_kw: dict | None = None) -> tuple[ShapeLockResult, ...]:
    """:func:`shape_locking` at several vacuum levels; the rest and bent stages (identical
    for all levels) are run once and restored bit for bit, so each result equals the
    corresponding :func:`shape_locking` call. A level whose jamming or release diverges
    (:class:`SimulationError`) is returned with ``error`` set instead of raising, so the
    other levels are kept."""
    return _shape_locking(config, tension, vacuums, seed, damping_rate, ramp_time, ramp_steps,
                          load_ramp, settle_kw, catch=True)


def _shape_locking(config, tension, vacuums, seed, damping_rate, ramp_time, ramp_steps,
                   load_ramp, settle_kw, catch: bool) -> tuple[ShapeLockResult, ...]:
    tension = check_real("tension", tension, 0.0, None)
    vacuums = tuple(check_real("vacuum", v, 0.0, 1.0) for v in vacuums)
    kw = dict(settle_kw or {})
    seg = Segment(_damped(config, damping_rate), seed=seed)
    w_rest = settle(seg, None, **kw)
    ramp_load(seg, seg.set_tendon_tension, 0.0, tension, load_ramp)
    w_bent = settle(seg, w_rest.mean, **kw)
    bent_state = seg.get_state()
    out = []
    for vacuum in vacuums:
        seg.set_state(bent_state)
        wins = [w_rest, w_bent]
        error = None
        try:
            ramp_vacuum(seg, vacuum, ramp_time, ramp_steps)
            wins.append(settle(seg, w_bent.mean, **kw))
            ramp_load(seg, seg.set_tendon_tension, tension, 0.0, load_ramp)
            wins.append(settle(seg, wins[-1].mean, **kw))
        except SimulationError as err:
            if not catch:
                raise
            error = str(err)
        locked, released = [w.mean for w in wins[2:]] + [math.nan] * (4 - len(wins))
        out.append(ShapeLockResult(
            vacuum=vacuum, tension=tension, seed=int(seed), rest=w_rest.mean,
            bent=w_bent.mean, locked=locked, released=released, windows=tuple(wins),
            sim_time=float(seg.time), error=error))
    return tuple(out)
