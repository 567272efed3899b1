"""Frozen, validated configuration dataclasses for the DEM world."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._checks import check_bool, check_choice, check_real

# Layout of the flat parameter vector the contact kernels read (see kernels/contact.py).
P_MODEL, P_KN, P_KT, P_DAMP_MODE, P_DAMP, P_GAMMA_N, P_GAMMA_T, P_MU, P_MU_R, P_LIMIT = range(10)
N_PARAMS = 12
MODEL_LINEAR, MODEL_HERTZ = 0, 1
DAMP_NONE, DAMP_RESTITUTION, DAMP_RATE = 0, 1, 2


@dataclass(frozen=True)
class ContactModel:
    """Contact law between particles and between particles and walls.

    Normal force: linear spring-dashpot ``F_n = k delta + c d(delta)/dt`` (``model="linear"``)
    or Hertz ``F_n = 4/3 E* sqrt(R* delta) delta + c d(delta)/dt`` (``model="hertz"``).
    Tangential: Cundall-Strack spring on the accumulated tangential displacement, with
    per-contact history, capped by Coulomb ``mu |F_n|`` (sliding beyond); its stiffness is
    ``tangential_stiffness`` (linear) or Mindlin's ``8 G* sqrt(R* delta)`` (Hertz).
    Rolling resistance (optional): elastic-plastic spring-dashpot torque (Ai et al. 2011)
    capped by ``rolling_friction * R* |F_n|``.

    Damping is set either by a coefficient of restitution (``restitution``; for the linear
    model exactly ``e`` for a free binary impact, for Hertz the Tsuji/LIGGGHTS formula) or
    by a rate ``damping_rate`` (1/s) with ``c = m_eff * damping_rate`` (LAMMPS ``gamma_n``).
    If neither is given the restitution is 0.5.

    Attributes:
        model: ``"linear"`` or ``"hertz"``.
        stiffness: linear normal stiffness k_n, N/m.
        restitution: normal coefficient of restitution in (0, 1], or None.
        damping_rate: normal damping rate gamma_n, 1/s, or None.
        tangential_stiffness: linear tangential stiffness k_t, N/m (default 2/7 k_n).
        tangential_damping_rate: tangential damping rate gamma_t, 1/s (``c_t = m_eff gamma_t``).
        friction: Coulomb friction coefficient mu (>= 0).
        rolling_friction: rolling resistance coefficient mu_r (>= 0; 0 disables it).
        youngs_modulus: Young's modulus E, Pa (Hertz model).
        poisson_ratio: Poisson ratio nu in (-1, 0.5) (Hertz model).
        limit_damping: if True the normal force is never attractive (clipped at zero).
    """

    model: str = "linear"
    stiffness: float = 1.0e4
    restitution: float | None = None
    damping_rate: float | None = None
    tangential_stiffness: float | None = None
    tangential_damping_rate: float = 0.0
    friction: float = 0.5
    rolling_friction: float = 0.0
    youngs_modulus: float = 1.0e7
    poisson_ratio: float = 0.3
    limit_damping: bool = False

    def __post_init__(self) -> None:
        check_choice("ContactModel.model", self.model, ("linear", "hertz"))
        check_real("ContactModel.stiffness", self.stiffness, 0.0, None, lo_open=True)
        if self.restitution is not None and self.damping_rate is not None:
            raise ValueError(
                "ContactModel: give either restitution or damping_rate, not both "
                f"(restitution={self.restitution!r}, damping_rate={self.damping_rate!r})"
            )
        if self.restitution is not None:
            check_real("ContactModel.restitution", self.restitution, 0.0, 1.0, lo_open=True)
        if self.damping_rate is not None:
            check_real("ContactModel.damping_rate", self.damping_rate, 0.0, None)
        if self.tangential_stiffness is not None:
            check_real("ContactModel.tangential_stiffness", self.tangential_stiffness, 0.0, None,
                       lo_open=True)
        check_real("ContactModel.tangential_damping_rate", self.tangential_damping_rate, 0.0, None)
        check_real("ContactModel.friction", self.friction, 0.0, None)
        check_real("ContactModel.rolling_friction", self.rolling_friction, 0.0, None)
        check_real("ContactModel.youngs_modulus", self.youngs_modulus, 0.0, None, lo_open=True)
        check_real("ContactModel.poisson_ratio", self.poisson_ratio, -1.0, 0.5,
                   lo_open=True, hi_open=True)
        check_bool("ContactModel.limit_damping", self.limit_damping)

    # ----------------------------------------------------------------- derived quantities
    @property
    def effective_restitution(self) -> float | None:
        """Restitution used for damping, or None when a damping rate is given."""
        if self.damping_rate is not None:
            return None
        return 0.5 if self.restitution is None else float(self.restitution)

    @property
    def damping_ratio(self) -> float:
        """Linear-model damping ratio zeta = -ln e / sqrt(pi^2 + ln^2 e) (restitution mode)."""
        e = self.effective_restitution
        if e is None:
            raise ValueError("ContactModel.damping_ratio: damping is given as a rate")
        le = math.log(e)
        return -le / math.sqrt(math.pi**2 + le**2)

    @property
    def kt(self) -> float:
        """Linear tangential stiffness, N/m."""
        return 2.0 / 7.0 * self.stiffness if self.tangential_stiffness is None \
            else float(self.tangential_stiffness)

    @property
    def shear_modulus(self) -> float:
        """G = E / (2 (1 + nu)), Pa."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def pair_modulus(self) -> float:
        """Effective modulus E* of two identical spheres, Pa."""
        return self.youngs_modulus / (2.0 * (1.0 - self.poisson_ratio**2))

    @property
    def wall_modulus(self) -> float:
        """Effective modulus E* of a sphere on a rigid wall, Pa."""
        return self.youngs_modulus / (1.0 - self.poisson_ratio**2)

    def _params(self, e_star: float, g_star: float) -> np.ndarray:
        p = np.zeros(N_PARAMS)
        hertz = self.model == "hertz"
        p[P_MODEL] = MODEL_HERTZ if hertz else MODEL_LINEAR
        p[P_KN] = e_star if hertz else self.stiffness
        p[P_KT] = g_star if hertz else self.kt
        e = self.effective_restitution
        if e is None:
            p[P_DAMP_MODE] = DAMP_RATE if self.damping_rate > 0 else DAMP_NONE
            p[P_GAMMA_N] = self.damping_rate
        elif e >= 1.0:
            p[P_DAMP_MODE] = DAMP_NONE
        else:
            p[P_DAMP_MODE] = DAMP_RESTITUTION
            le = math.log(e)
            beta = -le / math.sqrt(math.pi**2 + le**2)
            # linear: c = 2 zeta sqrt(k m*); Hertz: c = 2 sqrt(5/6) beta sqrt(S m*)
            p[P_DAMP] = beta if not hertz else 2.0 * math.sqrt(5.0 / 6.0) * beta
        p[P_GAMMA_T] = self.tangential_damping_rate
        p[P_MU] = self.friction
        p[P_MU_R] = self.rolling_friction
        p[P_LIMIT] = 1.0 if self.limit_damping else 0.0
        return p

    def pair_params(self) -> np.ndarray:
        """Flat parameter vector for particle-particle contacts (kernel layout)."""
        g = self.shear_modulus
        return self._params(self.pair_modulus, g / (2.0 * (2.0 - self.poisson_ratio)))

    def wall_params(self) -> np.ndarray:
        """Flat parameter vector for particle-wall contacts (rigid wall)."""
        g = self.shear_modulus
        return self._params(self.wall_modulus, g / (2.0 - self.poisson_ratio))

    def with_(self, **changes) -> ContactModel:
        """Return a copy with some fields changed (validated)."""
        from dataclasses import replace

        return replace(self, **changes)
