"""A short granular demo: spheres poured into a box settle into a bed (writes a PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .config import ContactModel
from .world import World


def granular_demo(out_dir: str | Path = "out/demo", n_side: int = 12, duration: float = 0.25,
                  seed: int = 0, progress: bool = True) -> dict:
    """Drop ``n_side^2`` discs (2D, r = 2 mm) into a box, settle them, plot the bed.

    Returns a summary (particles, steps, kinetic energy, mean contacts) and writes
    ``granular_demo.png`` in ``out_dir``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle
    from tqdm import tqdm

    rng = np.random.default_rng(seed)
    r = 2e-3
    s = 2.4 * r
    ii, jj = np.meshgrid(np.arange(n_side), np.arange(n_side), indexing="ij")
    pos = np.stack([(ii.ravel() + 0.5) * s, (jj.ravel() + 0.5) * s + 2 * r], axis=1)
    pos += rng.uniform(-0.2 * r, 0.2 * r, pos.shape)
    radii = r * rng.uniform(0.8, 1.0, len(pos))
    world = World(dim=2, dt=2e-5, gravity=(0.0, -9.81),
                  contact=ContactModel(stiffness=1e4, restitution=0.5, friction=0.5))
    world.add_particles(pos, radii, density=2500.0)
    width = n_side * s
    world.add_wall((0.0, 0.0), (0.0, 1.0))
    world.add_wall((0.0, 0.0), (1.0, 0.0))
    world.add_wall((width, 0.0), (-1.0, 0.0))
    chunks = 50
    n_steps = int(round(duration / world.dt))
    per = max(n_steps // chunks, 1)
    energy = []
    for _ in tqdm(range(chunks), desc="granular demo", disable=not progress):
        world.step(per)
        energy.append((world.time, world.kinetic_energy()))
    c = world.contacts()
    summary = {
        "particles": world.n,
        "steps": world.steps,
        "kinetic_energy_J": world.kinetic_energy(),
        "mean_contacts": 2 * len(c.pairs) / world.n,
    }
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4.5))
    x = world.positions
    fn = np.zeros(world.n)
    np.add.at(fn, c.pairs[:, 0], c.normal_forces)
    np.add.at(fn, c.pairs[:, 1], c.normal_forces)
    circles = [Circle(p, rr) for p, rr in zip(x, world.radii, strict=True)]
    pc = PatchCollection(circles, cmap="viridis")
    pc.set_array(fn)
    ax.add_collection(pc)
    ax.set_xlim(-r, width + r)
    ax.set_ylim(-r, x[:, 1].max() + 2 * r)
    ax.set_aspect("equal")
    ax.set_title(f"{world.n} discs after {world.time:.2f} s")
    fig.colorbar(pc, ax=ax, label="contact normal force, N")
    e = np.array(energy)
    ax2.semilogy(e[:, 0], e[:, 1] + 1e-30)
    ax2.set_xlabel("time, s")
    ax2.set_ylabel("kinetic energy, J")
    ax2.set_title("settling")
    fig.tight_layout()
    fig.savefig(out / "granular_demo.png", dpi=110)
    plt.close(fig)
    summary["png"] = str(out / "granular_demo.png")
    return summary
