"""The proposal's figures: unjammed vs jammed segments under the same tip load.

For each configuration (``SegmentConfig.proposal()`` and the physical default) two
segments, vented (v = 0) and jammed (v = 1), are loaded at t = 0 by the same transverse
tip force (0.2 N) and run for T = 0.4 s. The jammed one gets its vacuum (and, for the
pressure model, settles under it) before t = 0. Writes, per configuration:

- ``<name>_fig1_configurations.png``: final particle configurations (proposal Fig. 1);
- ``<name>_fig2_centrelines.png``: core centreline snapshots over time (Fig. 2);
- ``<name>_fig3_tip.png``: transverse tip position against time (Fig. 3);

and returns/prints a table of peak and final tip deflection. A 3D case
(``SegmentConfig(dim=3)``, ``jamgym figures --dim 3``) gives the same three figures: a 3D
view of the particles, and centrelines projected on the plane of the axis and the load;
its times are stretched by ``sqrt(mass_scaling)``, the factor by which its mass scaling
slows every motion.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .segment import Segment, SegmentConfig


@dataclass(frozen=True)
class Run:
    """One simulated case: times (s), tip transverse deflection (m), centreline
    snapshots (list of (time, (n_core, 2) positions)), and the final segment."""

    name: str
    vacuum: float
    times: np.ndarray
    tip: np.ndarray
    snapshots: list
    segment: Segment
    tip_force: float = 0.2

    @property
    def peak_deflection(self) -> float:
        """Largest |tip deflection| after loading, m."""
        return float(np.max(np.abs(self.tip)))

    @property
    def final_deflection(self) -> float:
        """|tip deflection| at the end, m."""
        return float(abs(self.tip[-1]))


def simulate(config: SegmentConfig, vacuum: float, name: str, tip_force: float = 0.2,
             duration: float = 0.4, settle: float = 0.15, seed: int = 0, frames: int = 80,
             n_snapshots: int = 5, progress=None) -> Run:
    """Settle at ``vacuum`` for ``settle`` s, then load the tip with ``tip_force`` N along
    minus the segment's normal and run ``duration`` s, recording the tip deflection (a 3D
    segment's ``duration`` and ``settle`` are stretched by ``sqrt(mass_scaling)``)."""
    seg = Segment(config, seed=seed)
    stretch = _time_scale(config)
    duration, settle = duration * stretch, settle * stretch
    seg.set_vacuum(vacuum)
    if config.jamming_model == "pressure" and settle > 0:
        # ramp the vacuum over the first half of the settling (a pneumatic lag)
        n_ramp = 10
        for k in range(n_ramp):
            seg.set_vacuum(vacuum * (k + 1) / n_ramp)
            seg.run(0.5 * settle / n_ramp)
        seg.run(0.5 * settle)
    base = seg.core_positions()[0]
    nrm = seg.normal
    tip0 = float((seg.tip_position() - base) @ nrm)
    seg.world._time = 0.0
    seg.set_tip_force(-tip_force * nrm)
    times = [0.0]
    tip = [0.0]
    frame = np.stack([np.asarray(config.axis), nrm], axis=1)  # world -> (s, n)

    def centreline() -> np.ndarray:
        return (seg.core_positions() - base) @ frame if config.dim == 3 \
            else seg.core_positions()

    snaps = [(0.0, centreline())]
    snap_every = max(frames // max(n_snapshots - 1, 1), 1)
    for k in range(frames):
        seg.run(duration / frames)
        times.append(seg.time)
        tip.append(float((seg.tip_position() - base) @ nrm) - tip0)
        if (k + 1) % snap_every == 0:
            snaps.append((seg.time, centreline()))
        if progress is not None:
            progress.update(1)
    return Run(name, vacuum, np.array(times), np.array(tip), snaps, seg, tip_force)


def _time_scale(config: SegmentConfig) -> float:
    """Factor on a 3D case's times: ``sqrt(mass_scaling)`` (1 in 2D, the proposal's
    setting)."""
    return float(np.sqrt(config.mass_scaling)) if config.dim == 3 else 1.0


def _plot_configs_3d(runs: list[Run], title: str, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(5 * len(runs), 6))
    for q, run in enumerate(runs):
        ax = fig.add_subplot(1, len(runs), q + 1, projection="3d")
        seg = run.segment
        x = seg.world.positions
        r = seg.world.radii
        b = seg.parts.beads
        shell = np.concatenate([seg.parts.membrane, seg.parts.base_cap, seg.parts.tip_cap])
        # marker area ~ radius^2 (points, at this figure size)
        scale = (72 * 2.5 / (seg.config.length * 1.3)) ** 2
        if len(shell):
            ax.scatter(*x[shell].T, s=scale * r[shell] ** 2 * 0.3, c="tab:gray", alpha=0.15,
                       depthshade=False, label="membrane / caps")
        if len(b):
            ax.scatter(*x[b].T, s=scale * r[b] ** 2, c="tab:orange", edgecolor="k",
                       linewidth=0.2, alpha=0.9, label="beads")
        cp = seg.core_positions()
        ax.plot(*cp.T, "-", color="navy", lw=2.5, label="core")
        c = cp.mean(axis=0)
        half = 0.6 * seg.config.length
        ax.set_xlim(c[0] - half, c[0] + half)
        ax.set_ylim(c[1] - half, c[1] + half)
        ax.set_zlim(c[2] - half, c[2] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("x, m")
        ax.set_ylabel("y, m")
        ax.set_zlabel("z, m")
        ax.view_init(elev=12, azim=-60)
        ax.set_title(f"v = {run.vacuum:g}, t = {run.times[-1]:.2f} s", fontsize=10)
        if q == 0:
            ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(f"{title}: final configurations under the tip load")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_configs(runs: list[Run], title: str, path: Path) -> None:
    if runs[0].segment.dim == 3:
        _plot_configs_3d(runs, title, path)
        return
    import matplotlib.pyplot as plt
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle

    fig, axes = plt.subplots(1, len(runs), figsize=(5 * len(runs), 5))
    for ax, run in zip(np.atleast_1d(axes), runs, strict=True):
        seg = run.segment
        x = seg.world.positions
        r = seg.world.radii
        groups = [(seg.parts.beads, "tab:orange", "beads"),
                  (np.concatenate([seg.parts.membrane, seg.parts.base_cap, seg.parts.tip_cap]),
                   "tab:gray", "membrane / caps"),
                  (seg.parts.core, "tab:blue", "core")]
        for idx, color, label in groups:
            if len(idx) == 0:
                continue
            pc = PatchCollection([Circle(x[i], r[i]) for i in idx], facecolor=color,
                                 edgecolor="k", lw=0.3, alpha=0.8, label=label)
            ax.add_collection(pc)
        cp = seg.core_positions()
        ax.plot(cp[:, 0], cp[:, 1], "-", color="navy", lw=1.5)
        core = x[seg.parts.core]
        span = np.concatenate([core, x[seg.parts.membrane]]) if len(seg.parts.membrane) \
            else core
        lo = span.min(axis=0) - 0.03
        hi = span.max(axis=0) + 0.03
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel("x, m")
        ax.set_ylabel("y, m")
        n_out = 0
        if len(seg.parts.beads):
            bx = x[seg.parts.beads]
            n_out = int(((bx < lo) | (bx > hi)).any(axis=1).sum())
        extra = f" ({n_out} beads out of view)" if n_out else ""
        ax.set_title(f"v = {run.vacuum:g}, t = {run.times[-1]:.2f} s{extra}", fontsize=10)
    fig.suptitle(f"{title}: final configurations under the tip load")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_centrelines(runs: list[Run], title: str, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    styles = {0.0: "-", 1.0: "--"}
    for run in runs:
        cmap = plt.get_cmap("viridis" if run.vacuum == 0 else "plasma")
        for q, (t, cp) in enumerate(run.snapshots):
            ax.plot(cp[:, 0], cp[:, 1], styles.get(run.vacuum, ":"),
                    color=cmap(q / max(len(run.snapshots) - 1, 1)),
                    label=f"v = {run.vacuum:g}, t = {t:.2f} s")
    ax.set_aspect("equal")
    if runs[0].segment.dim == 3:
        ax.set_xlabel("along the axis, m")
        ax.set_ylabel("along the load, m")
    else:
        ax.set_xlabel("x, m")
        ax.set_ylabel("y, m")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    ax.set_title(f"{title}: core centreline snapshots\n(solid vented, dashed jammed)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_tip(runs: list[Run], title: str, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for run in runs:
        ax.plot(run.times, 1e3 * run.tip, label=f"v = {run.vacuum:g}")
    ax.set_xlabel("time after loading, s")
    ax.set_ylabel("tip transverse displacement, mm")
    ax.legend()
    ax.grid(alpha=0.3)
    ax.set_title(f"{title}: tip response to a {runs[0].tip_force:g} N transverse tip load")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def proposal_figures(out_dir: str | Path = "out/figures", cases: dict | None = None,
                     duration: float = 0.4, tip_force: float = 0.2, seed: int = 0,
                     progress: bool = True, dim: int = 2) -> list[dict]:
    """Run every case at v = 0 and v = 1, write the three figures per case, return a table
    (one row per case and vacuum: peak and final tip deflection, mm). ``cases`` (name ->
    config) defaults to the proposal's and the default segment (``dim=2``) or the default
    3D segment (``dim=3``)."""
    import matplotlib

    matplotlib.use("Agg")
    from tqdm import tqdm

    if cases is None:
        if dim not in (2, 3):
            raise ValueError(f"dim={dim!r} must be 2 or 3")
        cases = {"proposal": SegmentConfig.proposal(), "default": SegmentConfig()} \
            if dim == 2 else {"default3d": SegmentConfig(dim=3)}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    frames = 80
    rows = []
    bar = tqdm(total=frames * 2 * len(cases), desc="proposal figures", disable=not progress)
    for name, cfg in cases.items():
        runs = [simulate(cfg, v, name, tip_force=tip_force, duration=duration, seed=seed,
                         frames=frames, progress=bar) for v in (0.0, 1.0)]
        _plot_configs(runs, name, out / f"{name}_fig1_configurations.png")
        _plot_centrelines(runs, name, out / f"{name}_fig2_centrelines.png")
        _plot_tip(runs, name, out / f"{name}_fig3_tip.png")
        for run in runs:
            rows.append({"case": name, "vacuum": run.vacuum,
                         "peak_deflection_mm": 1e3 * run.peak_deflection,
                         "final_deflection_mm": 1e3 * run.final_deflection})
    bar.close()
    return rows


def format_table(rows: list[dict]) -> str:
    """Plain-text table of :func:`proposal_figures` rows."""
    lines = [f"{'case':<10} {'vacuum':>6} {'peak (mm)':>10} {'final (mm)':>11}"]
    for r in rows:
        lines.append(f"{r['case']:<10} {r['vacuum']:>6.2f} {r['peak_deflection_mm']:>10.2f} "
                     f"{r['final_deflection_mm']:>11.2f}")
    return "\n".join(lines)
