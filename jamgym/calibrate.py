"""Calibration of :class:`ReducedSegment` (planar and 3D) on the DEM (issue 21, item 2).

The same protocols run on both models, and the sleeve law of :class:`ReducedConfig` is
fitted by least squares to the DEM's answers, in stages:

=========  ===============================================  =================================
stage      parameters                                       DEM points
=========  ===============================================  =================================
vented     ``sleeve_EI_vented``, ``yield_moment_vented``    small-load stiffness at v = 0,
                                                            finite tip loads vented, the
                                                            tendon bend and what a vented
                                                            segment keeps of it
stiffness  ``sleeve_EI_jammed``, ``stiffness_exponent``     small-load stiffness at v = 0.5, 1
yield      ``yield_moment_jammed``, ``hardening_ratio``     finite tip loads jammed, the
                                                            tendon release of a locked shape
shortening ``shortening_jammed``                            tip axial motion on jamming
damping    ``damping_rate``, ``bending_retardation``        free-vibration damping ratio,
                                                            vented and jammed
=========  ===============================================  =================================

(shortening first: it shortens the segment, which stiffens it; the others run twice,
since each moves the others' points a little: the hinges' Kelvin-Voigt time, say, changes
how far a sleeve yields in the fixed settling time.)

DEM side (the reference). Every measurement is a pure function of :mod:`jamgym.measure`
run through :func:`jamgym.sweep.run_sweep` (cached under the sweep's hash of config,
vacuum, seed, measurement and keywords; resumable; local, Ray or serial backends): the
small-load tip stiffness (``"stiffness"``), steady finite tip loads (``"deflection"``),
shape locking (``jamgym.measure:locking``) and :func:`jam_cycle` (this module: jam
shortening, free vibration after releasing a tip load, payload sag). The stiffness and
locking tasks are the very tasks of the committed sweeps ``docs/sweeps/vacuum_seeds`` and
``docs/sweeps/locking_seeds`` (same cache keys); their rows are imported into the cache
(:func:`import_reference`), so they are not recomputed.

Reduced side: the same protocols on :class:`ReducedSegment` (:func:`reduced_stiffness`,
:func:`reduced_deflection`, :func:`reduced_locking`, :func:`reduced_jam_cycle`): the
vacuum and load ramps of :mod:`jamgym.measure`, the same background damping (20 /s) while
loads are static, the segment's own damping in free vibration, and fixed settling times
instead of the DEM's equilibrium test (a reduced segment reaches its equilibrium to
round-off, and fixed times keep the model's answer smooth in its parameters, which the
least-squares fit needs). Free vibration is integrated with implicit midpoint at
``dynamic_dt`` (no numerical damping), and both records go through the same estimator
(:func:`ring_down`).

Outputs (:func:`calibrate`): ``reduced_2d.json`` (schema :data:`SCHEMA_VERSION`: code
commit, DEM config, every data point with its DEM value, source, role, fitted-model value
and error in %, the fitted fields and the full :class:`ReducedConfig`) and one PNG per
protocol with DEM and model overlaid. The planar default's calibration ships as
``jamgym/data/reduced_2d.json``; :func:`calibrated_config` loads it.

3D (``dim=3``, the default ``SegmentConfig(dim=3)``): :func:`dem_plan_3d` (one packing:
small-load stiffness at three vacuum levels and one held out, jam cycles jammed and
vented, finite tip loads), :func:`dem_points_3d`, and the reduced protocol
:data:`PROTOCOL_3D` (every time scaled by the 3D segment's ``sqrt(mass_scaling)`` = 5);
shipped as ``jamgym/data/reduced_3d.json``.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import subprocess
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ._checks import check_choice, check_int, check_real
from .measure import Window, prepare, ramp_load, ramp_vacuum, settle
from .reduced import ReducedConfig, ReducedSegment
from .segment import SegmentConfig
from .world import SimulationError

__all__ = ["SCHEMA_VERSION", "DATA_DIR", "JamCycleResult", "jam_cycle", "ring_down",
           "ReducedProtocol", "reduced_stiffness", "reduced_deflection", "reduced_locking",
           "reduced_jam_cycle", "DataPoint", "Stage", "STAGES", "predict", "fit_stage",
           "fit", "dem_plan", "dem_plan_3d", "dem_points_3d", "PROTOCOL_3D", "run_dem",
           "import_reference", "dem_points", "dem_records", "calibrate", "shipped_points",
           "calibrated_config", "load_calibration", "write_plots"]

SCHEMA_VERSION = 1
DATA_DIR = Path(__file__).resolve().parent / "data"
_REPO = Path(__file__).resolve().parent.parent
#: committed DEM sweeps whose tasks the calibration reuses (relative to the repository)
REFERENCE_SWEEPS = ("docs/sweeps/vacuum_seeds/results.csv",
                    "docs/sweeps/locking_seeds/results.csv")


# ====================================================================== DEM protocol
@dataclass(frozen=True)
class JamCycleResult:
    """:func:`jam_cycle`: jam shortening, free vibration and payload sag at one vacuum.

    Attributes:
        vacuum, seed, release_force, payload: the arguments (N, kg).
        rest_axial: tip position along the rest axis from the base at the vented
            equilibrium, m.
        jammed_axial: the same at ``vacuum`` (after the ramp and settling), m.
        shortening: ``(rest_axial - jammed_axial) / length``, the tip's axial
            shortening on jamming as a strain (compression positive).
        loaded_deflection: static transverse tip deflection under ``release_force``
            from the equilibrium at ``vacuum``, m.
        time: sample times after the release, s.
        deflection: transverse tip deflection at those times, m.
        frequency: natural frequency of the fitted ring-down, Hz (:func:`ring_down`).
        damping_ratio: its damping ratio.
        ring_misfit: rms misfit of the fit over the release amplitude.
        sag_axial, sag_transverse: tip displacement under the payload from the
            equilibrium after the ring-down, along the axis and the normal, m (NaN when
            ``payload`` is 0).
        windows: equilibrium windows (vented, at vacuum, loaded, after the ring-down,
            under the payload).
        sim_time: total simulated time, s.
    """

    vacuum: float
    seed: int
    release_force: float
    payload: float
    rest_axial: float
    jammed_axial: float
    shortening: float
    loaded_deflection: float
    time: tuple[float, ...]
    deflection: tuple[float, ...]
    frequency: float
    damping_ratio: float
    ring_misfit: float
    sag_axial: float
    sag_transverse: float
    windows: tuple[Window, ...]
    sim_time: float

    @property
    def converged(self) -> bool:
        """Every static stage reached the equilibrium criterion."""
        return all(w.converged for w in self.windows)


def _axial(seg) -> float:
    """Tip position along the rest axis from the base node, m (either model)."""
    x = seg.core_positions()
    return float((x[-1] - x[0]) @ np.asarray(seg.config.axis, dtype=float))


def jam_cycle(config: SegmentConfig, vacuum: float, seed: int = 0, *,
              release_force: float = 0.02, record_time: float = 0.5,
              sample_dt: float = 2.5e-4, payload: float = 0.0,
              damping_rate: float | None = None, ramp_time: float = 0.05,
              ramp_steps: int = 25, load_ramp: float = 0.1,
              settle_kw: dict | None = None) -> JamCycleResult:
    """Jam, load, release, hang a payload: the DEM side of the shortening, vibration and
    payload-sag protocols (signature of a sweep measurement).

    The segment is built with the measurements' background damping (``damping_rate``,
    1/s; ``None``: :func:`jamgym.measure.default_damping`) and settles vented; the vacuum
    is ramped to ``vacuum`` over ``ramp_time`` and it settles again (the tip's axial
    motion between the two equilibria is the jam shortening); a transverse tip force
    ``release_force`` (N) is ramped on over ``load_ramp`` and it settles; then the
    background damping is switched to the config's own (``config.damping_rate``: the
    segment's intrinsic dissipation, that of the envs) and the force is removed at once;
    the tip deflection is recorded every ``sample_dt`` for ``record_time`` s
    (:func:`ring_down` reads frequency and damping from it). With ``payload`` > 0 (kg) the
    background damping returns, the segment settles, the payload is ramped on over
    ``load_ramp`` and the tip's displacement at the new equilibrium is the payload sag.
    Pure function of its arguments.
    """
    vacuum = check_real("vacuum", vacuum, 0.0, 1.0)
    release_force = check_real("release_force", release_force, 0.0, None, lo_open=True)
    record_time = check_real("record_time", record_time, 0.0, None, lo_open=True)
    sample_dt = check_real("sample_dt", sample_dt, 0.0, record_time, lo_open=True)
    payload = check_real("payload", payload, 0.0, None)
    kw = dict(settle_kw or {})
    seg, w_rest = prepare(config, 0.0, seed, damping_rate=damping_rate, ramp_time=0.0,
                          ramp_steps=1, settle_kw=kw)
    wins = [w_rest]
    rest_axial = _axial(seg)
    if vacuum > 0.0:
        ramp_vacuum(seg, vacuum, ramp_time, ramp_steps)
        wins.append(settle(seg, w_rest.mean, **kw))
    jammed_axial = _axial(seg)
    w_j = wins[-1]
    nrm = seg.normal
    ramp_load(seg, lambda a: seg.set_tip_force(a * nrm), 0.0, release_force, load_ramp)
    w_load = settle(seg, w_j.mean, **kw)
    wins.append(w_load)
    rate = seg.world.damping_rate
    seg.world.damping_rate = config.damping_rate
    seg.set_tip_force(np.zeros(seg.dim))
    n_step = max(1, int(round(sample_dt / seg.dt)))
    n_rec = int(round(record_time / (n_step * seg.dt)))
    ts = np.empty(n_rec)
    xs = np.empty(n_rec)
    t0 = seg.time
    for k in range(n_rec):
        seg.step(n_step)
        ts[k] = seg.time - t0
        xs[k] = seg.tip_deflection()
    freq, zeta, misfit = ring_down(ts, xs, amplitude=w_load.mean - w_j.mean)
    sag_a = sag_t = math.nan
    seg.world.damping_rate = rate
    if payload > 0.0:
        w_free = settle(seg, w_load.mean, **kw)
        a0 = _axial(seg)
        wins.append(w_free)
        ramp_load(seg, seg.set_payload, 0.0, payload, load_ramp)
        w_pay = settle(seg, w_free.mean, **kw)
        wins.append(w_pay)
        sag_a = _axial(seg) - a0
        sag_t = w_pay.mean - w_free.mean
    return JamCycleResult(
        vacuum=vacuum, seed=int(seed), release_force=release_force, payload=payload,
        rest_axial=rest_axial, jammed_axial=jammed_axial,
        shortening=(rest_axial - jammed_axial) / config.length,
        loaded_deflection=float(w_load.mean - w_j.mean),
        time=tuple(float(v) for v in ts), deflection=tuple(float(v) for v in xs),
        frequency=freq, damping_ratio=zeta, ring_misfit=misfit, sag_axial=float(sag_a),
        sag_transverse=float(sag_t), windows=tuple(wins), sim_time=float(seg.time))


def ring_down(t, x, amplitude: float | None = None) -> tuple[float, float, float]:
    """Natural frequency (Hz), damping ratio and relative rms misfit of a free decay.

    Fits ``x(t) = c + exp(-s t) (A cos(w t) + B sin(w t))`` by least squares
    (scipy), started from the zero crossings' frequency and the envelope's decay; the
    natural frequency is ``sqrt(w^2 + s^2) / (2 pi)`` and the damping ratio
    ``s / sqrt(w^2 + s^2)``. ``amplitude``: the release amplitude the misfit is relative
    to (default: ``x[0] - x[-1]``). Used on DEM and reduced records alike."""
    from scipy.optimize import least_squares

    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.shape != x.shape or t.ndim != 1 or len(t) < 16:
        raise ValueError(f"ring_down needs two 1-D arrays of the same length >= 16, got "
                         f"{t.shape} and {x.shape}")
    amp = float(x[0] - x[-1]) if amplitude is None else float(amplitude)
    scale = abs(amp) if amp != 0 else float(np.ptp(x)) or 1.0
    c0 = float(np.median(x[-max(len(x) // 5, 4):]))
    y = x - c0
    s = np.signbit(y)
    idx = np.flatnonzero(s[1:] != s[:-1])
    span = t[-1] - t[0]
    guesses = []
    if len(idx) >= 2:
        guesses.append(math.pi * (len(idx) - 1) / (t[idx[-1]] - t[idx[0]]))
    spec = np.abs(np.fft.rfft((y - y.mean()) * np.hanning(len(y))))
    freqs = np.fft.rfftfreq(len(y), d=float(np.mean(np.diff(t))))
    if len(spec) > 2:
        guesses.append(2 * math.pi * max(freqs[1 + int(np.argmax(spec[1:]))], 1.0 / span))
    guesses.append(2 * math.pi / span)
    best = None
    for w0 in guesses:
        for s0 in (0.05 * w0, 0.5 * w0):
            p0 = [c0, y[0], s0, w0, s0 * y[0] / w0]

            def res(p):
                e = np.exp(-p[2] * (t - t[0]))
                ph = p[3] * (t - t[0])
                return (p[0] + e * (p[1] * np.cos(ph) + p[4] * np.sin(ph)) - x) / scale

            try:
                r = least_squares(res, p0, bounds=([-np.inf, -np.inf, 0.0, 0.05 * w0,
                                                    -np.inf],
                                                   [np.inf, np.inf, np.inf, 20 * w0,
                                                    np.inf]),
                                  x_scale=[scale, scale, w0, w0, scale], xtol=1e-12,
                                  ftol=1e-12, max_nfev=2000)
            except ValueError:
                continue
            if best is None or r.cost < best.cost:
                best = r
    if best is None:
        return math.nan, math.nan, math.nan
    sig, w = float(best.x[2]), float(best.x[3])
    wn = math.hypot(w, sig)
    misfit = float(np.sqrt(np.mean(best.fun**2)))
    return wn / (2 * math.pi), sig / wn, misfit


# ====================================================================== reduced protocols
@dataclass(frozen=True)
class ReducedProtocol:
    """How the protocols run on the reduced model.

    Attributes:
        static_dt: time step of the quasi-static stages, s (implicit Euler).
        dynamic_dt: time step of free vibration, s (implicit midpoint: no numerical
            damping; equal to the DEM record's sample interval).
        damping_rate: background damping while loads are static, 1/s (the DEM
            measurements' :data:`jamgym.measure.DEFAULT_DAMPING`).
        settle_time: settling time after every change, s (fixed: see the module
            docstring; the vented mode, ~9 rad/s at 20 /s damping, is settled to
            better than 1e-6 of its step in 1.5 s).
        ramp_time, ramp_steps, load_ramp: the DEM protocols' vacuum ramp (s, steps) and
            raised-cosine load ramp (s).
    """

    static_dt: float = 1e-3
    dynamic_dt: float = 2.5e-4
    damping_rate: float = 20.0
    settle_time: float = 1.5
    ramp_time: float = 0.05
    ramp_steps: int = 25
    load_ramp: float = 0.1

    def __post_init__(self) -> None:
        c = "ReducedProtocol."
        check_real(c + "static_dt", self.static_dt, 0.0, 0.1, lo_open=True)
        check_real(c + "dynamic_dt", self.dynamic_dt, 0.0, 0.01, lo_open=True)
        check_real(c + "damping_rate", self.damping_rate, 0.0, None)
        check_real(c + "settle_time", self.settle_time, 0.0, None, lo_open=True)
        check_real(c + "ramp_time", self.ramp_time, 0.0, None)
        check_int(c + "ramp_steps", self.ramp_steps, 1, None)
        check_real(c + "load_ramp", self.load_ramp, 0.0, None)


def _static(cfg: ReducedConfig, proto: ReducedProtocol) -> ReducedSegment:
    return ReducedSegment(cfg.with_(dt=proto.static_dt, integrator="euler",
                                    damping_rate=proto.damping_rate))


def _prepared(cfg: ReducedConfig, vacuum: float, proto: ReducedProtocol) -> ReducedSegment:
    seg = _static(cfg, proto)
    ramp_vacuum(seg, vacuum, proto.ramp_time, proto.ramp_steps)
    seg.run(proto.settle_time)
    return seg


def reduced_stiffness(cfg: ReducedConfig, vacuum: float, load: float = 0.02,
                      proto: ReducedProtocol | None = None) -> dict[str, float]:
    """:func:`jamgym.measure.tip_stiffness` on the reduced model: ``{"stiffness": N/m}``
    (the inverse slope of the deflections at ``0, +load, -load`` N)."""
    proto = proto or ReducedProtocol()
    seg = _prepared(cfg, vacuum, proto)
    nrm = seg.normal
    xs = [seg.tip_deflection()]
    prev = 0.0
    for f in (load, -load):
        ramp_load(seg, lambda a: seg.set_tip_force(a * nrm), prev, f, proto.load_ramp)
        prev = f
        seg.run(proto.settle_time)
        xs.append(seg.tip_deflection())
    slope = np.polyfit([0.0, load, -load], xs, 1)[0]
    return {"stiffness": float(1.0 / slope)}


def reduced_deflection(cfg: ReducedConfig, vacuum: float, tip_force: float = 0.2,
                       payload: float = 0.0,
                       proto: ReducedProtocol | None = None) -> dict[str, float]:
    """:func:`jamgym.measure.steady_deflection` on the reduced model:
    ``{"deflection", "axial"}`` in m."""
    proto = proto or ReducedProtocol()
    seg = _prepared(cfg, vacuum, proto)
    d0, a0 = seg.tip_deflection(), _axial(seg)
    nrm = seg.normal

    def load(a: float) -> None:
        seg.set_tip_force(a * tip_force * nrm)
        seg.set_payload(a * payload)

    ramp_load(seg, load, 0.0, 1.0, proto.load_ramp)
    seg.run(proto.settle_time)
    return {"deflection": seg.tip_deflection() - d0, "axial": _axial(seg) - a0}


def reduced_locking(cfg: ReducedConfig, vacuum: float, tension: float = 1.0,
                    proto: ReducedProtocol | None = None) -> dict[str, float]:
    """:func:`jamgym.measure.shape_locking` on the reduced model: the stage deflections
    ``rest, bent, locked, released`` (m) and ``bend, kept, jam_step (locked - bent),
    release_step (released - locked)``."""
    proto = proto or ReducedProtocol()
    seg = _static(cfg, proto)
    seg.run(proto.settle_time)
    out = {"rest": seg.tip_deflection()}
    ramp_load(seg, seg.set_tendon_tension, 0.0, tension, proto.load_ramp)
    seg.run(proto.settle_time)
    out["bent"] = seg.tip_deflection()
    ramp_vacuum(seg, vacuum, proto.ramp_time, proto.ramp_steps)
    seg.run(proto.settle_time)
    out["locked"] = seg.tip_deflection()
    ramp_load(seg, seg.set_tendon_tension, tension, 0.0, proto.load_ramp)
    seg.run(proto.settle_time)
    out["released"] = seg.tip_deflection()
    out.update(bend=out["bent"] - out["rest"], kept=out["released"] - out["rest"],
               jam_step=out["locked"] - out["bent"],
               release_step=out["released"] - out["locked"])
    return out


def reduced_jam_cycle(cfg: ReducedConfig, vacuum: float, release_force: float = 0.02,
                      record_time: float = 0.5, payload: float = 0.0,
                      proto: ReducedProtocol | None = None,
                      record: bool = False) -> dict[str, Any]:
    """:func:`jam_cycle` on the reduced model: ``shortening``, ``loaded_deflection`` (m),
    ``frequency`` (Hz), ``damping_ratio``, ``ring_misfit``, ``sag_axial`` and
    ``sag_transverse`` (m); with ``record`` also ``time`` and ``deflection`` (arrays).
    The ring-down runs on ``cfg``'s own damping with implicit midpoint at
    ``proto.dynamic_dt``."""
    proto = proto or ReducedProtocol()
    seg = _static(cfg, proto)
    seg.run(proto.settle_time)
    rest = _axial(seg)
    if vacuum > 0.0:
        ramp_vacuum(seg, vacuum, proto.ramp_time, proto.ramp_steps)
        seg.run(proto.settle_time)
    jammed = _axial(seg)
    d_j = seg.tip_deflection()
    nrm = seg.normal
    ramp_load(seg, lambda a: seg.set_tip_force(a * nrm), 0.0, release_force, proto.load_ramp)
    seg.run(proto.settle_time)
    d_load = seg.tip_deflection()
    dyn_cfg = cfg.with_(dt=proto.dynamic_dt, integrator="midpoint")
    dyn = _moved(seg, dyn_cfg)
    dyn.set_tip_force(np.zeros(seg.dim))
    n = int(round(record_time / proto.dynamic_dt))
    ts = (np.arange(n) + 1) * proto.dynamic_dt
    xs = np.empty(n)
    for k in range(n):
        dyn.step(1)
        xs[k] = dyn.tip_deflection()
    freq, zeta, misfit = ring_down(ts, xs, amplitude=d_load - d_j)
    out: dict[str, Any] = {"shortening": (rest - jammed) / cfg.length,
                           "loaded_deflection": d_load - d_j, "frequency": freq,
                           "damping_ratio": zeta, "ring_misfit": misfit,
                           "sag_axial": math.nan, "sag_transverse": math.nan}
    if payload > 0.0:
        back = _moved(dyn, seg.config)
        back.run(proto.settle_time)
        a0, d0 = _axial(back), back.tip_deflection()
        ramp_load(back, back.set_payload, 0.0, payload, proto.load_ramp)
        back.run(proto.settle_time)
        out["sag_axial"] = _axial(back) - a0
        out["sag_transverse"] = back.tip_deflection() - d0
    if record:
        out["time"], out["deflection"] = ts, xs
    return out


def _moved(seg: ReducedSegment, cfg: ReducedConfig) -> ReducedSegment:
    """A new segment of ``cfg`` (same geometry, other dt/damping/integrator) in ``seg``'s
    state."""
    st = seg.get_state()
    st["config"] = cfg
    new = ReducedSegment(cfg)
    new.set_state(st)
    return new


#: reduced runner of each protocol: (cfg, vacuum, args, proto) -> quantities
_RUNNERS: dict[str, Callable[..., dict]] = {
    "stiffness": lambda c, v, a, p: reduced_stiffness(c, v, proto=p, **a),
    "deflection": lambda c, v, a, p: reduced_deflection(c, v, proto=p, **a),
    "locking": lambda c, v, a, p: reduced_locking(c, v, proto=p, **a),
    "jam_cycle": lambda c, v, a, p: reduced_jam_cycle(c, v, proto=p, **a),
}
#: the DEM sweep measurement of each protocol
_DEM_MEASURE = {"stiffness": "stiffness", "deflection": "deflection",
                "locking": "jamgym.measure:locking", "jam_cycle": "jamgym.calibrate:jam_cycle"}
_UNITS = {"stiffness": "N/m", "deflection": "m", "axial": "m", "bend": "m", "kept": "m",
          "jam_step": "m", "release_step": "m", "shortening": "strain",
          "loaded_deflection": "m", "frequency": "Hz", "damping_ratio": "1",
          "sag_axial": "m", "sag_transverse": "m"}


# ====================================================================== data points
@dataclass(frozen=True)
class DataPoint:
    """One DEM number the reduced model is fitted to or checked against.

    Attributes:
        name: unique label, e.g. ``"stiffness v=0.5"``.
        protocol: ``"stiffness"``, ``"deflection"``, ``"locking"`` or ``"jam_cycle"``.
        vacuum: vacuum level of the run.
        args: protocol arguments beyond the vacuum (loads in N, kg; times in s).
        quantity: the result read (a key of the reduced runner's dict).
        dem: the DEM value (mean over ``seeds``), in :attr:`unit`.
        dem_sd: standard deviation over seeds (or the measurement's own error for one
            seed), same unit.
        seeds: packing seeds averaged.
        role: ``"fit"`` (a stage fits it), ``"heldout"`` (never fitted: a prediction)
            or ``"check"`` (reported, not fitted: the model has no parameter for it, or
            the DEM number is doubtful).
        stage: the fitting stage (``""`` unless ``role == "fit"``).
        source: where the DEM number comes from.
        weight: weight of its relative residual in the fit.
    """

    name: str
    protocol: str
    vacuum: float
    args: Mapping[str, float]
    quantity: str
    dem: float
    dem_sd: float
    seeds: tuple[int, ...]
    role: str
    stage: str = ""
    source: str = ""
    weight: float = 1.0

    def __post_init__(self) -> None:
        check_choice("DataPoint.protocol", self.protocol, tuple(_RUNNERS))
        check_choice("DataPoint.role", self.role, ("fit", "heldout", "check"))
        check_real("DataPoint.vacuum", self.vacuum, 0.0, 1.0)
        check_real("DataPoint.weight", self.weight, 0.0, None)
        object.__setattr__(self, "args", dict(self.args))
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))

    @property
    def unit(self) -> str:
        """Unit of :attr:`dem`."""
        return _UNITS.get(self.quantity, "")

    @property
    def run_key(self) -> tuple:
        """Points with the same key are read from one reduced run."""
        return (self.protocol, self.vacuum, tuple(sorted(self.args.items())))

    def to_dict(self) -> dict:
        """Plain dict (JSON)."""
        d = dataclasses.asdict(self)
        d["seeds"] = list(self.seeds)
        d["unit"] = self.unit
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> DataPoint:
        """Inverse of :meth:`to_dict` (extra keys, such as a stored model value, are
        ignored)."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def predict(cfg: ReducedConfig, points: Sequence[DataPoint],
            proto: ReducedProtocol | None = None) -> np.ndarray:
    """The reduced model's value of every point (NaN where its run diverged); points
    sharing a run are read from one run."""
    proto = proto or ReducedProtocol()
    runs: dict[tuple, dict | None] = {}
    out = np.empty(len(points))
    for i, p in enumerate(points):
        key = p.run_key
        if key not in runs:
            try:
                runs[key] = _RUNNERS[p.protocol](cfg, p.vacuum, dict(p.args), proto)
            except SimulationError:
                runs[key] = None
        r = runs[key]
        out[i] = math.nan if r is None else float(r[p.quantity])
    return out


def errors_pct(model: np.ndarray, points: Sequence[DataPoint]) -> np.ndarray:
    """``100 (model - dem) / |dem|`` per point."""
    dem = np.array([p.dem for p in points])
    return 100.0 * (np.asarray(model) - dem) / np.abs(dem)


# ====================================================================== fitting
@dataclass(frozen=True)
class Stage:
    """One fitting stage: the :class:`ReducedConfig` fields it fits (each with bounds and
    a transform: ``"log"`` for positive ones, ``"lin"``) and the name it gives the points
    it fits (:attr:`DataPoint.stage`). ``prior_weight``: weight of a weak pull of each
    (transformed) field toward its starting value, added to the residuals: it decides
    only where the data do not determine the fields (two loads that are both elastic
    leave the yield moment free, say)."""

    name: str
    params: tuple[tuple[str, float, float, str], ...]
    prior_weight: float = 1e-3

    @property
    def fields(self) -> tuple[str, ...]:
        """The fitted field names."""
        return tuple(p[0] for p in self.params)


STAGES: tuple[Stage, ...] = (
    Stage("vented", (("sleeve_EI_vented", 1e-7, 1e-1, "log"),
                     ("yield_moment_vented", 1e-7, 1.0, "log"))),
    Stage("stiffness", (("sleeve_EI_jammed", 1e-4, 1e3, "log"),
                        ("stiffness_exponent", 0.02, 20.0, "log"))),
    Stage("yield", (("yield_moment_jammed", 1e-5, 10.0, "log"),
                    ("hardening_ratio", 1e-4, 0.95, "log"),
                    ("yield_exponent", 0.02, 20.0, "log"))),
    Stage("shortening", (("shortening_jammed", -0.2, 0.2, "lin"),
                         ("shortening_exponent", 0.02, 20.0, "log"))),
    Stage("damping", (("damping_rate", 1e-3, 1e3, "log"),
                      ("bending_retardation", 1e-7, 0.1, "log"))),
)
#: the order the stages run in (vented and stiffness iterated)
STAGE_ORDER = ("shortening", "vented", "stiffness", "yield", "damping", "vented", "stiffness",
               "yield", "damping")


def _to_x(value: float, lo: float, hi: float, kind: str) -> float:
    value = min(max(value, lo), hi)
    return math.log(value) if kind == "log" else value


def _from_x(x: float, kind: str) -> float:
    return math.exp(x) if kind == "log" else x


def fit_stage(cfg: ReducedConfig, stage: Stage, points: Sequence[DataPoint],
              proto: ReducedProtocol | None = None, max_nfev: int = 200,
              ) -> tuple[ReducedConfig, dict]:
    """Fit ``stage``'s fields of ``cfg`` to ``points`` (weighted relative residuals,
    scipy's trust-region least squares in log or linear coordinates, from ``cfg``'s
    values). Returns the fitted config and a report (fields, cost, evaluations, status,
    the points' errors in %)."""
    from scipy.optimize import least_squares

    proto = proto or ReducedProtocol()
    pts = list(points)
    if not pts:
        raise ValueError(f"stage {stage.name!r} has no data points")
    dem = np.array([p.dem for p in pts])
    w = np.array([p.weight for p in pts])
    lo = np.array([_to_x(b, b, b, k) for _, b, _, k in stage.params])
    hi = np.array([_to_x(b, b, b, k) for _, _, b, k in stage.params])
    x0 = np.array([_to_x(getattr(cfg, n), a, b, k) for n, a, b, k in stage.params])
    x0 = np.clip(x0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))

    def config(x: np.ndarray) -> ReducedConfig:
        return cfg.with_(**{n: _from_x(float(v), k) for (n, _, _, k), v
                            in zip(stage.params, x, strict=True)})

    def residual(x: np.ndarray) -> np.ndarray:
        m = predict(config(x), pts, proto)
        r = w * (m - dem) / np.abs(dem)
        r = np.where(np.isfinite(r), r, 10.0)
        return np.concatenate([r, stage.prior_weight * (x - x0)])

    res = least_squares(residual, x0, bounds=(lo, hi), diff_step=1e-5, xtol=1e-10,
                        ftol=1e-12, gtol=1e-12, max_nfev=max_nfev)
    best = config(res.x)
    model = predict(best, pts, proto)
    at_bound = [n for (n, a, b, k), v in zip(stage.params, res.x, strict=True)
                if min(abs(v - _to_x(a, a, a, k)), abs(v - _to_x(b, b, b, k))) < 1e-6]
    report = {"stage": stage.name, "fields": {n: getattr(best, n) for n in stage.fields},
              "cost": float(res.cost), "nfev": int(res.nfev), "status": int(res.status),
              "message": str(res.message), "at_bound": at_bound,
              "points": [p.name for p in pts],
              "errors_pct": [float(e) for e in errors_pct(model, pts)]}
    return best, report


def fit(cfg: ReducedConfig, points: Sequence[DataPoint],
        proto: ReducedProtocol | None = None, order: Sequence[str] = STAGE_ORDER,
        log: Callable[[str], None] | None = None) -> tuple[ReducedConfig, list[dict]]:
    """Run the stages in ``order`` on the ``fit`` points assigned to each (a stage
    without points is skipped and reported). Returns the fitted config and the stage
    reports."""
    by_name = {s.name: s for s in STAGES}
    reports = []
    for name in order:
        stage = by_name[name]
        pts = [p for p in points if p.role == "fit" and p.stage == name]
        if not pts:
            reports.append({"stage": name, "skipped": "no DEM points"})
            continue
        cfg, rep = fit_stage(cfg, stage, pts, proto)
        reports.append(rep)
        if log is not None:
            errs = ", ".join(f"{n}: {e:+.2f} %" for n, e in
                             zip(rep["points"], rep["errors_pct"], strict=True))
            vals = ", ".join(f"{k}={v:.5g}" for k, v in rep["fields"].items())
            log(f"stage {name}: {vals} ({rep['nfev']} evaluations) -> {errs}")
    return cfg, reports


# ====================================================================== the DEM plan
@dataclass(frozen=True)
class DemTask:
    """A group of DEM sweep tasks of one protocol and one set of keywords.

    Attributes:
        name: folder name of its sweep tables under ``OUT/dem``.
        protocol: as :attr:`DataPoint.protocol`.
        vacuums: vacuum levels.
        seeds: packing seeds.
        kwargs: the DEM measurement's keywords (part of the cache key).
    """

    name: str
    protocol: str
    vacuums: tuple[float, ...]
    seeds: tuple[int, ...]
    kwargs: Mapping[str, Any]


#: finite tip loads, N: fitted, and held out (never fitted)
VENTED_LOADS = (0.05, 0.2)
VENTED_HELDOUT = (0.1,)
JAMMED_LOADS = (0.5, 1.0, 2.0)
JAMMED_HELDOUT = (0.75, 1.5)
#: jam_cycle keywords by vacuum: release force N, record s, payload kg
JAM_CYCLE = {0.0: {"release_force": 0.02, "record_time": 1.5, "payload": 0.0},
             0.5: {"release_force": 0.2, "record_time": 0.4, "payload": 0.0},
             1.0: {"release_force": 0.2, "record_time": 0.4, "payload": 0.05}}
#: the jam cycle at v = 1 with a small release force (small-load stiffness after jamming a
#: settled vented segment, the envs' path)
JAM_CYCLE_SMALL = {"release_force": 0.02, "record_time": 0.4, "payload": 0.0}
#: finite tip load at half vacuum, N (the yield law's exponent)
HALF_LOAD = 1.0
STIFFNESS_VACUUMS = (0.0, 0.25, 0.5, 0.75, 1.0)
REFERENCE_SEEDS = (0, 1, 2, 3, 4, 5)


def dem_plan(seed: int = 0, reference_seeds: Sequence[int] = REFERENCE_SEEDS
             ) -> list[DemTask]:
    """The DEM measurements of the planar calibration: stiffness at five vacuum levels
    and shape locking (1 N tendon) vented and jammed over ``reference_seeds`` (the
    committed sweeps' tasks), finite tip loads and :func:`jam_cycle` at packing ``seed``.
    Ordered by priority (the cheapest, most informative first)."""
    ref = tuple(int(s) for s in reference_seeds)
    s = (int(seed),)
    plan = [DemTask("stiffness", "stiffness", STIFFNESS_VACUUMS, ref, {}),
            DemTask("locking", "locking", (0.0, 1.0), ref, {})]
    plan += [DemTask(f"deflection_jammed_{f:g}N", "deflection", (1.0,), s,
                     {"tip_force": f}) for f in JAMMED_LOADS]
    plan += [DemTask("jam_cycle_jammed", "jam_cycle", (1.0,), s, JAM_CYCLE[1.0])]
    plan += [DemTask(f"deflection_vented_{f:g}N", "deflection", (0.0,), s,
                     {"tip_force": f}) for f in VENTED_LOADS]
    plan += [DemTask("jam_cycle_vented", "jam_cycle", (0.0,), s, JAM_CYCLE[0.0])]
    plan += [DemTask(f"deflection_jammed_{f:g}N", "deflection", (1.0,), s,
                     {"tip_force": f}) for f in JAMMED_HELDOUT]
    plan += [DemTask(f"deflection_vented_{f:g}N", "deflection", (0.0,), s,
                     {"tip_force": f}) for f in VENTED_HELDOUT]
    plan += [DemTask(f"deflection_half_{HALF_LOAD:g}N", "deflection", (0.5,), s,
                     {"tip_force": HALF_LOAD}),
             DemTask("jam_cycle_half", "jam_cycle", (0.5,), s, JAM_CYCLE[0.5]),
             DemTask("jam_cycle_jammed_small", "jam_cycle", (1.0,), s, JAM_CYCLE_SMALL)]
    return plan


#: the reduced protocol of the 3D calibration: the planar one with every time scaled by
#: the 3D segment's ``sqrt(mass_scaling)`` = 5 (and the background damping divided by
#: it, as :func:`jamgym.measure.default_damping` does)
PROTOCOL_3D = ReducedProtocol(static_dt=5e-3, dynamic_dt=1.25e-3, damping_rate=4.0,
                              settle_time=7.5)
#: 3D: jam_cycle keywords by vacuum (release force N, record s, payload kg), the DEM's
#: sample interval (s) of the ring-down, the finite tip loads (N), the stiffness vacuums
JAM_CYCLE_3D = {0.0: {"release_force": 0.05, "record_time": 5.0, "payload": 0.0},
                1.0: {"release_force": 0.5, "record_time": 2.0, "payload": 0.1}}
SAMPLE_DT_3D = 1.25e-3
VENTED_LOADS_3D = (0.2,)
JAMMED_LOADS_3D = (1.0, 2.0)
STIFFNESS_VACUUMS_3D = (0.0, 0.5, 1.0)
STIFFNESS_HELDOUT_3D = (0.75,)


def _deflection_points(r: Mapping, v: float, f: float, role: str, stage: str, seed: int,
                       src: str) -> list[DataPoint]:
    """The finite-tip-load points of DEM row ``r`` (``steady_deflection`` at vacuum ``v``,
    ``f`` N): its transverse deflection (``role``, ``stage``) and its axial motion (a
    check)."""
    return [DataPoint(f"deflection v={v:g} F={f:g}N", "deflection", v, {"tip_force": f},
                      "deflection", r["deflection"], r["deflection_err"], (seed,), role,
                      stage, src),
            DataPoint(f"deflection v={v:g} F={f:g}N axial", "deflection", v,
                      {"tip_force": f}, "axial", r["axial"], 0.0, (seed,), "check", "", src)]


def _jam_cycle_points(r: Mapping, v: float, args: Mapping, fit_damping: bool, seed: int,
                      src: str) -> list[DataPoint]:
    """The points of DEM row ``r`` (:func:`jam_cycle` at vacuum ``v`` with ``args``): the
    shortening (fitted, v > 0), the damping ratio (fitted if ``fit_damping``), frequency,
    loaded deflection and, with a payload, the axial sag (checks); non-finite ones
    dropped."""
    q_roles = [("damping_ratio", "fit" if fit_damping else "check",
                "damping" if fit_damping else ""), ("frequency", "check", ""),
               ("loaded_deflection", "check", "")]
    if v > 0:
        q_roles = [("shortening", "fit", "shortening")] + q_roles
    if args["payload"] > 0:
        q_roles += [("sag_axial", "check", "")]
    return [DataPoint(f"jam_cycle v={v:g} {q}", "jam_cycle", v, dict(args), q, float(r[q]),
                      0.0, (seed,), role, stage, src)
            for q, role, stage in q_roles
            if r.get(q) is not None and math.isfinite(float(r[q]))]


def dem_plan_3d(seed: int = 0) -> list[DemTask]:
    """The DEM measurements of the 3D calibration (packing ``seed``; no committed
    multi-seed sweeps exist in 3D): small-load stiffness at v = 0, 0.5, 1 (and 0.75, held
    out), :func:`jam_cycle` jammed (shortening, damping, payload sag) and vented, finite
    tip loads vented and jammed. Ordered by priority."""
    s = (int(seed),)
    kw = {"sample_dt": SAMPLE_DT_3D}
    plan = [DemTask("stiffness", "stiffness", STIFFNESS_VACUUMS_3D, s, {}),
            DemTask("jam_cycle_jammed", "jam_cycle", (1.0,), s, {**JAM_CYCLE_3D[1.0], **kw})]
    plan += [DemTask(f"deflection_jammed_{f:g}N", "deflection", (1.0,), s,
                     {"tip_force": f}) for f in JAMMED_LOADS_3D]
    plan += [DemTask(f"deflection_vented_{f:g}N", "deflection", (0.0,), s,
                     {"tip_force": f}) for f in VENTED_LOADS_3D]
    plan += [DemTask("jam_cycle_vented", "jam_cycle", (0.0,), s, {**JAM_CYCLE_3D[0.0], **kw}),
             DemTask("stiffness_heldout", "stiffness", STIFFNESS_HELDOUT_3D, s, {})]
    return plan


def dem_points_3d(rows: Mapping[str, list[dict]], seed: int = 0) -> list[DataPoint]:
    """The data points of the 3D calibration from the rows of :func:`run_dem` with
    :func:`dem_plan_3d` (a missing or failed measurement drops its points)."""
    pts: list[DataPoint] = []
    src = "jamgym calibrate --dim 3 DEM run (sweep cache)"

    def ok(name: str) -> list[dict]:
        return [r for r in rows.get(name, []) if r.get("status") == "ok"
                and r.get("seed") == seed]

    for r in ok("stiffness") + ok("stiffness_heldout"):
        v = float(r["vacuum"])
        if v in STIFFNESS_HELDOUT_3D:
            role, stage = "heldout", ""
        else:
            role, stage = "fit", "vented" if v == 0.0 else "stiffness"
        pts.append(DataPoint(f"stiffness v={v:g}", "stiffness", v, {"load": 0.02},
                             "stiffness", float(r["stiffness"]),
                             float(r.get("stiffness_err") or 0.0), (seed,), role, stage, src))
    for v, loads, stage in ((0.0, VENTED_LOADS_3D, "vented"), (1.0, JAMMED_LOADS_3D, "yield")):
        tag = "jammed" if v == 1.0 else "vented"
        for f in loads:
            for r in ok(f"deflection_{tag}_{f:g}N"):
                pts += _deflection_points(r, v, f, "fit", stage, seed, src)
    for v, tag in ((1.0, "jammed"), (0.0, "vented")):
        for r in ok(f"jam_cycle_{tag}"):
            pts += _jam_cycle_points(r, v, JAM_CYCLE_3D[v], True, seed, src)
    return pts


def import_reference(cache_dir: str | os.PathLike, base: SegmentConfig | None = None,
                     sources: Sequence[str | os.PathLike] | None = None) -> int:
    """Copy the rows of committed sweep tables (default :data:`REFERENCE_SWEEPS`, where
    they exist) into the sweep cache under their own keys, when no entry is there: a
    task of the same config, vacuum, seed, measurement and keywords is then read, not
    recomputed. A row's key is checked against the key this code computes for it, so a
    row of another protocol version or config is skipped. Returns the rows imported."""
    from .sweep import PROTOCOL, Cache, make_tasks, read_table

    base = SegmentConfig() if base is None else base
    srcs = [_REPO / s for s in REFERENCE_SWEEPS] if sources is None else \
        [Path(s) for s in sources]
    cache = Cache(cache_dir)
    n = 0
    for src in srcs:
        if not src.is_file():
            continue
        for r in read_table(src):
            measure = r.get("measure")
            try:
                task = make_tasks([{"vacuum": float(r["vacuum"])}], [int(r["seed"])],
                                  measure=measure, base=base)[0]
            except (KeyError, TypeError, ValueError):
                continue
            if task.key != r.get("key") or cache.get(task.key) is not None:
                continue
            skip = {"vacuum", "seed", "measure", "status", "error", "wall_time", "host",
                    "key", "cached"}
            result = {k: v for k, v in r.items() if k not in skip}
            if r["status"] == "ok":
                outcome = {"status": "ok", "result": result, "detail": None}
            else:
                outcome = {"status": "failed", "error": str(r.get("error"))}
            outcome.update(wall_time=r.get("wall_time"), host=r.get("host"),
                           imported_from=str(src.relative_to(_REPO) if src.is_relative_to(
                               _REPO) else src))
            cache.put(task.key, {"outcome": outcome, "point": task.point, "seed": task.seed,
                                 "measure": task.measure, "kwargs": task.kwargs,
                                 "config": task.config, "protocol": PROTOCOL})
            n += 1
    return n


def run_dem(out: str | os.PathLike, plan: Sequence[DemTask], base: SegmentConfig, *,
            backend: str = "local", workers: int | None = None, address: str | None = None,
            progress: bool = True, cached_only: bool = False,
            log: Callable[[str], None] | None = None) -> dict[str, list[dict]]:
    """Run (or read from ``out/cache``) every task group of ``plan`` through
    :func:`jamgym.sweep.run_sweep`; tables under ``out/dem/NAME``. ``cached_only``: skip
    the groups with a task not in the cache (no DEM runs). Returns the rows of each group
    by name."""
    from .sweep import Cache, make_tasks, run_sweep

    out = Path(out)
    rows = {}
    cache = Cache(out / "cache")
    for task in plan:
        if cached_only:
            keys = [t.key for t in make_tasks([{"vacuum": v} for v in task.vacuums],
                                              task.seeds, measure=_DEM_MEASURE[task.protocol],
                                              measure_kw=dict(task.kwargs), base=base)]
            if any(cache.get(k) is None for k in keys):
                if log is not None:
                    log(f"DEM {task.name}: not (all) in the cache, skipped")
                continue
        if log is not None:
            log(f"DEM {task.name}: {task.protocol} at v = "
                f"{', '.join(f'{v:g}' for v in task.vacuums)}, seeds "
                f"{', '.join(str(s) for s in task.seeds)}")
        res = run_sweep([{"vacuum": v} for v in task.vacuums], task.seeds,
                        measure=_DEM_MEASURE[task.protocol], measure_kw=dict(task.kwargs),
                        base=base, out=out / "dem" / task.name, cache=out / "cache",
                        backend=backend, workers=workers, address=address,
                        progress=progress)
        rows[task.name] = res.rows
        if log is not None:
            log(f"  {res.computed} computed, {res.cached} cached, {res.failed} failed "
                f"({res.wall_time:.0f} s)")
    return rows


def dem_records(cache_dir: str | os.PathLike, rows: Mapping[str, list[dict]], seed: int = 0,
                max_samples: int = 1500) -> dict[str, dict]:
    """The DEM free-vibration records of the :func:`jam_cycle` rows (from the sweep
    cache's full results), at most ``max_samples`` samples each, keyed by the name of
    their damping-ratio point."""
    from .sweep import Cache

    cache = Cache(cache_dir)
    out = {}
    for tag, name in (("jammed", "v=1"), ("vented", "v=0"), ("half", "v=0.5"),
                      ("jammed_small", "v=1 F=0.02N")):
        for r in rows.get(f"jam_cycle_{tag}", []):
            if r.get("status") != "ok" or r.get("seed") != seed:
                continue
            entry = cache.get(r["key"])
            det = (entry or {}).get("outcome", {}).get("detail") or {}
            if "time" not in det:
                continue
            step = max(1, -(-len(det["time"]) // max_samples))
            out[f"jam_cycle {name} damping_ratio"] = {
                "time": list(det["time"][::step]), "deflection": list(det["deflection"][::step])}
    return out


def _stats(vals: Sequence[float]) -> tuple[float, float]:
    a = np.asarray([v for v in vals if v is not None and math.isfinite(v)], dtype=float)
    if len(a) == 0:
        return math.nan, math.nan
    return float(a.mean()), float(a.std(ddof=1)) if len(a) > 1 else 0.0


def dem_points(rows: Mapping[str, list[dict]], seed: int = 0) -> list[DataPoint]:
    """The data points of the planar calibration from the DEM rows of :func:`run_dem`
    (a missing or failed measurement drops its points)."""
    pts: list[DataPoint] = []
    src = "jamgym calibrate DEM run (sweep cache)"
    ref_src = {"stiffness": REFERENCE_SWEEPS[0], "locking": REFERENCE_SWEEPS[1]}

    def ok(name: str) -> list[dict]:
        return [r for r in rows.get(name, []) if r.get("status") == "ok"]

    st = ok("stiffness")
    for v in STIFFNESS_VACUUMS:
        sel = [r for r in st if float(r["vacuum"]) == v]
        if not sel:
            continue
        m, sd = _stats([r["stiffness"] for r in sel])
        role, stage = ("fit", "vented") if v == 0.0 else \
            ("fit", "stiffness") if v in (0.5, 1.0) else ("heldout", "")
        pts.append(DataPoint(f"stiffness v={v:g}", "stiffness", v, {"load": 0.02},
                             "stiffness", m, sd, tuple(r["seed"] for r in sel), role, stage,
                             ref_src["stiffness"] + " (mean over seeds)"))
    lk = ok("locking")
    for v, q, role, stage in ((0.0, "bend", "check", ""), (0.0, "kept", "check", ""),
                              (1.0, "release_step", "check", ""),
                              (1.0, "jam_step", "check", ""), (1.0, "kept", "check", "")):
        sel = [r for r in lk if float(r["vacuum"]) == v]
        if not sel:
            continue
        if q == "jam_step":
            vals = [r["locked"] - r["bent"] for r in sel]
        elif q == "release_step":
            vals = [r["released"] - r["locked"] for r in sel]
        else:
            vals = [r[q] for r in sel]
        m, sd = _stats(vals)
        pts.append(DataPoint(f"locking v={v:g} {q}", "locking", v, {"tension": 1.0}, q, m,
                             sd, tuple(r["seed"] for r in sel), role, stage,
                             ref_src["locking"] + " (mean over seeds)"))
    for v, loads, held, stage in ((0.0, VENTED_LOADS, VENTED_HELDOUT, "vented"),
                                  (1.0, JAMMED_LOADS, JAMMED_HELDOUT, "yield")):
        for f in loads + held:
            tag = "jammed" if v == 1.0 else "vented"
            sel = [r for r in ok(f"deflection_{tag}_{f:g}N") if r["seed"] == seed]
            if not sel:
                continue
            role = "heldout" if f in held else "fit"
            pts += _deflection_points(sel[0], v, f, role, "" if role == "heldout" else stage,
                                      seed, src)
    sel = [r for r in ok(f"deflection_half_{HALF_LOAD:g}N") if r["seed"] == seed]
    if sel:
        pts.append(DataPoint(f"deflection v=0.5 F={HALF_LOAD:g}N", "deflection", 0.5,
                             {"tip_force": HALF_LOAD}, "deflection", sel[0]["deflection"],
                             sel[0]["deflection_err"], (seed,), "fit", "yield", src))
    sel = [r for r in ok("jam_cycle_jammed_small") if r["seed"] == seed]
    for r in sel:
        for q in ("loaded_deflection", "frequency", "damping_ratio"):
            pts.append(DataPoint(f"jam_cycle v=1 F=0.02N {q}", "jam_cycle", 1.0,
                                 JAM_CYCLE_SMALL, q, float(r[q]), 0.0, (seed,), "check", "",
                                 src))
    for v, tag in ((1.0, "jammed"), (0.0, "vented"), (0.5, "half")):
        sel = [r for r in ok(f"jam_cycle_{tag}") if r["seed"] == seed]
        if not sel:
            continue
        pts += _jam_cycle_points(sel[0], v, JAM_CYCLE[v], v in (0.0, 1.0), seed, src)
    return pts


# ====================================================================== calibration run
def _commit() -> tuple[str | None, bool | None]:
    """The repository's HEAD and whether its code (jamgym, envs, agents; not the shipped
    data) differs from it; (None, None) outside a git checkout."""
    try:
        sha = subprocess.run(["git", "-C", str(_REPO), "rev-parse", "HEAD"],
                             capture_output=True, text=True, timeout=10, check=True)
        dirty = subprocess.run(["git", "-C", str(_REPO), "status", "--porcelain",
                                "--untracked-files=no", "--", "jamgym", "envs", "agents",
                                ":!jamgym/data"], capture_output=True, text=True,
                               timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None, None
    return sha.stdout.strip(), bool(dirty.stdout.strip())


def initial_config(base: SegmentConfig, seed: int = 0, mass: float | None = None
                   ) -> ReducedConfig:
    """The reduced model of ``base`` (geometry, core and mass from
    :meth:`ReducedConfig.from_segment`, packing ``seed``) with the sleeve-law starting
    values of the fit."""
    return ReducedConfig.from_segment(
        base, mass=mass, seed=seed, sleeve_EI_vented=1e-3, yield_moment_vented=1e-3,
        sleeve_EI_jammed=1.0, stiffness_exponent=0.5, yield_moment_jammed=0.1,
        hardening_ratio=0.1, shortening_jammed=0.01, damping_rate=1.0,
        bending_retardation=1e-3)


def calibrate(out: str | os.PathLike, dim: int = 2, *, seed: int = 0,
              base: SegmentConfig | None = None, points: Sequence[DataPoint] | None = None,
              backend: str = "local", workers: int | None = None,
              address: str | None = None, reference: bool = True, progress: bool = True,
              plots: bool = True, records: Mapping[str, Mapping] | None = None,
              cached_only: bool = False,
              log: Callable[[str], None] | None = print) -> dict:
    """Calibrate the reduced model of ``base`` (default the planar ``SegmentConfig()``)
    and write ``out/reduced_2d.json`` and the plots (see the module docstring).

    ``points``: DEM data points to fit instead of running the DEM plan (e.g. those of
    the shipped calibration, :func:`load_calibration`; ``records``: their free-vibration
    records, by point name); otherwise the plan
    (:func:`dem_plan`) runs through the sweep cache ``out/cache``, the committed
    reference rows imported first unless ``reference`` is False (``cached_only``: only
    the measurements already in the cache, no DEM runs). Returns the JSON document."""
    dim = check_int("dim", dim, 2, 3)
    seed = check_int("seed", seed, 0, None)
    records = dict(records or {})
    dem_runs: dict = {}
    base = SegmentConfig(dim=dim) if base is None else base
    if base.dim != dim:
        raise ValueError(f"base.dim={base.dim}: calibrate --dim {dim} needs a {dim}D config")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    say = log or (lambda s: None)
    if points is None:
        if reference and dim == 2:
            n = import_reference(out / "cache", base)
            say(f"imported {n} committed DEM rows into {out / 'cache'}")
        plan = dem_plan(seed) if dim == 2 else dem_plan_3d(seed)
        rows = run_dem(out, plan, base, backend=backend, workers=workers,
                       address=address, progress=progress, cached_only=cached_only,
                       log=say)
        points = dem_points(rows, seed) if dim == 2 else dem_points_3d(rows, seed)
        records = dem_records(out / "cache", rows, seed)
        dem_runs = {name: {"tasks": len(rs), "ok": sum(r.get("status") == "ok" for r in rs),
                           "wall_time_s": float(sum(r.get("wall_time") or 0.0 for r in rs)),
                           "sim_time_s": float(sum(r.get("sim_time") or 0.0 for r in rs))}
                    for name, rs in rows.items()}
    points = list(points)
    proto = ReducedProtocol() if dim == 2 else PROTOCOL_3D
    cfg0 = initial_config(base, seed)
    if dim == 3:  # the time step of the 3D envs (its dynamics are 5 times slower)
        cfg0 = cfg0.with_(dt=5e-3)
    say(f"fitting {sum(p.role == 'fit' for p in points)} points "
        f"({len(points)} in all); reduced mass {cfg0.mass:.5g} kg")
    cfg, reports = fit(cfg0, points, proto, log=say)
    model = predict(cfg, points, proto)
    err = errors_pct(model, points)
    fitted_fields = sorted({f for s in STAGES for f in s.fields})
    doc = {
        "schema": "jamgym.reduced-calibration",
        "schema_version": SCHEMA_VERSION,
        "dim": dim,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "code_commit": _commit()[0],
        "code_dirty": _commit()[1],
        "dem_config": repr(base),
        "dem_config_fields": base.to_dict(),
        "dem_seed": seed,
        "protocol": dataclasses.asdict(proto),
        "fitted": {f: getattr(cfg, f) for f in fitted_fields},
        "config": cfg.to_dict(),
        "stages": reports,
        "points": [p.to_dict() | {"model": float(m), "error_pct": float(e)}
                   for p, m, e in zip(points, model, err, strict=True)],
        "summary": _summary(points, err),
        "dem_runs": dem_runs,
        "records": records,
    }
    path = out / f"reduced_{dim}d.json"
    path.write_text(json.dumps(_json(doc), indent=1, allow_nan=True))
    say(f"wrote {path}")
    if plots:
        for p in write_plots(doc, out):
            say(f"wrote {p}")
    return doc


def _summary(points: Sequence[DataPoint], err: np.ndarray) -> dict:
    out = {}
    for role in ("fit", "heldout", "check"):
        e = [abs(x) for p, x in zip(points, err, strict=True) if p.role == role]
        out[role] = {"n": len(e), "max_abs_error_pct": float(max(e)) if e else None,
                     "median_abs_error_pct": float(np.median(e)) if e else None}
    return out


def _json(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


# ====================================================================== shipped parameters
def load_calibration(dim: int = 2, path: str | os.PathLike | None = None) -> dict:
    """The calibration document (default: the one shipped in ``jamgym/data``), checked
    for its schema."""
    dim = check_int("dim", dim, 2, 3)
    if path is None:
        path = DATA_DIR / f"reduced_{dim}d.json"
        if not path.is_file():
            raise ValueError(f"dim={dim}: no calibration of the {dim}D reduced model ships "
                             f"with jamgym (no {path.name}); only the planar one (dim=2)")
    doc = json.loads(Path(path).read_text())
    if doc.get("schema") != "jamgym.reduced-calibration" or \
            doc.get("schema_version") != SCHEMA_VERSION:
        raise ValueError(f"{path}: not a jamgym reduced calibration of schema version "
                         f"{SCHEMA_VERSION} (schema {doc.get('schema')!r}, version "
                         f"{doc.get('schema_version')!r})")
    return doc


def _config_of(doc: Mapping) -> ReducedConfig:
    """The :class:`ReducedConfig` a calibration document records (its JSON lists back to
    tuples)."""
    d = dict(doc["config"])
    for k in ("axis", "gravity", "tendon_angles"):
        if d.get(k) is not None:
            d[k] = tuple(d[k])
    return ReducedConfig(**d)


def calibrated_config(dim: int = 2, segment_config: SegmentConfig | None = None,
                      **changes) -> ReducedConfig:
    """The :class:`ReducedConfig` calibrated on the DEM default (shipped JSON), with
    ``changes`` applied (e.g. ``dt``). ``segment_config``: the DEM config the reduced
    model stands for; a ``ValueError`` names every field in which it differs from the
    calibrated one (the reduced model is not calibrated for it)."""
    doc = load_calibration(dim)
    if segment_config is not None:
        ref = doc["dem_config_fields"]
        mine = json.loads(json.dumps(_json(segment_config.to_dict())))
        diff = [f"{k}={mine.get(k)!r} (calibrated: {v!r})" for k, v in ref.items()
                if mine.get(k) != v]
        # fields the calibration predates appear in to_dict only away from their default
        diff += [f"{k}={v!r} (calibrated: its default)" for k, v in mine.items()
                 if k not in ref]
        if diff:
            name = "SegmentConfig()" if dim == 2 else "SegmentConfig(dim=3)"
            raise ValueError(f"the {dim}D reduced model is calibrated for {name} only; "
                             "this config differs in " + ", ".join(diff))
    cfg = _config_of(doc)
    return cfg.with_(**changes) if changes else cfg


def shipped_points(dim: int = 2) -> list[DataPoint]:
    """The DEM data points stored in the shipped calibration."""
    return [DataPoint.from_dict(p) for p in load_calibration(dim)["points"]]


# ====================================================================== plots
def write_plots(doc: Mapping, out: str | os.PathLike) -> list[Path]:
    """One PNG per protocol (DEM against the fitted model) from a calibration document:
    ``cal_stiffness.png``, ``cal_deflection.png``, ``cal_locking.png``,
    ``cal_shortening_sag.png``, ``cal_vibration.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    cfg = _config_of(doc)
    proto = ReducedProtocol(**doc["protocol"])
    pts = [p for p in doc["points"]]
    paths = []
    colours = {"fit": "C0", "heldout": "C3", "check": "C2"}

    def by(protocol: str) -> list[dict]:
        return [p for p in pts if p["protocol"] == protocol]

    def dem_marker(ax, x, p, scale=1.0):
        ax.errorbar([x], [p["dem"] * scale], yerr=[p["dem_sd"] * scale], fmt="o",
                    color=colours[p["role"]], capsize=3, ms=6,
                    label=f"DEM ({p['role']})")

    def legend(ax):
        h, lab = ax.get_legend_handles_labels()
        seen = {}
        for hh, ll in zip(h, lab, strict=True):
            seen.setdefault(ll, hh)
        ax.legend(seen.values(), seen.keys(), fontsize=7)

    # stiffness against vacuum
    sp = by("stiffness")
    if sp:
        fig, ax = plt.subplots(figsize=(6, 4.5))
        vs = np.linspace(0.0, 1.0, 21)
        ks = [reduced_stiffness(cfg, v, proto=proto)["stiffness"] for v in vs]
        ax.plot(vs, ks, "k-", lw=1, label="reduced model")
        for p in sp:
            dem_marker(ax, p["vacuum"], p)
        ax.set_yscale("log")
        ax.set_xlabel("vacuum level v")
        ax.set_ylabel("small-load tip stiffness (N/m)")
        ax.set_title("tip stiffness, hanging, +-0.02 N (DEM: mean +- sd over seeds)",
                     fontsize=9)
        legend(ax)
        paths.append(_save(fig, out / "cal_stiffness.png"))
    # finite loads
    dp = [p for p in by("deflection") if p["quantity"] == "deflection"]
    if dp:
        vac = sorted({p["vacuum"] for p in dp})
        fig, axes = plt.subplots(1, len(vac), figsize=(5 * len(vac), 4.5), squeeze=False)
        for ax, v in zip(axes[0], vac, strict=True):
            sel = [p for p in dp if p["vacuum"] == v]
            fmax = 1.15 * max(p["args"]["tip_force"] for p in sel)
            fs = np.linspace(fmax / 20, fmax, 12)
            ds = [reduced_deflection(cfg, v, tip_force=f, proto=proto)["deflection"]
                  for f in fs]
            ax.plot(fs, 1e3 * np.asarray(ds), "k-", lw=1, label="reduced model")
            for p in sel:
                dem_marker(ax, p["args"]["tip_force"], p, 1e3)
            ax.set_xlabel("tip force (N)")
            ax.set_ylabel("steady tip deflection (mm)")
            ax.set_title(f"finite tip loads, v = {v:g} (DEM seed {sel[0]['seeds'][0]})",
                         fontsize=9)
            legend(ax)
        paths.append(_save(fig, out / "cal_deflection.png"))
    # locking
    lp = by("locking")
    if lp:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        names = [p["name"].replace("locking ", "") for p in lp]
        x = np.arange(len(lp))
        ax.bar(x - 0.2, [1e3 * p["dem"] for p in lp], 0.4,
               yerr=[1e3 * p["dem_sd"] for p in lp], capsize=3,
               color=[colours[p["role"]] for p in lp], label="DEM (mean +- sd, seeds)")
        ax.bar(x + 0.2, [1e3 * p["model"] for p in lp], 0.4, color="0.3",
               label="reduced model")
        ax.set_xticks(x, names, fontsize=7, rotation=15)
        ax.set_ylabel("tip deflection (mm)")
        ax.set_title("shape locking: 1 N tendon, jam, release (colour: fit / check)",
                     fontsize=9)
        ax.axhline(0, color="0.5", lw=0.5)
        ax.legend(fontsize=7)
        paths.append(_save(fig, out / "cal_locking.png"))
    # shortening and payload sag
    jp = [p for p in by("jam_cycle") if p["quantity"] in ("shortening", "sag_axial")] + \
        [p for p in by("deflection") if p["quantity"] == "axial"]
    if jp:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        x = np.arange(len(jp))
        sc = [1e3 if p["unit"] == "m" else 1e2 for p in jp]
        ax.bar(x - 0.2, [s * p["dem"] for s, p in zip(sc, jp, strict=True)], 0.4,
               color=[colours[p["role"]] for p in jp], label="DEM (seed 0)")
        ax.bar(x + 0.2, [s * p["model"] for s, p in zip(sc, jp, strict=True)], 0.4,
               color="0.3", label="reduced model")
        ax.set_xticks(x, [p["name"].replace("jam_cycle ", "").replace("deflection ", "") +
                          (" (%)" if p["unit"] == "strain" else " (mm)") for p in jp],
                      fontsize=6, rotation=20)
        ax.axhline(0, color="0.5", lw=0.5)
        ax.set_title("jam shortening (strain, %), axial tip motion under loads (mm)",
                     fontsize=9)
        ax.legend(fontsize=7)
        paths.append(_save(fig, out / "cal_shortening_sag.png"))
    # free vibration: records from the DEM cache when present, else the numbers only
    vp = [p for p in by("jam_cycle") if p["quantity"] == "damping_ratio"]
    if vp:
        fig, axes = plt.subplots(1, len(vp), figsize=(5 * len(vp), 4.2), squeeze=False)
        for ax, p in zip(axes[0], vp, strict=True):
            r = reduced_jam_cycle(cfg, p["vacuum"], proto=proto, record=True,
                                  **{k: v for k, v in p["args"].items() if k != "payload"})
            rec = (doc.get("records") or {}).get(p["name"])
            if rec:
                ax.plot(rec["time"], 1e3 * (np.asarray(rec["deflection"]) -
                                             rec["deflection"][-1]), color="C0", lw=0.8,
                        label="DEM")
            ax.plot(r["time"], 1e3 * (r["deflection"] - r["deflection"][-1]), "k-",
                    lw=0.8, label="reduced model")
            fdem = next((q["dem"] for q in by("jam_cycle") if q["vacuum"] == p["vacuum"]
                         and q["args"] == p["args"] and q["quantity"] == "frequency"),
                        math.nan)
            ax.set_title(f"free vibration v = {p['vacuum']:g}, release "
                         f"{p['args']['release_force']:g} N: DEM f = {fdem:.3g} Hz, "
                         f"zeta = {p['dem']:.3g}; model f = {r['frequency']:.3g} Hz, "
                         f"zeta = {r['damping_ratio']:.3g}", fontsize=7)
            ax.set_xlabel("time after release (s)")
            ax.set_ylabel("tip deflection - final (mm)")
            ax.legend(fontsize=7)
        paths.append(_save(fig, out / "cal_vibration.png"))
    return paths


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
