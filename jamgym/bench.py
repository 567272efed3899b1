"""Displacement-controlled bending tests, the way a laboratory runs them.

A tensile tester drives an indenter at a constant crosshead speed and records force
against deflection, loading and unloading (Loeve, Breedveld and Dankelman: the force at
5 and 10 mm of deflection). :func:`cantilever_test` does this to a :class:`Segment`
clamped at its base, :func:`three_point_test` to one laid on two supports with the
indenter at midspan (its supports: that function's docstring):

Protocol
    *Preparation*: :func:`jamgym.measure.prepare` (background damping, vacuum ramp,
    equilibrium), in the chosen orientation: ``"hanging"`` (the config's own axis and
    gravity; default: axis along gravity) or ``"horizontal"`` (axis along +x, gravity
    -y / -z, across the axis). The indenter acts along :attr:`Segment.normal` (planar
    horizontal: +y, upward, against the sag).

    *Indenter*: a kinematic particle a lever arm (the outer radius + 2 cm) away from the
    tip along the normal, joined to the tip node by a stiff Kelvin-Voigt bond, so the
    indenter force is computed inside the kernels at every time step. Every ``substeps``
    steps its velocity is set so that it reaches its prescribed path ``u(t)`` at the end of
    the interval; along the axis it follows the tip (a roller: the tip slides along it
    freely). The bond's stiffness is the largest that the time step resolves on the tip
    node (``sqrt(k / m_tip) dt <= 0.1``, at most 1e5 N/m; 1e5 for the sleeved defaults,
    about 80x the jammed segment's small-load stiffness). ``F`` is the bond force on the
    tip along the normal (the load cell's reading); the deflection reported is the tip's
    own ``d``, so the indenter's compliance does not enter the curve. The indenter pulls
    as well as pushes, as a clamped probe does.

    *Schedule*: for each amplitude ``a`` (default 5, 10, 20 mm) one full cycle
    ``0 -> +a -> 0 -> -a -> 0`` at the mean speed ``rate`` (m/s), each leg a raised cosine
    (``profile="smooth"``: no velocity jump at a reversal, which would set the segment
    ringing) or at constant crosshead speed (``"linear"``). The loop's envelope over
    increasing amplitudes is the monotonic curve. Background damping is off during the
    loading by default (``load_damping_rate=0``): its drag ``m c v`` on every particle
    shows as hysteresis that the specimen does not have (tested on the bare core).

    A probe cycle of ``+-initial_window`` (20 um) comes first, each of its legs as slow as
    the first main leg: its chord is the initial stiffness. (A tangent fitted at the start
    of the first loading would be inertia's: the indenter accelerates there. At the peaks
    the indenter rests; the inertial error of a raised-cosine leg of duration ``T`` there
    is ``pi^2 / (2 omega^2 T^2)`` of the force, 0.6 % for the bare core at 2 mm/s.)

    *Reading the loop* (:class:`BendingLoop`): initial stiffness (the probe's chord), secant
    stiffness at each amplitude (peak force over peak deflection), the yield point (the
    first deflection on the virgin loading where the tangent, over a sliding
    least-squares window, falls below half the initial), the residual deflection (where
    the force crosses zero on unloading from ``+a``) and the energy dissipated per cycle
    (the loop's area, ``oint F dd``, J).

The three-point test reads its loop the same way, with the midspan node's deflection from
the supports' chord in place of the tip's. Measured on the bare core (gravity off,
supports at the end nodes, 2 mm/s): the initial and 5 mm secant stiffnesses are within
0.6 % of ``48 E I / S^3`` (planar and 3D), and the supports' reactions balance the
indenter's force within 0.3 %.

Quasi-static: the rate must be slow against the structure's response;
:func:`rate_dependence` runs the same test at half the rate. Measured on the bare core
(gravity off, horizontal): the initial and 5 mm secant stiffnesses are within 0.5 % of
``3 E I / L^3`` and halving the rate from 2 mm/s changes them by 0.3 %.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ._checks import check_choice, check_int, check_real
from .segment import Segment, SegmentConfig

__all__ = ["BendingLoop", "cantilever_test", "three_point_test", "oriented",
           "rate_dependence", "support_span", "ORIENTATIONS", "DEFAULT_AMPLITUDES",
           "DEFAULT_RATE", "TESTS"]

ORIENTATIONS = ("hanging", "horizontal")
TESTS = ("cantilever", "three-point")
PROFILES = ("smooth", "linear")
DEFAULT_AMPLITUDES = (5e-3, 10e-3, 20e-3)  # m
DEFAULT_RATE = 5e-3  # m/s


def oriented(config: SegmentConfig, orientation: str) -> SegmentConfig:
    """``config`` in a test orientation: ``"hanging"`` (unchanged) or ``"horizontal"``
    (axis +x, gravity of the same magnitude along -y in 2D, -z in 3D)."""
    orientation = check_choice("orientation", orientation, ORIENTATIONS)
    if orientation == "hanging":
        return config
    g = float(np.linalg.norm(config.gravity))
    if config.dim == 2:
        return config.with_(axis=(1.0, 0.0), gravity=(0.0, -g))
    return config.with_(axis=(1.0, 0.0, 0.0), gravity=(0.0, 0.0, -g))


@dataclass(frozen=True, eq=False)
class BendingLoop:
    """A displacement-controlled bending test (see the module docstring).

    Attributes:
        test: ``"cantilever"`` or ``"three-point"``.
        orientation: ``"hanging"`` or ``"horizontal"``.
        vacuum, seed: the segment's vacuum level (0..1) and packing seed.
        rate: indenter speed, m/s.
        amplitudes: the cycles' amplitudes, m.
        indenter_stiffness: ``k``, N/m.
        time: sample times from the start of the loading, s.
        indenter: indenter position ``u`` at each sample, m.
        deflection: tip deflection ``d`` from the prepared equilibrium, m.
        force: force on the tip along the normal, N.
        cycle: index of the amplitude each sample belongs to (-1: the probe cycle).
        prepare_time: simulated time of the preparation, s.
        initial_window: the probe cycle's amplitude, m (the initial stiffness's, and the
            width of the sliding window of :meth:`tangent`).
        span: the distance between the supports, m (three-point; ``nan`` for a
            cantilever).
        reaction: the supports' force on the segment along the normal at each sample, N
            (three-point; ``None`` for a cantilever).
    """

    test: str
    orientation: str
    vacuum: float
    seed: int
    rate: float
    amplitudes: tuple[float, ...]
    indenter_stiffness: float
    time: np.ndarray = field(repr=False)
    indenter: np.ndarray = field(repr=False)
    deflection: np.ndarray = field(repr=False)
    force: np.ndarray = field(repr=False)
    cycle: np.ndarray = field(repr=False)
    prepare_time: float = 0.0
    initial_window: float = 2e-5
    span: float = math.nan
    reaction: np.ndarray | None = field(default=None, repr=False)

    def _virgin(self) -> tuple[np.ndarray, np.ndarray]:
        """Deflection and force on the first loading (0 -> +a_0, up to the first peak)."""
        idx = np.nonzero(self.cycle == 0)[0]
        if not len(idx):
            return self.deflection[:0], self.force[:0]
        n = int(idx[int(np.argmax(self.indenter[idx]))]) + 1
        return self.deflection[idx[0]:n], self.force[idx[0]:n]

    @property
    def initial_stiffness(self) -> float:
        """Initial stiffness, N/m: the chord of the probe cycle (``+-initial_window``
        before the first loading, each leg as slow as a main leg), ``(F(+p) - F(-p)) /
        (d(+p) - d(-p))`` at its two peaks, where the indenter rests for an instant (the
        small-displacement analogue of :func:`jamgym.measure.tip_stiffness`)."""
        idx = np.nonzero(self.cycle == -1)[0]
        if len(idx) < 2:
            raise ValueError("this loop has no probe cycle")
        hi = idx[int(np.argmax(self.indenter[idx]))]
        lo = idx[int(np.argmin(self.indenter[idx]))]
        return float((self.force[hi] - self.force[lo]) /
                     (self.deflection[hi] - self.deflection[lo]))

    def secant_stiffness(self, amplitude: float) -> float:
        """Peak force over peak deflection of the cycle of ``amplitude`` (m; one of
        :attr:`amplitudes`), N/m: the force at that deflection over the deflection."""
        i = self._cycle_index(amplitude)
        m = self.cycle == i
        k = int(np.argmax(np.where(m, self.indenter, -np.inf)))
        return float(self.force[k] / self.deflection[k])

    def _cycle_index(self, amplitude: float) -> int:
        amplitude = check_real("amplitude", amplitude, 0.0, None, lo_open=True)
        for i, a in enumerate(self.amplitudes):
            if math.isclose(a, amplitude, rel_tol=1e-9):
                return i
        raise ValueError(f"amplitude={amplitude!r} is not one of the test's amplitudes "
                         f"{self.amplitudes}")

    @property
    def secant_stiffnesses(self) -> tuple[float, ...]:
        """:meth:`secant_stiffness` at every amplitude, N/m."""
        return tuple(self.secant_stiffness(a) for a in self.amplitudes)

    def tangent(self, window: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Tangent stiffness along the virgin loading: (deflection, dF/dd) with the slope
        fitted over a sliding window of ``window`` m of deflection (default: 2 % of the
        first amplitude, 0.1 mm at 5 mm: wide enough to average the ring of the core's
        first bending mode, which the loading's start excites and nothing in the bare
        core damps)."""
        d, f = self._virgin()
        w = 0.02 * self.amplitudes[0] if window is None else window
        ds, ks = [], []
        j = 0
        for i in range(len(d)):
            while d[i] - d[j] > w:
                j += 1
            if i - j >= 2 and d[i] - d[j] >= 0.5 * w:
                ds.append(0.5 * (d[i] + d[j]))
                ks.append(np.polyfit(d[j:i + 1], f[j:i + 1], 1)[0])
        return np.asarray(ds), np.asarray(ks)

    @property
    def yield_deflection(self) -> float:
        """The first deflection on the virgin loading where the tangent stiffness falls
        below half the initial, m; ``nan`` if it never does within the first amplitude."""
        d, k = self.tangent()
        below = np.nonzero(k < 0.5 * self.initial_stiffness)[0]
        return float(d[below[0]]) if len(below) else math.nan

    @property
    def yield_force(self) -> float:
        """The force at :attr:`yield_deflection`, N (``nan`` if none)."""
        y = self.yield_deflection
        if math.isnan(y):
            return math.nan
        d, f = self._virgin()
        return float(np.interp(y, d, f))

    def residual_deflection(self, amplitude: float) -> float:
        """The deflection where the force crosses zero while unloading from ``+amplitude``
        (m): the set the cycle leaves; 0 for an elastic specimen."""
        i = self._cycle_index(amplitude)
        idx = np.nonzero(self.cycle == i)[0]
        k = idx[int(np.argmax(self.indenter[idx]))]
        end = idx[int(np.argmin(self.indenter[idx]))]
        f, d = self.force[k:end + 1], self.deflection[k:end + 1]
        s = np.nonzero((f[:-1] > 0) & (f[1:] <= 0))[0]
        if not len(s):
            return math.nan
        j = s[0]
        return float(d[j] + (d[j + 1] - d[j]) * f[j] / (f[j] - f[j + 1]))

    def dissipated_energy(self, amplitude: float) -> float:
        """Energy dissipated in the cycle of ``amplitude``: the loop area ``oint F dd``, J
        (work done on the specimen over the closed cycle)."""
        i = self._cycle_index(amplitude)
        m = np.nonzero(self.cycle == i)[0]
        # the cycle from its first sample to the first sample of the next (closed path)
        m = np.append(m, min(m[-1] + 1, len(self.force) - 1))
        f, d = self.force[m], self.deflection[m]
        return float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(d)))

    @property
    def loss_factor(self) -> tuple[float, ...]:
        """Loss factor of each cycle, ``W_d / (2 pi W_max)`` with ``W_max = F_max a / 2``
        (the elastic energy at the peak of an equivalent linear spring)."""
        out = []
        for a in self.amplitudes:
            k = self.secant_stiffness(a)
            out.append(self.dissipated_energy(a) / (2 * math.pi * 0.5 * k * a * a))
        return tuple(out)

    def summary(self) -> dict:
        """The loop's figures as one flat dict (SI units)."""
        row = {"test": self.test, "orientation": self.orientation, "vacuum": self.vacuum,
               "seed": self.seed, "rate": self.rate,
               "initial_stiffness": self.initial_stiffness,
               "yield_deflection": self.yield_deflection, "yield_force": self.yield_force}
        if self.test == "three-point":
            row["span"] = self.span
        for a in self.amplitudes:
            mm = f"{a * 1e3:g}mm"
            row[f"secant_stiffness_{mm}"] = self.secant_stiffness(a)
            row[f"residual_deflection_{mm}"] = self.residual_deflection(a)
            row[f"dissipated_energy_{mm}"] = self.dissipated_energy(a)
        return row


def _schedule(amplitudes: tuple[float, ...], rate: float,
              probe: float) -> tuple[np.ndarray, np.ndarray]:
    """Knots (time, position) of the indenter path: a probe cycle ``0 -> +p -> 0 -> -p ->
    0`` whose legs each take as long as the first main leg, then the legs ``0 -> +a -> 0
    -> -a -> 0`` of each amplitude at ``|du| / rate``."""
    pts = [0.0, probe, 0.0, -probe, 0.0]
    for a in amplitudes:
        pts += [a, 0.0, -a, 0.0]
    pos = np.asarray(pts)
    dur = np.abs(np.diff(pos)) / rate
    dur[:4] = amplitudes[0] / rate
    t = np.concatenate([[0.0], np.cumsum(dur)])
    return t, pos


def _path(t: float, knots: tuple[np.ndarray, np.ndarray], profile: str) -> tuple[float, float]:
    """Indenter position (m) and velocity (m/s) at ``t``: constant speed on each leg
    (``"linear"``) or a raised cosine between the knots (``"smooth"``: zero speed at each
    reversal, peak speed ``pi / 2`` times the mean)."""
    tk, uk = knots
    if t >= tk[-1]:
        return float(uk[-1]), 0.0
    i = int(np.searchsorted(tk, t, side="right")) - 1
    T = tk[i + 1] - tk[i]
    du = uk[i + 1] - uk[i]
    s = (t - tk[i]) / T
    if profile == "linear":
        return float(uk[i] + du * s), float(du / T)
    return (float(uk[i] + du * 0.5 * (1.0 - math.cos(math.pi * s))),
            float(du * 0.5 * math.pi / T * math.sin(math.pi * s)))


def _checked(vacuum, orientation, amplitudes, largest: float, rate, profile, substeps,
             zeta, initial_window) -> tuple:
    """A bending test's common arguments, checked (each error names its argument):
    ``amplitudes`` (m) in ``(0, largest]``."""
    vacuum = check_real("vacuum", vacuum, 0.0, 1.0)
    orientation = check_choice("orientation", orientation, ORIENTATIONS)
    amps = tuple(float(check_real("amplitudes", a, 0.0, largest, lo_open=True))
                 for a in np.atleast_1d(np.asarray(amplitudes, dtype=float)))
    if not amps:
        raise ValueError("amplitudes must hold at least one deflection, m")
    return (vacuum, orientation, amps, check_real("rate", rate, 0.0, 0.05, lo_open=True),
            check_choice("profile", profile, PROFILES),
            check_int("substeps", substeps, 1, 1000),
            check_real("indenter_damping_ratio", zeta, 0.0, 2.0),
            check_real("initial_window", initial_window, 0.0, amps[0], lo_open=True))


def cantilever_test(config: SegmentConfig, vacuum: float, seed: int = 0, *,
                    orientation: str = "hanging",
                    amplitudes: tuple[float, ...] = DEFAULT_AMPLITUDES,
                    rate: float = DEFAULT_RATE, profile: str = "smooth",
                    indenter_stiffness: float | None = None,
                    indenter_damping_ratio: float = 0.5, substeps: int = 10,
                    sample_dt: float = 1e-3, damping_rate: float | None = None,
                    load_damping_rate: float | None = 0.0, ramp_time: float = 0.05,
                    ramp_steps: int = 25, initial_window: float = 2e-5,
                    settle_kw: dict | None = None, progress=None) -> BendingLoop:
    """Displacement-controlled cantilever bending of ``config`` at ``vacuum`` (0..1).

    Args:
        orientation: ``"hanging"`` or ``"horizontal"`` (:func:`oriented`).
        amplitudes: tip deflections of the cycles, m (each at most 0.5 L).
        rate: mean indenter speed, m/s (quasi-static: at most 0.05 m/s).
        profile: ``"smooth"`` (raised-cosine legs: no velocity jump at a reversal to set
            the specimen ringing) or ``"linear"`` (constant crosshead speed).
        indenter_stiffness: ``k``, N/m (default: the largest that the update interval
            resolves, see the module docstring; at most 1e5 N/m).
        indenter_damping_ratio: the indenter dashpot's damping ratio on the tip node.
        substeps: time steps between indenter force updates.
        sample_dt: recording interval, s.
        damping_rate: background damping of the preparation, 1/s (None: the
            measurements' default, :func:`jamgym.measure.default_damping`).
        load_damping_rate: background damping during the loading, 1/s (default 0; None:
            as the preparation). It drags every particle by ``m c v``, which shows as
            hysteresis.
        initial_window: deflection over which the initial tangent is fitted, m (20 um:
            the scale of :func:`jamgym.measure.tip_stiffness`'s small-load probe; the
            jammed sleeve starts to slip at about 0.1 mm).
        settle_kw: keywords of :func:`jamgym.measure.settle` for the preparation.
        progress: a callable ``progress(fraction)`` called as the loading goes on.
    """
    from .measure import prepare

    vacuum, orientation, amps, rate, profile, substeps, indenter_damping_ratio, \
        initial_window = _checked(vacuum, orientation, amplitudes, 0.5 * config.length,
                                  rate, profile, substeps, indenter_damping_ratio,
                                  initial_window)
    cfg = oriented(config, orientation)
    seg, _ = prepare(cfg, vacuum, seed, damping_rate=damping_rate, ramp_time=ramp_time,
                     ramp_steps=ramp_steps, settle_kw=settle_kw)
    return _load(seg, vacuum, seed, orientation, amps, rate, indenter_stiffness,
                 indenter_damping_ratio, substeps, sample_dt, load_damping_rate,
                 initial_window, progress, profile)


def support_span(config: SegmentConfig, span: float | None = None) -> float:
    """The span a three-point test of ``config`` uses for a requested ``span`` (m, in
    ``[2 dx, L]``; ``None``: L): rounded to an even number of core spacings ``dx``, m."""
    dx = config.dx
    span = config.length if span is None else check_real("span", span, 2.0 * dx,
                                                          config.length)
    half = max(1, min(int(round(0.5 * span / dx)), (config.n_core - 1) // 2))
    return 2.0 * half * dx


def three_point_test(config: SegmentConfig, vacuum: float, seed: int = 0, *,
                     orientation: str = "horizontal", span: float | None = None,
                     amplitudes: tuple[float, ...] = DEFAULT_AMPLITUDES,
                     rate: float = DEFAULT_RATE, profile: str = "smooth",
                     indenter_stiffness: float | None = None,
                     support_stiffness: float | None = None,
                     indenter_damping_ratio: float = 0.5, substeps: int = 10,
                     sample_dt: float = 1e-3, damping_rate: float | None = None,
                     load_damping_rate: float | None = 0.0, ramp_time: float = 0.05,
                     ramp_steps: int = 25, initial_window: float = 2e-5,
                     settle_kw: dict | None = None, progress=None) -> BendingLoop:
    """Displacement-controlled three-point bending of ``config`` at ``vacuum`` (0..1).

    The segment is built, its base released (:meth:`Segment.release_base`: both ends
    free, the base cap a rigid plate like the tip cap) and laid on two supports at the
    core nodes ``span / 2`` either side of the midspan node: a pin (normal and axial, in
    3D also lateral) and a roller (normal, 3D lateral). Each support is a kinematic
    particle bonded to its node that holds it along one direction and follows it in the
    others, so it neither resists the node's rotation nor (the roller) its sliding along
    the axis; in 3D a bond on the base cap's rim holds the segment's roll about its own
    axis. Vented, it settles on the supports; the vacuum is then ramped and it settles
    again (a specimen evacuated on the test rig). The indenter drives the midspan node as
    in :func:`cantilever_test` (same schedule, probe cycle and reading of the loop); the
    deflection is the midspan node's along the normal from the chord of the two support
    nodes, so the supports' compliance does not enter it. Elastic beam theory: ``F / d
    = 48 E I / S^3``. The supports and the indenter act on core nodes (a load path
    through the core, as the cantilever's indenter on its tip node), and hold as well as
    push.

    Args:
        orientation: ``"horizontal"`` (default; gravity across the axis, the specimen's
            weight on the supports) or ``"hanging"`` (the config's axis; the pin at the
            base carries the weight).
        span: distance between the supports, m, in ``[2 dx, L]`` (default: L, the
            supports at the end nodes); rounded to an even number of core spacings
            ``dx`` (the actual span is :attr:`BendingLoop.span`). ``n_core`` must be odd
            (a midspan node).
        amplitudes: midspan deflections of the cycles, m (each at most ``span / 4``).
        indenter_stiffness, support_stiffness: bond stiffnesses, N/m (default: the
            largest the update interval resolves on the node, at most 1e6 N/m).
        The other arguments are :func:`cantilever_test`'s.
    """
    from .measure import _damped, ramp_vacuum, settle

    n = config.n_core
    if n % 2 == 0:
        raise ValueError(f"three_point_test needs a midspan core node: "
                         f"SegmentConfig.n_core={n} must be odd")
    span = support_span(config, span)
    half = int(round(0.5 * span / config.dx))
    vacuum, orientation, amps, rate, profile, substeps, zeta, initial_window = _checked(
        vacuum, orientation, amplitudes, 0.25 * span, rate, profile, substeps,
        indenter_damping_ratio, initial_window)
    seg = Segment(_damped(oriented(config, orientation), damping_rate), seed=seed)
    seg.release_base()
    core = seg.parts.core
    mid = (n - 1) // 2
    rig = _Rig(seg, int(core[mid - half]), int(core[mid]), int(core[mid + half]),
               support_stiffness, zeta, substeps)
    if vacuum > 0:
        settle(rig, None, **(settle_kw or {}))
    ramp_vacuum(rig, vacuum, ramp_time, ramp_steps)
    settle(rig, None, **(settle_kw or {}))
    x = seg.world.positions
    origin = 0.5 * (x[rig.lo] + x[rig.hi])
    return _drive(seg, rig.mid, (indenter_stiffness, zeta, 1e6), load_damping_rate, origin,
                  rig.tip_deflection(), rig.midspan, rig.anchors, test="three-point",
                  vacuum=vacuum, seed=seed,
                  orientation=orientation, amps=amps, rate=rate, substeps=substeps,
                  sample_dt=sample_dt, initial_window=initial_window, progress=progress,
                  profile=profile, span=span)


class _Rig:
    """A released segment on two supports (:func:`three_point_test`): it steps like the
    segment (so :func:`jamgym.measure.settle` and :func:`~jamgym.measure.ramp_vacuum`
    run on it), moving the supports' kinematic particles with their nodes every
    ``substeps`` steps, and its ``tip_deflection`` is the midspan's."""

    def __init__(self, seg: Segment, lo: int, mid: int, hi: int, stiffness, zeta: float,
                 substeps: int) -> None:
        self._seg = seg
        self.lo, self.mid, self.hi = lo, mid, hi
        self._substeps = substeps
        w = seg.world
        nrm = seg.normal
        axis = np.asarray(seg.config.axis, dtype=float)
        arm = seg.config.outer_radius + 0.02
        x = w.positions
        # (node, direction held, lever arm, is a normal support); the axial one sits
        # beyond the base end, outside the segment
        beyond = arm + float((x[lo] - x[int(seg.parts.core[0])]) @ axis)
        holds = [(lo, nrm, arm, True), (lo, axis, beyond, False), (hi, nrm, arm, True)]
        if seg.dim == 3:
            side = np.cross(axis, nrm)
            holds += [(lo, side, arm, False), (hi, side, arm, False)]
            cap = seg.parts.base_cap
            if len(cap):  # roll: the base cap's particle farthest along the normal
                rim = int(cap[int(np.argmax((x[cap] - x[lo]) @ nrm))])
                holds.append((rim, side, arm, False))
        self.anchors = []
        for node, e, lever, normal in holds:
            k, c = _probe_bond(seg, node, stiffness, zeta, 1e6, "support_stiffness")
            xa = x[node] - lever * e
            a = int(w.add_particles(xa, 1e-4, density=1000.0, fixed=True)[0])
            w.add_bonds([[node, a]], k, damping=c, rest_length=lever)
            self.anchors.append((a, node, e, float(xa @ e), k, c, lever, normal))

    def __getattr__(self, name):
        return getattr(self._seg, name)

    def midspan(self, x: np.ndarray) -> float:
        """The midspan node's coordinate along the normal from the supports' chord, m."""
        return float((x[self.mid] - 0.5 * (x[self.lo] + x[self.hi])) @ self._seg.normal)

    def tip_deflection(self) -> float:
        return self.midspan(self._seg.world.positions)

    def step(self, n: int = 1) -> None:
        w = self._seg.world
        while n > 0:
            _move_anchors(w, self.anchors, w.positions, self._substeps * self._seg.dt)
            q = min(n, self._substeps)
            self._seg.step(q)
            n -= q

    def run(self, duration: float) -> None:
        self.step(int(round(check_real("duration", duration, 0.0, None) / self._seg.dt)))


def _load(seg: Segment, vacuum, seed, orientation, amps, rate, indenter_stiffness,
          zeta, substeps, sample_dt, load_damping_rate, initial_window,
          progress, profile) -> BendingLoop:
    tip = int(seg.parts.core[-1])
    nrm = seg.normal
    base = seg.world.positions[int(seg.parts.core[0])]

    def deflection(x: np.ndarray) -> float:
        return float((x[tip] - base) @ nrm)

    return _drive(seg, tip, (indenter_stiffness, zeta, 1e5), load_damping_rate, base,
                  seg.tip_deflection(), deflection, [], test="cantilever", vacuum=vacuum,
                  seed=seed, orientation=orientation, amps=amps, rate=rate,
                  substeps=substeps, sample_dt=sample_dt, initial_window=initial_window,
                  progress=progress, profile=profile)


def _probe_bond(seg: Segment, node: int, stiffness: float | None, zeta: float, cap: float,
                name: str) -> tuple[float, float]:
    """Stiffness (N/m) and damping (N s/m) of a kinematic probe's bond to ``node``: the
    largest stiffness the update interval resolves on the node (``sqrt(k / m) dt <= 0.1``),
    at most ``cap``, unless ``stiffness`` is given (checked against that bound)."""
    m = float(seg.world.masses[node])
    k_max = (0.1 / seg.dt) ** 2 * m
    if stiffness is None:
        k = min(k_max, cap)
    else:
        k = check_real(name, stiffness, 0.0, k_max, lo_open=True)
    return k, 2.0 * zeta * math.sqrt(k * m)


def _bond_force(x: np.ndarray, v: np.ndarray, a: int, node: int, k: float, c: float,
                arm: float, nrm: np.ndarray) -> float:
    """The force of the bond from the kinematic particle ``a`` on ``node`` along ``nrm``, N."""
    r = x[a] - x[node]
    length = math.sqrt(float(r @ r))
    e = r / length
    f_bond = k * (length - arm) + c * float((v[a] - v[node]) @ e)
    return f_bond * float(e @ nrm)


def _move_anchors(w, anchors: list, x: np.ndarray, h: float) -> None:
    """Set each support particle's velocity so that in ``h`` s it reaches its node's
    position with its own coordinate ``c0`` along its held direction ``e`` (see
    :func:`_drive`'s ``anchors``)."""
    for a, n, e, c0, *_ in anchors:
        goal = x[n] + (c0 - float(x[n] @ e)) * e
        w.set_velocities([a], ((goal - x[a]) / h)[None, :])


def _drive(seg: Segment, node: int, bond: tuple, load_damping_rate, origin: np.ndarray,
           d0: float, deflection, anchors: list, *, test: str, vacuum, seed, orientation,
           amps, rate, substeps, sample_dt, initial_window, progress, profile,
           span: float = math.nan) -> BendingLoop:
    """Run the indenter schedule on ``node`` and record the loop.

    The indenter is a kinematic particle a lever arm (the outer radius + 2 cm) from
    ``node`` along the normal, bonded to it (``bond``: the requested stiffness, the
    damping ratio and the stiffness cap of :func:`_probe_bond`). The background damping
    is ``load_damping_rate`` during the loading (None: as it is). ``origin`` is the fixed point
    the indenter's path is measured from, ``deflection(x)`` the node's displacement
    coordinate along the normal (``d0`` at the start). ``anchors``: the supports, as
    ``(particle, node, e, c0, k, c, length, normal)`` tuples: the kinematic ``particle``
    holds ``node`` along the unit vector ``e`` at the coordinate ``c0`` (m) through a bond
    (``k``, ``c``, rest ``length``) and follows it in every other direction; the normal
    ones' forces add up to the reaction.
    """
    k, c = _probe_bond(seg, node, bond[0], bond[1], bond[2], "indenter_stiffness")
    w = seg.world
    if load_damping_rate is not None:
        w.damping_rate = check_real("load_damping_rate", load_damping_rate, 0.0, None)
    nrm = seg.normal
    axis = np.asarray(seg.config.axis, dtype=float)
    arm = seg.config.outer_radius + 0.02
    ind = int(w.add_particles(w.positions[node] + arm * nrm, 1e-4, density=1000.0,
                              fixed=True)[0])
    w.add_bonds([[node, ind]], k, damping=c, rest_length=arm)
    knots = _schedule(amps, rate, initial_window)
    t_end = float(knots[0][-1])
    h = substeps * seg.dt
    n_total = int(math.ceil(t_end / h))
    every = max(1, int(round(sample_dt / h)))
    cyc_bounds = knots[0][4::4]  # the probe's end, then each cycle's
    ts, us, ds, fs, cs, rs = [], [], [], [], [], []
    t0 = seg.time
    for q in range(n_total + 1):
        t = q * h
        x = w.positions
        v = w.velocities
        f = _bond_force(x, v, ind, node, k, c, arm, nrm)  # the force on the node
        d = deflection(x) - d0
        if q % every == 0 or q == n_total:
            u_now = float((x[ind] - origin) @ nrm) - d0 - arm
            ts.append(seg.time - t0)
            us.append(u_now)
            ds.append(d)
            fs.append(f)
            cs.append(int(min(np.searchsorted(cyc_bounds, t, side="right"), len(amps)))
                      - 1)
            if anchors:
                rs.append(sum(_bond_force(x, v, a, n, ka, ca, lever, nrm)
                              for a, n, _, _, ka, ca, lever, normal in anchors if normal))
            if progress is not None:
                progress(min(t / t_end, 1.0))
        if q == n_total:
            break
        # move the indenter to its path's position at the chunk's end, and keep it over
        # the node along the axis (a roller: the node slides along it freely)
        u_next, _ = _path(t + h, knots, profile)
        target = origin + (d0 + arm + u_next) * nrm + float((x[node] - origin) @ axis) * axis
        if seg.dim == 3:
            side = x[node] - origin - float((x[node] - origin) @ axis) * axis \
                - float((x[node] - origin) @ nrm) * nrm
            target = target + side
        w.set_velocities([ind], ((target - x[ind]) / h)[None, :])
        _move_anchors(w, anchors, x, h)
        seg.step(substeps)
    return BendingLoop(
        test=test, orientation=orientation, vacuum=float(vacuum), seed=int(seed),
        rate=float(rate), amplitudes=amps, indenter_stiffness=float(k),
        time=np.asarray(ts), indenter=np.asarray(us), deflection=np.asarray(ds),
        force=np.asarray(fs), cycle=np.asarray(cs, dtype=np.int64),
        prepare_time=float(t0), initial_window=float(initial_window), span=float(span),
        reaction=np.asarray(rs) if anchors else None)


def rate_dependence(config: SegmentConfig, vacuum: float, seed: int = 0,
                    test: str = "cantilever", **kw) -> tuple[float, BendingLoop, BendingLoop]:
    """The largest relative change of the secant stiffnesses when the rate is halved, and
    the two loops (at ``rate`` and ``rate / 2``) of ``test`` (``"cantilever"`` or
    ``"three-point"``; ``kw``: its keywords)."""
    run = {"cantilever": cantilever_test,
           "three-point": three_point_test}[check_choice("test", test, TESTS)]
    rate = kw.pop("rate", DEFAULT_RATE)
    a = run(config, vacuum, seed, rate=rate, **kw)
    b = run(config, vacuum, seed, rate=0.5 * rate, **kw)
    change = max(abs(kb / ka - 1.0) for ka, kb in zip(a.secant_stiffnesses,
                                                        b.secant_stiffnesses, strict=True))
    return float(change), a, b

