"""The reduced model ranks the baseline controllers as the DEM does (issue 21, item 4).

DEM side: the shipped per-episode results of ``jamgym evaluate --env JamSegment-v1
--agent all --episodes 50 --seed 20000`` (``docs/results/v1_baselines/episodes.csv``),
their first 20 seeds. Reduced side: the same controllers, built the same way (each
calibrates its feed-forward from its own env), on ``JamSegment-v1`` with
``model="reduced"``, the same 20 seeds.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from agents.evaluate import evaluate

ROOT = Path(__file__).resolve().parents[2]
DEM_EPISODES = ROOT / "docs" / "results" / "v1_baselines" / "episodes.csv"
SEEDS = range(20000, 20020)


def spearman(a, b) -> float:
    """Spearman's rank correlation of two sequences without ties."""
    ra = np.argsort(np.argsort(a))
    rb = np.argsort(np.argsort(b))
    n = len(a)
    return float(1 - 6 * np.sum((ra - rb) ** 2) / (n * (n * n - 1)))


def test_spearman_of_known_orders():
    assert spearman([1, 2, 3, 4, 5], [10, 20, 30, 40, 50]) == 1.0
    assert spearman([1, 2, 3, 4, 5], [5, 4, 3, 2, 1]) == -1.0
    assert spearman([1, 2, 3, 4, 5], [2, 1, 3, 4, 5]) == pytest.approx(0.9)


def dem_means() -> dict[str, float]:
    rows = list(csv.DictReader(DEM_EPISODES.open()))
    out: dict[str, list[float]] = {}
    for r in rows:
        if int(r["seed"]) in SEEDS:
            out.setdefault(r["agent"], []).append(float(r["return"]))
    assert all(len(v) == len(SEEDS) for v in out.values())
    return {a: float(np.mean(v)) for a, v in out.items()}


@pytest.mark.slow
def test_baselines_rank_the_same_under_both_models():
    dem = dem_means()
    agents = sorted(dem)
    assert len(agents) == 5
    red = {a: evaluate(a, len(SEEDS), SEEDS[0], env_kwargs={"model": "reduced"},
                       env_id="JamSegment-v1", num_envs=20, progress=False)["mean_return"]
           for a in agents}
    rho = spearman([dem[a] for a in agents], [red[a] for a in agents])
    table = ", ".join(f"{a} {dem[a]:.2f} / {red[a]:.2f}" for a in agents)
    assert rho >= 0.9, f"Spearman {rho:.2f} (DEM / reduced mean returns: {table})"
