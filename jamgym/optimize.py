"""The compliance-rigidity trade-off: a multi-objective search over segment designs.

A design is a set of :class:`SegmentConfig` fields (by default bead radius, packing
fraction, friction, membrane modulus and sleeve thickness, :data:`SPACE`). Its two
objectives are the tip stiffness vented (``v = 0``; lower is more compliant) and jammed
(``v = vacuum``; higher is more rigid), both measured by
:func:`jamgym.measure.tip_stiffness` through :func:`jamgym.sweep.run_sweep`, so the
measurements are cached and run on the same local or Ray workers as a sweep. The search
is Optuna's multi-objective TPE sampler (or NSGA-II, or random), asked for ``batch``
designs at a time so that the workers stay busy.

Mass budget: a design heavier than ``mass_budget`` (the physical mass of the planar
slice, :attr:`Segment.mass`; default: the default design's) is rejected before any
simulation (recorded as ``over budget``); so is a design the segment cannot be built
with (beads that do not fit at that packing fraction, a sleeve thinner than a bead).
Neither counts toward ``n_trials``, the number of designs measured.

The result's Pareto front holds the measured designs that no other measured design beats
in both objectives. The default design and the proposal's (:meth:`SegmentConfig.proposal`)
are measured by the same function and marked on the plot.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ._checks import check_bool, check_int, check_real
from .segment import Segment, SegmentConfig
from .sweep import make_backend, run_sweep, write_table

__all__ = ["SPACE", "Dimension", "OptimizeResult", "design_mass", "pareto_front",
           "optimize", "plot_front"]


@dataclasses.dataclass(frozen=True)
class Dimension:
    """One searched field: ``low``..``high`` in SI units, sampled on a log scale if
    ``log``."""

    low: float
    high: float
    log: bool = False

    def __post_init__(self) -> None:
        check_real("Dimension.low", self.low)
        check_real("Dimension.high", self.high)
        check_bool("Dimension.log", self.log)
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise ValueError(f"Dimension low={self.low!r}, high={self.high!r}: need "
                             "finite low < high")
        if self.log and self.low <= 0:
            raise ValueError(f"Dimension low={self.low!r} must be > 0 on a log scale")


#: The default design space (SI units).
SPACE: dict[str, Dimension] = {
    "bead_radius": Dimension(1.5e-3, 2.75e-3),
    "packing_fraction": Dimension(0.62, 0.72),
    "friction": Dimension(0.1, 0.8),
    "membrane_youngs_modulus": Dimension(0.5e6, 4e6, log=True),
    "sleeve_thickness": Dimension(6e-3, 12e-3),
}


def design_mass(config: SegmentConfig, seed: int = 0) -> float:
    """Physical mass of the segment built from ``config`` (packing ``seed``), kg. Raises
    ``ValueError`` when the design cannot be built."""
    return Segment(config, seed=seed, relax=False).mass


def pareto_front(vented: Sequence[float], jammed: Sequence[float]) -> np.ndarray:
    """Indices of the non-dominated points (``vented`` lower and ``jammed`` higher are
    better), ordered by ``vented``."""
    v = np.asarray(vented, dtype=float)
    j = np.asarray(jammed, dtype=float)
    keep = []
    for i in range(len(v)):
        if not (np.isfinite(v[i]) and np.isfinite(j[i])):
            continue
        dominated = np.any((v <= v[i]) & (j >= j[i]) & ((v < v[i]) | (j > j[i])))
        if not dominated:
            keep.append(i)
    return np.array(sorted(keep, key=lambda i: (v[i], -j[i])), dtype=int)


@dataclasses.dataclass
class OptimizeResult:
    """What :func:`optimize` found.

    Attributes:
        trials: one dict per design tried (parameters, ``mass``, ``status``: ``ok``,
            ``failed``, ``over budget`` or ``invalid``, ``k_vented``, ``k_jammed`` and
            their errors, ``ratio``).
        front: the Pareto-optimal rows of ``trials``, by increasing ``k_vented``.
        references: the default and proposal designs, measured the same way.
        mass_budget: kg.
        wall_time: s.
        out: output folder or ``None``.
    """

    trials: list[dict]
    front: list[dict]
    references: list[dict]
    mass_budget: float
    wall_time: float
    out: Path | None = None


def _measure_designs(base: SegmentConfig, designs: Sequence[Mapping], seeds: Sequence[int],
                     vacuum: float, backend, cache_dir: Path | None,
                     measure_kw: Mapping | None) -> list[dict]:
    """Vented and jammed stiffness (means over seeds) of each design (``base`` with the
    design's fields), all measured in one sweep."""
    points = [{**d, "vacuum": v} for d in designs for v in (0.0, float(vacuum))]
    res = run_sweep(points, seeds, base=base, cache=cache_dir, backend=backend,
                    measure_kw=measure_kw, progress=False)
    per = 2 * len(seeds)
    out = []
    for i in range(len(designs)):
        rs = res.rows[i * per:(i + 1) * per]
        ok = [r for r in rs if r["status"] == "ok"]
        if len(ok) < len(rs):
            err = next(r["error"] for r in rs if r["status"] != "ok")
            out.append({"status": "failed", "error": err})
            continue
        k0 = [r["stiffness"] for r in ok if r["vacuum"] == 0.0]
        k1 = [r["stiffness"] for r in ok if r["vacuum"] != 0.0]
        e0 = [r["stiffness_err"] for r in ok if r["vacuum"] == 0.0]
        e1 = [r["stiffness_err"] for r in ok if r["vacuum"] != 0.0]
        kv, kj = float(np.mean(k0)), float(np.mean(k1))
        out.append({"status": "ok", "error": None, "k_vented": kv, "k_jammed": kj,
                    "k_vented_err": float(np.sqrt(np.mean(np.square(e0)))),
                    "k_jammed_err": float(np.sqrt(np.mean(np.square(e1)))),
                    "k_vented_sd": float(np.std(k0, ddof=1)) if len(k0) > 1 else 0.0,
                    "k_jammed_sd": float(np.std(k1, ddof=1)) if len(k1) > 1 else 0.0,
                    "ratio": kj / kv,
                    "converged": all(bool(r.get("converged")) for r in ok)})
    return out


def optimize(n_trials: int = 40, *, space: Mapping[str, Dimension] | None = None,
             mass_budget: float | None = None, seeds: Sequence[int] = (0,),
             base: SegmentConfig | None = None, vacuum: float = 1.0, sampler: str = "tpe",
             batch: int | None = None, seed: int = 0, out: str | os.PathLike | None = None,
             backend: str | Any = "local", workers: int | None = None,
             address: str | None = None, measure_kw: Mapping | None = None,
             progress: bool = True, references: bool = True,
             max_rejects: int | None = None) -> OptimizeResult:
    """Search ``space`` for the Pareto front of (vented stiffness, jammed stiffness).

    Args:
        n_trials: designs to measure (rejected designs do not count).
        space: field -> :class:`Dimension` (default :data:`SPACE`).
        mass_budget: largest allowed segment mass, kg (default: ``base``'s mass).
        seeds: packing seeds per design (objectives are means over them).
        base: the design the searched fields modify (default ``SegmentConfig()``).
        vacuum: the jammed vacuum level.
        sampler: ``"tpe"`` (multi-objective TPE), ``"nsga2"`` or ``"random"``.
        batch: designs asked for at once (default: the number of workers; each design
            is two measurements per seed).
        seed: sampler seed (the search is deterministic for a seed; rerunning it with the
            same ``out`` takes every measurement from the cache).
        out: output folder (``cache/``, ``trials.csv``, ``pareto.csv``, ``pareto.png``,
            ``optimize.json``).
        backend, workers, address: as for :func:`jamgym.sweep.run_sweep`.
        measure_kw: keywords of :func:`jamgym.measure.tip_stiffness`.
        progress: progress bar.
        references: also measure the default and the proposal's design.
        max_rejects: give up after this many rejected designs (default ``20 n_trials``).
    """
    try:
        import optuna
    except ImportError as err:
        raise ImportError("jamgym optimize needs Optuna: pip install 'jamgym[sweep]'") from err
    t0 = time.perf_counter()
    space = dict(SPACE if space is None else space)
    base = SegmentConfig() if base is None else base
    fields = {f.name for f in dataclasses.fields(SegmentConfig)}
    for name, dim in space.items():
        if name not in fields:
            raise ValueError(f"space: {name!r} is not a SegmentConfig field")
        if not isinstance(dim, Dimension):
            raise TypeError(f"space[{name!r}] must be a Dimension, got {dim!r}")
    check_int("n_trials", n_trials, 1, None)
    seeds = [check_int(f"seeds[{i}]", s, 0, None) for i, s in enumerate(seeds)]
    if not seeds:
        raise ValueError("seeds=[] must hold at least one packing seed")
    if batch is not None:
        check_int("batch", batch, 1, None)
    budget = design_mass(base, seeds[0]) if mass_budget is None else float(mass_budget)
    if not budget > 0:
        raise ValueError(f"mass_budget={mass_budget!r} must be > 0 kg")
    max_rejects = 20 * n_trials if max_rejects is None else int(max_rejects)
    out = None if out is None else Path(out)
    cache_dir = None if out is None else out / "cache"
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    if sampler == "tpe":
        smp = optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=True,
                                         n_startup_trials=max(4, n_trials // 4))
    elif sampler == "nsga2":
        smp = optuna.samplers.NSGAIISampler(seed=seed, population_size=max(4, n_trials // 5))
    elif sampler == "random":
        smp = optuna.samplers.RandomSampler(seed=seed)
    else:
        raise ValueError(f"sampler={sampler!r} must be 'tpe', 'nsga2' or 'random'")
    study = optuna.create_study(directions=["minimize", "maximize"], sampler=smp)
    own = isinstance(backend, str)
    be = make_backend(backend, workers, address) if own else backend
    batch = max(1, be.workers) if batch is None else int(batch)
    trials: list[dict] = []
    refs: list[dict] = []
    n_ok = n_rej = 0
    bar = None
    try:
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=n_trials, desc=f"optimize ({be.name})", unit="design",
                       dynamic_ncols=True)
        while n_ok < n_trials and n_rej <= max_rejects:
            asked, designs = [], []
            while len(designs) < min(batch, n_trials - n_ok) and n_rej <= max_rejects:
                tr = study.ask()
                params = {n: tr.suggest_float(n, d.low, d.high, log=d.log)
                          for n, d in space.items()}
                row = {"trial": tr.number, **params}
                try:
                    cfg = base.with_(**params)
                    row["mass"] = design_mass(cfg, seeds[0])
                except ValueError as err:
                    row.update(status="invalid", error=str(err), mass=math.nan)
                else:
                    if row["mass"] > budget:
                        row.update(status="over budget",
                                   error=f"mass {row['mass']:.4g} kg > {budget:.4g} kg")
                if "status" in row:
                    study.tell(tr, state=optuna.trial.TrialState.FAIL)
                    trials.append(row)
                    n_rej += 1
                    continue
                asked.append((tr, row))
                designs.append(params)
            if not designs:
                break
            for (tr, row), m in zip(asked, _measure_designs(base, designs, seeds, vacuum, be,
                                                            cache_dir, measure_kw), strict=True):
                row.update(m)
                if m["status"] == "ok":
                    study.tell(tr, [m["k_vented"], m["k_jammed"]])
                else:
                    study.tell(tr, state=optuna.trial.TrialState.FAIL)
                trials.append(row)
                n_ok += 1
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(rejected=n_rej)
        if references:
            for name, cfg in (("default", base), ("proposal", SegmentConfig.proposal())):
                m = _measure_designs(cfg, [{}], seeds, vacuum, be, cache_dir, measure_kw)[0]
                refs.append({"design": name, **{n: getattr(cfg, n) for n in space},
                             "mass": design_mass(cfg, seeds[0]), **m})
    finally:
        if bar is not None:
            bar.close()
        if own:
            be.close()
    ok = [r for r in trials if r.get("status") == "ok"]
    idx = pareto_front([r["k_vented"] for r in ok], [r["k_jammed"] for r in ok])
    front = [ok[i] for i in idx]
    res = OptimizeResult(trials=trials, front=front, references=refs, mass_budget=budget,
                         wall_time=time.perf_counter() - t0, out=out)
    if out is not None:
        write_table(trials, out, "trials")
        write_table(front, out, "pareto")
        if refs:
            write_table(refs, out, "references")
        (out / "optimize.json").write_text(json.dumps({
            "n_trials": n_trials, "space": {n: dataclasses.asdict(d) for n, d in space.items()},
            "mass_budget": budget, "seeds": seeds, "vacuum": vacuum, "sampler": sampler,
            "seed": seed, "measured": n_ok, "rejected": n_rej,
            "wall_time": res.wall_time}, indent=1))
        plot_front(res, out / "pareto.png")
    return res


def plot_front(result: OptimizeResult, path: str | os.PathLike) -> Path:
    """Every measured design, the Pareto front and the reference designs (log-log: vented
    against jammed stiffness); left the searched designs, right an overview that also
    holds the reference designs (the proposal's lies far from the others)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in result.trials if r.get("status") == "ok"]
    refs = [r for r in result.references if r.get("status") == "ok"]
    fig, axes = plt.subplots(1, 2, figsize=(11.5, 4.8))
    marks = {"default": ("*", "C1", 220), "proposal": ("D", "k", 70)}
    sc = None
    for ax in axes:
        if ok:
            sc = ax.scatter([r["k_vented"] for r in ok], [r["k_jammed"] for r in ok],
                            c=[r["mass"] * 1e3 for r in ok], cmap="viridis", s=22,
                            label=f"designs measured ({len(ok)})")
        if result.front:
            ax.step([r["k_vented"] for r in result.front],
                    [r["k_jammed"] for r in result.front], where="post", color="C3", lw=1.5,
                    label="Pareto front")
        for r in refs:
            m, c, size = marks.get(r["design"], ("s", "C2", 60))
            ax.scatter([r["k_vented"]], [r["k_jammed"]], marker=m, color=c, s=size,
                       edgecolor="k", zorder=5,
                       label=f"{r['design']} design (jammed/vented {r['ratio']:.3g})")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.set_xlabel("vented tip stiffness (N/m): lower is more compliant")
    pts = ok + [r for r in refs if r["design"] == "default"]
    if pts:
        kv = [r["k_vented"] for r in pts]
        kj = [r["k_jammed"] for r in pts]
        axes[0].set_xlim(min(kv) / 1.3, max(kv) * 1.3)
        axes[0].set_ylim(min(kj) / 1.3, max(kj) * 1.3)
    allp = ok + refs
    if allp:
        lo = min(min(r["k_vented"] for r in allp), min(r["k_jammed"] for r in allp)) / 2
        hi = max(max(r["k_vented"] for r in allp), max(r["k_jammed"] for r in allp)) * 2
        xs = np.array([lo, hi])
        for ratio in (1, 10, 100, 1000):
            axes[1].plot(xs, ratio * xs, color="0.8", lw=0.8, zorder=0)
            if lo * ratio * 1.5 < hi:
                axes[1].text(lo * 1.5, lo * 1.5 * ratio * 1.3, f"jammed = {ratio}x vented",
                             color="0.5", fontsize=7)
        axes[1].set_xlim(lo, hi)
        axes[1].set_ylim(lo, hi)
    axes[0].set_ylabel("jammed tip stiffness (N/m): higher is more rigid")
    axes[0].set_title(f"searched designs, mass <= {result.mass_budget * 1e3:.0f} g")
    axes[1].set_title("overview with the reference designs")
    axes[1].legend(fontsize=7, loc="lower right")
    if sc is not None:
        fig.colorbar(sc, ax=axes[1], label="mass of the slice (g)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
