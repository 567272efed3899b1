"""Plots of a sweep's tidy table (matplotlib, Agg backend, PNG files).

Every plot averages over packing seeds (the mean, with error bars spanning the seeds'
range) and leaves failed rows out. What is drawn depends on what the sweep varied:

- ``<q>_vs_vacuum.png``: the quantity against vacuum, one line per design;
- ``<q>_vs_<param>.png``: against each varied design parameter, one line per vacuum
  level (the other parameters at each of their values; parameters that vary together
  with it, as in a points file, ride along);
- ``heatmap_<a>_<b>.png``: over two independently varied parameters (vacuum included),
  one panel per value combination of the rest, log colour scale for the stiffness; a
  cell whose every seed failed (a design that cannot be built, say) reads "failed";
- ``ratio.png``: the jammed/vented stiffness ratio (highest vacuum over vacuum 0) per
  design, per seed, then averaged.
"""

from __future__ import annotations

import itertools
import math
import os
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

__all__ = ["plot_sweep", "aggregate", "ratios", "LABELS"]

LABELS = {
    "stiffness": "tip stiffness (N/m)",
    "deflection": "tip deflection (m)",
    "vacuum": "vacuum level v",
    "bead_radius": "bead radius (m)",
    "packing_fraction": "packing fraction",
    "friction": "friction coefficient",
    "membrane_youngs_modulus": "membrane E (Pa)",
    "sleeve_thickness": "sleeve thickness (m)",
    "ratio": "jammed / vented stiffness",
}


def _label(name: str) -> str:
    return LABELS.get(name, name)


def _varied(rows: Sequence[Mapping], params: Sequence[str]) -> list[str]:
    return [p for p in params if len({r.get(p) for r in rows}) > 1]


def _determines(rows: Sequence[Mapping], p: str, q: str) -> bool:
    """Each value of ``p`` comes with one value of ``q`` (co-varied, as in a points file
    that scales the sleeve with the bead radius)."""
    seen: dict = {}
    for r in rows:
        if seen.setdefault(r.get(p), r.get(q)) != r.get(q):
            return False
    return True


def aggregate(rows: Sequence[Mapping], keys: Sequence[str], quantity: str) -> dict:
    """``{key values: (mean, std, n, min, max)}`` of ``quantity`` over the ok rows sharing
    the values of ``keys`` (the seeds, typically)."""
    groups: dict = defaultdict(list)
    for r in rows:
        if r.get("status") == "ok" and r.get(quantity) is not None:
            groups[tuple(r.get(k) for k in keys)].append(float(r[quantity]))
    return {k: (float(np.mean(v)), float(np.std(v, ddof=1)) if len(v) > 1 else 0.0, len(v),
                float(np.min(v)), float(np.max(v))) for k, v in groups.items()}


def _bars(agg: dict, ks: Sequence) -> tuple[list, list]:
    """Means and asymmetric error bars spanning the seeds' range (positive on log axes)."""
    m = [agg[k][0] for k in ks]
    return m, [[mk - agg[k][3] for mk, k in zip(m, ks, strict=True)],
               [agg[k][4] - mk for mk, k in zip(m, ks, strict=True)]]


def ratios(rows: Sequence[Mapping], design: Sequence[str],
           quantity: str = "stiffness") -> dict:
    """Jammed/vented ratio per design: ``{design values: (mean, std, n, v_high, min,
    max)}``; per seed, ``quantity`` at the highest vacuum over that at vacuum 0."""
    by: dict = defaultdict(dict)
    for r in rows:
        if r.get("status") == "ok" and r.get(quantity) is not None:
            by[(tuple(r.get(k) for k in design), r["seed"])][float(r["vacuum"])] = \
                float(r[quantity])
    per: dict = defaultdict(list)
    high: dict = {}
    for (d, _seed), levels in by.items():
        if 0.0 in levels and len(levels) > 1:
            vh = max(levels)
            per[d].append(levels[vh] / levels[0.0])
            high[d] = vh
    return {d: (float(np.mean(v)), float(np.std(v, ddof=1)) if len(v) > 1 else 0.0, len(v),
                high[d], float(np.min(v)), float(np.max(v))) for d, v in per.items()}


def _fmt(name: str, value) -> str:
    if isinstance(value, float):
        return f"{name}={value:.3g}"
    return f"{name}={value}"


def _desc(names: Sequence[str], values: Sequence) -> str:
    return ", ".join(_fmt(n, x) for n, x in zip(names, values, strict=True))


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_sweep(rows: Sequence[Mapping], params: Sequence[str], out: str | os.PathLike,
               quantity: str | None = None) -> list[Path]:
    """Write the plots that the sweep's varied parameters allow; returns their paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ok = [r for r in rows if r.get("status") == "ok"]
    if not ok:
        return []
    if quantity is None:
        quantity = "stiffness" if "stiffness" in ok[0] else "deflection"
    plt = _plt()
    varied = _varied(ok, params)
    design = [p for p in varied if p != "vacuum"]
    fixed = _desc([p for p in params if p not in varied],
                  [ok[0].get(p) for p in params if p not in varied])
    log = quantity == "stiffness"
    paths = []

    def save(fig, name):
        p = out / name
        fig.tight_layout()
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths.append(p)

    if "vacuum" in varied:
        agg = aggregate(ok, design + ["vacuum"], quantity)
        fig, ax = plt.subplots(figsize=(6, 4.2))
        for d in sorted({k[:-1] for k in agg}):
            ks = sorted(k for k in agg if k[:-1] == d)
            v = [k[-1] for k in ks]
            m, err = _bars(agg, ks)
            lab = _desc(design, d) or "design"
            ax.errorbar(v, m, yerr=err, marker="o", capsize=3, label=lab)
        ax.set_xlabel(_label("vacuum"))
        ax.set_ylabel(_label(quantity))
        if log:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        if len(design):
            ax.legend(fontsize=7)
        ax.set_title(f"{quantity} against vacuum (mean and range over seeds)")
        save(fig, f"{quantity}_vs_vacuum.png")

    for p in design:
        rest = [q for q in varied if q != p and not _determines(ok, p, q)]
        agg = aggregate(ok, rest + [p], quantity)
        fig, ax = plt.subplots(figsize=(6, 4.2))
        for other in sorted({k[:-1] for k in agg}):
            ks = sorted(k for k in agg if k[:-1] == other)
            x = [k[-1] for k in ks]
            m, err = _bars(agg, ks)
            ax.errorbar(x, m, yerr=err, marker="o", capsize=3,
                        label=_desc(rest, other))
        ax.set_xlabel(_label(p))
        ax.set_ylabel(_label(quantity))
        if log:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        if rest:
            ax.legend(fontsize=7)
        ax.set_title(f"{quantity} against {p} (mean and range over seeds)")
        save(fig, f"{quantity}_vs_{p}.png")

    for a, b in itertools.combinations(varied, 2):
        if _determines(ok, a, b) or _determines(ok, b, a):
            continue  # co-varied: a line, not a map
        rest = [q for q in varied if q not in (a, b) and not _determines(ok, a, q)]
        agg = aggregate(ok, rest + [a, b], quantity)
        combos = sorted({k[:-2] for k in agg})
        # axes from every row, so that designs that failed for every seed show as such
        xa = sorted({r.get(a) for r in rows if r.get(a) is not None})
        xb = sorted({r.get(b) for r in rows if r.get(b) is not None})
        tried = {tuple(r.get(q) for q in rest + [a, b]) for r in rows}
        ncol = min(len(combos), 3)
        nrow = math.ceil(len(combos) / ncol)
        w = max(4.6, 0.85 * len(xa) + 2.2)
        fig, axes = plt.subplots(nrow, ncol, figsize=(w * ncol, max(3.8, 0.5 * len(xb) + 2) *
                                                      nrow), squeeze=False)
        vals = [agg[k][0] for k in agg]
        pos = [v for v in vals if v > 0]
        from matplotlib.colors import LogNorm, Normalize

        norm = LogNorm(min(pos), max(pos)) if log and pos else Normalize(min(vals), max(vals))
        for ax, combo in zip(axes.flat, combos, strict=False):
            z = np.full((len(xb), len(xa)), np.nan)
            for i, va in enumerate(xa):
                for j, vb in enumerate(xb):
                    if combo + (va, vb) in agg:
                        z[j, i] = agg[combo + (va, vb)][0]
            im = ax.imshow(z, origin="lower", aspect="auto", norm=norm, cmap="viridis")
            ax.set_xticks(range(len(xa)), [f"{v:.3g}" for v in xa], fontsize=7)
            ax.set_yticks(range(len(xb)), [f"{v:.3g}" for v in xb], fontsize=7)
            ax.set_xlabel(_label(a))
            ax.set_ylabel(_label(b))
            for i in range(len(xa)):
                for j in range(len(xb)):
                    if np.isfinite(z[j, i]):
                        val = z[j, i]
                        ax.text(i, j, f"{val:.0f}" if abs(val) >= 100 else f"{val:.3g}",
                                ha="center", va="center", fontsize=7, color="w")
                    elif combo + (xa[i], xb[j]) in tried:
                        ax.text(i, j, "failed", ha="center", va="center", fontsize=7,
                                color="k")
            ax.set_title(", ".join(x for x in (_desc(rest, combo), fixed) if x) or quantity,
                         fontsize=8)
            fig.colorbar(im, ax=ax, label=_label(quantity))
        for ax in list(axes.flat)[len(combos):]:
            ax.axis("off")
        save(fig, f"heatmap_{a}_{b}.png")

    if quantity == "stiffness" and "vacuum" in varied:
        rat = ratios(ok, design)
        if rat:
            fig, ax = plt.subplots(figsize=(6, 4.2))
            ds = sorted(rat)
            if len(design) == 1 or len(ds) == 1:
                x = [d[0] for d in ds] if design else [0.0]
                m = [rat[d][0] for d in ds]
                err = [[mk - rat[d][4] for mk, d in zip(m, ds, strict=True)],
                       [rat[d][5] - mk for mk, d in zip(m, ds, strict=True)]]
                ax.errorbar(x, m, yerr=err, marker="o", capsize=3,
                            label="mean and range over seeds")
                if design:
                    ax.set_xlabel(_label(design[0]))
                else:
                    ax.set_xticks([0.0], ["design"])
            else:
                m = [rat[d][0] for d in ds]
                ax.bar(range(len(ds)), m, capsize=3,
                       yerr=[[mk - rat[d][4] for mk, d in zip(m, ds, strict=True)],
                             [rat[d][5] - mk for mk, d in zip(m, ds, strict=True)]])
                ax.set_xticks(range(len(ds)),
                              [_desc(design, d) or "design"
                               for d in ds], rotation=30, ha="right", fontsize=7)
            ax.axhspan(2, 8, color="0.85", zorder=0, label="2-8x: published devices")
            ax.set_yscale("log")
            ax.set_ylabel(_label("ratio"))
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
            ax.set_title(f"jammed (v={max(r[3] for r in rat.values()):g}) / vented stiffness")
            save(fig, "ratio.png")
    return paths
