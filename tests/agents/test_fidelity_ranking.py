"""The reduced model ranks the baseline controllers as the DEM does (issue 21, item 4).

On v1 it did (Spearman >= 0.9) until the planar pressure-loop fix of 2026-12-25 changed
the DEM's v1 start and targets; since then it does not (the xfail's reason).

DEM side: the shipped per-episode results of ``jamgym evaluate --env JamSegment-v1
--agent all --episodes 50 --seed 20000`` (``docs/results/v1_baselines/episodes.csv``;
v0: ``docs/results/v0_baselines``), their first 20 seeds. Reduced side: the same
controllers, built the same way (each calibrates its feed-forward from its own env), on
the same env with ``model="reduced"``, the same 20 seeds.

On v0 the ranking is not met (Spearman 0.5, measured 2026-12-25): the reduced model was
fitted on v1, whose start sleeve is compacted by a vacuum cycle; v0's is not, and the
DEM's uncompacted vented sleeve gives way under the payload about 3.6 times as far
(never-jam's largest payload deflection, mean of seeds 20000-20049 on the DEM and
20000-20019 on the reduced model: 0.21 L against 0.058 L; on
v1 0.110 against 0.127), so never-jam and open-loop rank too high on the reduced model.

On the 3D env (DEM: ``docs/results/3d_baselines``, 20 episodes per agent, 2026-12-25) the
ranking is not met either: Spearman 0.7 (before the frictional vented sleeve and the
confinement of the 3D fit: -0.3, the DEM-tuned PID's derivative term went unstable on
the model's lightly damped tip and folded it, -49.7 against the DEM's -7.07). Now the
PID is first on both; the one miss is never-jam, fourth on the DEM (-13.27) and second
on the model (-7.41): the DEM's vented sleeve gives way under the payload far more (mean
largest payload deflection 0.19 L against the model's 0.09), its fold load being close to
the targets' pulls and direction-dependent (envs/data/fidelity_3d.npz's fold shapes).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from agents.evaluate import evaluate

ROOT = Path(__file__).resolve().parents[2]
DEM_EPISODES = {env: ROOT / "docs" / "results" / f"{v}_baselines" / "episodes.csv"
                for env, v in (("JamSegment-v1", "v1"), ("JamSegment-v0", "v0"),
                               ("JamSegment3D-v0", "3d"))}
# v1 after the planar pressure-loop fix: ``jamgym evaluate --env JamSegment-v1 --agent all
# --episodes 50 --seed 20000 --num-envs 2`` (2026-12-25; its first 20 episodes are bit for
# bit those of the 20-episode run the xfail's numbers were measured on)
DEM_EPISODES["JamSegment-v1"] = ROOT / "docs" / "results" / "v1_baselines_loopfix" / \
    "episodes.csv"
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


def dem_means(env_id: str) -> dict[str, float]:
    rows = list(csv.DictReader(DEM_EPISODES[env_id].open()))
    out: dict[str, list[float]] = {}
    for r in rows:
        if int(r["seed"]) in SEEDS:
            out.setdefault(r["agent"], []).append(float(r["return"]))
    assert all(len(v) == len(SEEDS) for v in out.values())
    return {a: float(np.mean(v)) for a, v in out.items()}


@pytest.mark.slow
@pytest.mark.parametrize("env_id", [
    pytest.param("JamSegment-v1", marks=pytest.mark.xfail(
        strict=True, reason="issue 21 item 4 not met on v1 since the planar pressure-loop "
        "fix: Spearman 0.2 (DEM / reduced: bang-bang -7.08 / -15.72, open-loop -9.90 / "
        "-10.64, pid -12.22 / -14.36, always-jam -14.45 / -16.89, never-jam -16.92 / "
        "-14.70); the fixed DEM's conditioned vented sleeve gives way under the tendon "
        "(targets 0.6, 0.8: 0.106, 0.198 L) and the model does not (0.064, 0.093 L); "
        "docs/reduced.md")),
    pytest.param("JamSegment-v0", marks=pytest.mark.xfail(
        strict=True, reason="issue 21 item 4 not met on v0: Spearman 0.5 (DEM / reduced: "
        "always-jam -12.13 / -9.52, bang-bang -8.91 / -9.32, never-jam -9.52 / -5.49, "
        "open-loop -10.57 / -6.84, pid -6.94 / -5.98); the model has no uncompacted "
        "vented sleeve (module docstring)")),
    pytest.param("JamSegment3D-v0", marks=pytest.mark.xfail(
        strict=True, reason="issue 21 item 4 not met in 3D: Spearman 0.7 (DEM / reduced: "
        "pid -7.07 / -6.12, open-loop -7.55 / -8.51, always-jam -12.90 / -15.67, "
        "never-jam -13.27 / -7.41, bang-bang -26.77 / -25.21); the model's vented sleeve "
        "gives way less under the payload (module docstring)")),
])
def test_baselines_rank_the_same_under_both_models(env_id):
    dem = dem_means(env_id)
    agents = sorted(dem)
    assert len(agents) == 5
    red = {a: evaluate(a, len(SEEDS), SEEDS[0], env_kwargs={"model": "reduced"},
                       env_id=env_id, num_envs=20, progress=False)["mean_return"]
           for a in agents}
    rho = spearman([dem[a] for a in agents], [red[a] for a in agents])
    table = ", ".join(f"{a} {dem[a]:.2f} / {red[a]:.2f}" for a in agents)
    assert rho >= 0.9, f"Spearman {rho:.2f} (DEM / reduced mean returns: {table})"
