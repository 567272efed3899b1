"""Baseline controllers of ``JamSegment-v0`` and ``JamSegment3D-v0``, with
Stable-Baselines3's predictor interface.

Every controller acts on the observation only (see
:class:`envs.jam_segment.JamSegmentEnv` and :class:`envs.jam_segment3d.JamSegment3DEnv`):
the core centreline and the target centreline, ``(s, n)`` pairs (2D) or ``(s, n1, n2)``
triples (3D) per free core node in units of ``L``, the node velocities, and the actual
vacuum. The construction-time parameters that come from the env are its observation
layout, its dimension and tendon directions, its control period and time scale, and a
feed-forward map from the target shape to the actuation, read from the env's own target
shapes (:func:`control_spec`).

``predict(observation, state=None, episode_start=None, deterministic=True)`` takes one
observation ``(obs_dim,)`` or a batch ``(n_envs, obs_dim)`` and returns float32 actions in
``[0, 1]^(1 + K)`` (``[vacuum command, actuation]`` in 2D, ``[vacuum command, tendon 1 ..
tendon K]`` in 3D) and the controller memory: a float64 array, one row per env (one row
alone for a single observation), to pass back at the next call. Rows whose
``episode_start`` is True, and every row when ``state`` is None, start from the initial
memory, so :func:`stable_baselines3.common.evaluation.evaluate_policy` and vector envs run
these controllers exactly like a trained model.

Registry: :data:`CONTROLLERS` (name -> class) and :func:`make_controller`.

Signs: the tendon bends the segment toward ``+n``; the tracking error is
``e = n_target - n`` (units of ``L``), so more actuation reduces a positive error.

3D: the same laws on the lateral plane. The tracking error is the 2-vector
``e = (n1, n2)_target - (n1, n2)`` of the tip; the controllers compute an actuation vector
``A`` in that plane (fractions of ``max_actuation``; the feed-forward's magnitude from the
target's tip offset ``|t|`` through the same map, its direction the target's), and tendon
``k`` (unit direction ``e_k`` toward its anchor, at ``tendon_angles[k]``) gets
``T_k = clip(A . e_k, 0, 1)``: the tendons on the side of ``A`` pull, the others are
slack. Saturation is that map's: the applied ``A`` is the resultant ``sum_k T_k e_k``.
Magnitudes (the vacuum gate's ``|e|``, the integrator's band) are vector norms. In 2D the
one tendon's ``e_k`` is ``+1`` and all of this reduces to the scalar laws exactly.

Time: controller times and rates are in seconds of the unscaled segment's dynamics. With
the env's ``time_scale`` (``sqrt(mass_scaling)`` of the 3D env, 1 in 2D) the controllers
step by ``control_period / time_scale`` and the observed velocities (over
``0.1 s x time_scale``) read as ``L`` per such second, so the same parameters mean the
same behaviour on both envs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from envs.jam_segment import VELOCITY_TIME
from jamgym.detmath import cos, sin

__all__ = ["CONTROLLERS", "PID_SETTLING_TIME", "PID_SETTLING_ERROR", "ControlSpec",
           "Controller", "PIDController", "BangBangController", "NeverJamController",
           "AlwaysJamController", "OpenLoopController", "DEFAULT_FEEDFORWARD",
           "DEFAULT_FEEDFORWARD_3D", "Obs", "VENT_RULES", "control_spec", "make_controller",
           "tracking_error"]

#: (target tip lateral offset / L, actuation fraction) of the default ``JamSegment-v0``:
#: the settled vented start (no actuation) and its three targets (0.4, 0.6, 0.8 of 1.5 N),
#: read off the shipped states (``envs/data``, the same on every machine). Used when a
#: controller is built from an observation layout alone; a controller built from an env
#: (single or vector, any arguments) calibrates from that env's own start and targets.
DEFAULT_FEEDFORWARD: tuple[tuple[float, float], ...] = (
    (-0.003593, 0.0), (0.062838, 0.4), (0.124964, 0.6), (0.240819, 0.8))

#: (target tip lateral offset |(n1, n2)| / L, resultant tendon fraction) of the default
#: ``JamSegment3D-v0``: the settled vented start (no actuation) and its three targets
#: (0.4, 0.6, 0.8 of 4 N toward 30, 150 and 270 degrees), read off the shipped states.
#: Used when a 3D controller is built from an observation layout alone.
DEFAULT_FEEDFORWARD_3D: tuple[tuple[float, float], ...] = (
    (0.001037, 0.0), (0.143184, 0.4), (0.345547, 0.6), (0.482151, 0.8))

_REQUIRED = ("positions", "velocities", "vacuum", "target")

#: What vents a jammed gate (:class:`PIDController`, :class:`BangBangController`):
#: ``"error"``, the tracking error exceeding ``unjam_error``; ``"target"``, the target's
#: tip moving by more than ``unjam_error`` from where it was at the jam (an error that a
#: load makes is then carried jammed: venting under a load only lets the segment collapse).
VENT_RULES: tuple[str, ...] = ("error", "target")


@dataclass(frozen=True)
class ControlSpec:
    """What a controller knows of its env, fixed at construction.

    ``observation_structure``: name -> slice of the observation (the env's attribute);
    ``control_period``: simulated seconds per control step; ``feedforward``: increasing
    ``(tip lateral offset / L, actuation fraction)`` points of settled vented shapes (3D:
    the offset's magnitude, the resultant fraction); ``dim``: 2 (planar, one tendon toward
    ``+n``) or 3; ``tendon_angles``: 3D, each tendon's direction in the lateral plane, rad
    from n1 toward n2 (the env's ``config.tendon_angles``; 2D: one entry, unused);
    ``time_scale``: the env's, simulated seconds per second of controller time.
    """

    observation_structure: dict[str, slice]
    control_period: float = 0.02
    feedforward: tuple[tuple[float, float], ...] = DEFAULT_FEEDFORWARD
    dim: int = 2
    tendon_angles: tuple[float, ...] = (0.0,)
    time_scale: float = 1.0

    def __post_init__(self) -> None:
        missing = [k for k in _REQUIRED if k not in self.observation_structure]
        if missing:
            raise ValueError(f"observation_structure lacks {missing} (it must name "
                             f"{list(_REQUIRED)})")
        if not (math.isfinite(self.control_period) and self.control_period > 0):
            raise ValueError(f"control_period={self.control_period!r} is outside the valid "
                             "range (0, inf)")
        pts = sorted((float(x), float(a)) for x, a in self.feedforward)
        if len(pts) < 2 or len({x for x, _ in pts}) < len(pts):
            raise ValueError(f"feedforward={self.feedforward!r} needs at least two points "
                             "with distinct tip offsets")
        object.__setattr__(self, "feedforward", tuple(pts))
        if self.dim not in (2, 3) or isinstance(self.dim, bool):
            raise ValueError(f"dim={self.dim!r} must be 2 or 3")
        ang = tuple(float(a) for a in self.tendon_angles)
        if not ang or not all(math.isfinite(a) for a in ang) or (self.dim == 2 and
                                                                  len(ang) != 1):
            raise ValueError(f"tendon_angles={self.tendon_angles!r} must be finite angles, "
                             "one per tendon (dim=2: exactly one)")
        object.__setattr__(self, "tendon_angles", ang)
        if not (math.isfinite(self.time_scale) and self.time_scale > 0):
            raise ValueError(f"time_scale={self.time_scale!r} is outside the valid range "
                             "(0, inf)")
        sl = self.observation_structure.get("last_action")
        if sl is not None and sl.stop - sl.start != 1 + len(ang):
            raise ValueError(f"observation_structure['last_action'] has {sl.stop - sl.start}"
                             f" entries, but the action of {len(ang)} tendon(s) has "
                             f"{1 + len(ang)}")
        if self.dim == 2:
            e = np.ones((1, 1))
        else:
            a = np.asarray(ang)
            e = np.stack([cos(a), sin(a)], axis=1)
        e.setflags(write=False)
        object.__setattr__(self, "_directions", e)

    @property
    def n_tendons(self) -> int:
        """Number of tendons (the action has ``1 + n_tendons`` entries)."""
        return len(self.tendon_angles)

    @property
    def directions(self) -> np.ndarray:
        """Unit direction of each tendon in the lateral plane, ``(K, dim - 1)``."""
        return self._directions

    def tendon_fractions(self, actuation: np.ndarray) -> np.ndarray:
        """Tendon fractions ``clip(A . e_k, 0, 1)`` of actuation vectors ``A``
        ``(n, dim - 1)``, shape ``(n, K)``."""
        e = self._directions
        return np.clip((actuation[:, None, :] * e[None, :, :]).sum(axis=2), 0.0, 1.0)

    def saturate(self, actuation: np.ndarray) -> np.ndarray:
        """The applied actuation: the resultant ``sum_k T_k e_k`` of the tendon fractions
        (2D: ``clip(a, 0, 1)``), shape ``(n, dim - 1)``."""
        t = self.tendon_fractions(actuation)
        return (t[:, :, None] * self._directions[None, :, :]).sum(axis=1)

    def feedforward_vector(self, target_tip: np.ndarray) -> np.ndarray:
        """Feed-forward actuation vector for target tip lateral offsets ``(n, dim - 1)``
        (units of ``L``): :meth:`actuation_for` of the offset (2D) or of its magnitude,
        toward the target's direction (3D)."""
        t = np.asarray(target_tip, dtype=np.float64)
        if t.shape[1] == 1:
            return self.actuation_for(t[:, 0])[:, None]
        r = np.sqrt((t * t).sum(axis=1))
        unit = t / np.where(r > 0, r, 1.0)[:, None]
        return self.actuation_for(r)[:, None] * unit

    def actuation_for(self, tip_offset: np.ndarray) -> np.ndarray:
        """Feed-forward actuation fraction for a target tip lateral offset (units of ``L``):
        piecewise linear through :attr:`feedforward`, extrapolated linearly, in [0, 1]."""
        x = np.array([p[0] for p in self.feedforward])
        y = np.array([p[1] for p in self.feedforward])
        t = np.asarray(tip_offset, dtype=np.float64)
        out = np.interp(t, x, y)
        lo, hi = t < x[0], t > x[-1]
        out = np.where(lo, y[0] + (t - x[0]) * (y[1] - y[0]) / (x[1] - x[0]), out)
        out = np.where(hi, y[-1] + (t - x[-1]) * (y[-1] - y[-2]) / (x[-1] - x[-2]), out)
        return np.clip(out, 0.0, 1.0)


def _single_env(env: Any) -> Any | None:
    """The unwrapped first single env behind ``env`` (a Gymnasium env, a Gymnasium or native
    vector env, an SB3 ``DummyVecEnv``, and any SB3 wrapper or adapter over them that keeps
    its inner env as ``venv``: ``VecNormalize``, :class:`agents.sb3_vec.GymVecEnvAdapter`),
    or None."""
    e = env
    for _ in range(16):  # SB3 wrappers and adapters: the vector env they step
        inner = getattr(e, "venv", None)
        if inner is None or inner is e:
            break
        e = inner
    if hasattr(e, "envs") and len(e.envs):
        e = e.envs[0]
    e = getattr(e, "unwrapped", e)
    return e if hasattr(e, "observation_structure") else None


def _layout(structure: dict[str, slice], dim: int | None,
            tendon_angles: Any) -> tuple[int, tuple[float, ...]]:
    """Dimension and tendon angles of an observation layout: as given, else from the size
    of its ``last_action`` (2 entries: planar; ``1 + K``: 3D with ``K`` tendons evenly
    spaced from 0, the 3D segment's default)."""
    sl = structure.get("last_action")
    k = None if sl is None else sl.stop - sl.start - 1
    if dim is None:
        dim = 3 if (tendon_angles is not None and len(tendon_angles) != 1) or \
            (k is not None and k != 1) else 2
    if tendon_angles is None:
        if dim == 2:
            tendon_angles = (0.0,)
        else:
            k = 4 if k is None else k
            tendon_angles = tuple(2 * math.pi * i / k for i in range(k))
    return int(dim), tuple(tendon_angles)


def control_spec(env_or_structure: Any, *, control_period: float | None = None,
                 feedforward: Any = None, dim: int | None = None,
                 tendon_angles: Any = None, time_scale: float | None = None) -> ControlSpec:
    """Build the :class:`ControlSpec` of an env, a vector env or an observation layout.

    From an env, the feed-forward points are its settled start and its target shapes (tip
    lateral offset, 3D its magnitude, against ``target_actuations``), read through its
    public ``reset(options={"target_index": j})``; its random generator is restored
    afterwards, and the env must be reset before use (as always). The first call per
    process simulates the targets (about 5 s each for the default 2D segment, 20 s for the
    3D one; the env caches them). Dimension, tendon angles and time scale come from the
    env (``config.dim``, ``config.tendon_angles``, ``time_scale``). From a dict
    (``observation_structure``): :data:`DEFAULT_FEEDFORWARD` (3D:
    :data:`DEFAULT_FEEDFORWARD_3D`), a 0.02 s period (3D: 0.1 s) and time scale 1 (3D: 5,
    the default 3D segment's) unless given; the dimension from the ``last_action`` size
    (see :func:`_layout`). Keyword arguments override what is read.
    """
    if isinstance(env_or_structure, ControlSpec):
        spec = env_or_structure
        return ControlSpec(spec.observation_structure,
                           spec.control_period if control_period is None else control_period,
                           spec.feedforward if feedforward is None else feedforward,
                           spec.dim if dim is None else dim,
                           spec.tendon_angles if tendon_angles is None else tendon_angles,
                           spec.time_scale if time_scale is None else time_scale)
    if isinstance(env_or_structure, dict):
        d, ang = _layout(env_or_structure, dim, tendon_angles)
        return ControlSpec(dict(env_or_structure),
                           (0.02 if d == 2 else 0.1) if control_period is None
                           else float(control_period),
                           (DEFAULT_FEEDFORWARD if d == 2 else DEFAULT_FEEDFORWARD_3D)
                           if feedforward is None else feedforward, d, ang,
                           (1.0 if d == 2 else 5.0) if time_scale is None
                           else float(time_scale))
    env = _single_env(env_or_structure)
    if env is None:
        source = env_or_structure

        def attr(name: str, default: Any = None) -> Any:
            if hasattr(source, "get_attr"):
                try:
                    return source.get_attr(name)[0]
                except (AttributeError, IndexError):
                    return default
            return getattr(source, name, default)

        structure = attr("observation_structure")
        if structure is None:
            raise TypeError("make_controller needs a JamSegment env, a vector env of it, or "
                            f"an observation_structure dict, got {type(env_or_structure)!r}")
        cfg = attr("config")
        if cfg is not None:
            dim = cfg.dim if dim is None else dim
            tendon_angles = cfg.tendon_angles if tendon_angles is None else tendon_angles
        d, ang = _layout(dict(structure), dim, tendon_angles)
        ts = attr("time_scale", 1.0 if d == 2 else 5.0)
        period = attr("_period", attr("control_period", 0.02 if d == 2 else 0.1 * ts))
        return ControlSpec(dict(structure),
                           float(period) if control_period is None else control_period,
                           (DEFAULT_FEEDFORWARD if d == 2 else DEFAULT_FEEDFORWARD_3D)
                           if feedforward is None else feedforward, d, ang,
                           float(ts) if time_scale is None else float(time_scale))
    period = float(getattr(env, "_period", getattr(env, "control_period", 0.02)))
    cfg = getattr(env, "config", None)
    d, ang = _layout(dict(env.observation_structure),
                     dim if dim is not None or cfg is None else cfg.dim,
                     tendon_angles if tendon_angles is not None or cfg is None
                     else cfg.tendon_angles)
    if feedforward is None:
        feedforward = _calibrate(env, d)
    ts = float(getattr(env, "time_scale", 1.0)) if time_scale is None else float(time_scale)
    return ControlSpec(dict(env.observation_structure),
                       period if control_period is None else float(control_period),
                       feedforward, d, ang, ts)


def _calibrate(env: Any, dim: int = 2) -> tuple[tuple[float, float], ...]:
    """Feed-forward points of a single env from its target observations (see control_spec)."""
    sl_pos, sl_tgt = env.observation_structure["positions"], env.observation_structure["target"]
    rng = getattr(env, "_np_random", None)  # Gymnasium's generator: restored afterwards
    rng_state = None if rng is None else rng.bit_generator.state
    rng_seed = getattr(env, "_np_random_seed", None)

    def offset(x: np.ndarray) -> float:  # the tip's lateral offset (3D: its magnitude)
        if dim == 2:
            return float(x[-1])
        return float(np.hypot(float(x[-2]), float(x[-1])))

    pts = []
    try:
        for j, frac in enumerate(env.target_actuations):
            obs, _ = env.reset(options={"target_index": j})
            pts.append((offset(obs[sl_tgt]), float(frac)))
        pts.append((offset(obs[sl_pos]), 0.0))
    finally:
        env._np_random = rng
        if rng is not None:
            rng.bit_generator.state = rng_state
        env._np_random_seed = rng_seed
    # keep a monotone map: drop points out of order (a target not beyond the start, say)
    pts.sort()
    mono = [pts[0]]
    for p in pts[1:]:
        if p[1] > mono[-1][1] and p[0] > mono[-1][0]:
            mono.append(p)
    if len(mono) < 2:
        return DEFAULT_FEEDFORWARD if dim == 2 else DEFAULT_FEEDFORWARD_3D
    return tuple(mono)


class Obs(NamedTuple):
    """A parsed batch of observations (``n`` envs, ``m`` free core nodes, ``d`` = 2 or 3
    components: (s, n) or (s, n1, n2))."""

    positions: np.ndarray  # (n, m, d), units of L
    velocities: np.ndarray  # (n, m, d), L/s (of controller time, see the module docstring)
    vacuum: np.ndarray  # (n,), actual vacuum level
    target: np.ndarray  # (n, m, d), units of L


def _mag(v: np.ndarray) -> np.ndarray:
    """Magnitudes of lateral vectors ``(n, d)``: ``|v|`` (2D: the absolute value)."""
    if v.shape[1] == 1:
        return np.abs(v[:, 0])
    return np.sqrt((v * v).sum(axis=1))


def _lateral_error(obs: Obs, error: str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`tracking_error` as ``(n, d - 1)`` arrays (one column in 2D)."""
    if obs.positions.shape[2] == 2:
        e, rate = tracking_error(obs, error)
        return e[:, None], rate[:, None]
    if error == "tip":
        return (obs.target[:, -1, 1:] - obs.positions[:, -1, 1:], -obs.velocities[:, -1, 1:])
    if error == "centreline":
        m = obs.positions.shape[1]
        w = (np.arange(1, m + 1) / m) ** 2
        w = (w / (w * w).sum())[None, :, None]
        return (((obs.target[:, :, 1:] - obs.positions[:, :, 1:]) * w).sum(axis=1),
                -(obs.velocities[:, :, 1:] * w).sum(axis=1))
    raise ValueError(f"error={error!r} is not one of 'tip', 'centreline'")


class Controller:
    """Base class: the SB3 predictor interface over a vectorised :meth:`_act`.

    Subclasses set :attr:`state_names` (the columns of the memory; those named in
    :attr:`vector_states` become one column per lateral component in 3D, ``name_n1``,
    ``name_n2``) and implement ``_act(obs, state) -> actions`` (``(n, 1 + K)``; ``state``
    updated in place).
    """

    state_names: tuple[str, ...] = ()
    vector_states: tuple[str, ...] = ()

    def __init__(self, spec: ControlSpec) -> None:
        if not isinstance(spec, ControlSpec):
            raise TypeError(f"spec must be a ControlSpec, got {type(spec).__name__}")
        self.spec = spec
        self.dt = float(spec.control_period) / spec.time_scale  # s of controller time
        s = spec.observation_structure
        self._sl = {k: s[k] for k in _REQUIRED}
        self.obs_dim = max(sl.stop for sl in s.values())
        names: list[str] = []
        self._slices: dict[str, slice] = {}
        lateral = spec.dim - 1
        for name in type(self).state_names:
            k = len(names)
            if name in self.vector_states and lateral > 1:
                names += [f"{name}_n{i + 1}" for i in range(lateral)]
            else:
                names.append(name)
            self._slices[name] = slice(k, len(names))
        self.state_names = tuple(names)

    # ------------------------------------------------------------------ memory
    @property
    def state_size(self) -> int:
        return len(self.state_names)

    def initial_state(self, n_envs: int) -> np.ndarray:
        """The memory at the start of an episode, ``(n_envs, state_size)``."""
        return np.zeros((n_envs, self.state_size))

    def _col(self, name: str) -> int:
        return self.state_names.index(name)

    def _cols(self, name: str) -> slice:
        """The columns of a vector state (one in 2D)."""
        return self._slices[name]

    def _action(self, vacuum: np.ndarray, actuation: np.ndarray) -> np.ndarray:
        """Actions ``(n, 1 + K)`` from vacuum commands and actuation vectors."""
        return np.concatenate([np.asarray(vacuum, dtype=np.float64)[:, None],
                               self.spec.tendon_fractions(actuation)], axis=1)

    # ------------------------------------------------------------------ interface
    def parse(self, obs: np.ndarray) -> Obs:
        """Split a batch ``(n, obs_dim)`` of observations (see :class:`Obs`)."""
        n = obs.shape[0]
        d = self.spec.dim
        return Obs(obs[:, self._sl["positions"]].reshape(n, -1, d),
                   obs[:, self._sl["velocities"]].reshape(n, -1, d) / VELOCITY_TIME,
                   obs[:, self._sl["vacuum"]][:, 0],
                   obs[:, self._sl["target"]].reshape(n, -1, d))

    def predict(self, observation: np.ndarray, state: np.ndarray | None = None,
                episode_start: np.ndarray | None = None,
                deterministic: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Actions for one observation ``(obs_dim,)`` or a batch ``(n_envs, obs_dim)``.

        Returns ``(actions, state)``: float32 actions ``(1 + K,)`` or ``(n_envs, 1 + K)``
        in ``[0, 1]`` (``K = 1`` in 2D), and the memory ``(state_size,)`` or
        ``(n_envs, state_size)`` to pass back. ``episode_start`` (bool, per env) resets
        those rows; ``deterministic`` is accepted for compatibility (the controllers are
        deterministic).
        """
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        if single:
            obs = obs[None, :]
        if obs.ndim != 2 or obs.shape[1] < self.obs_dim:
            raise ValueError(f"observation must have shape (obs_dim,) or (n_envs, obs_dim) "
                             f"with obs_dim >= {self.obs_dim}, got shape "
                             f"{np.shape(observation)}")
        n = obs.shape[0]
        if state is None:
            st = self.initial_state(n)
        else:
            st = np.array(state, dtype=np.float64, copy=True).reshape(n, self.state_size)
            if episode_start is not None:
                start = np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1),
                                        (n,))
                if start.any():
                    st[start] = self.initial_state(int(start.sum()))
        act = np.clip(self._act(self.parse(obs), st), 0.0, 1.0).astype(np.float32)
        if single:
            return act[0], st[0]
        return act, st

    def _act(self, obs: Obs, state: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(dt={self.dt:g})"


def tracking_error(obs: Obs, error: str = "tip") -> tuple[np.ndarray, np.ndarray]:
    """The lateral tracking error ``e`` (units of ``L``) and its rate (``L/s``) per env:
    ``(n,)`` arrays in 2D, ``(n, 2)`` (the n1 and n2 components) in 3D.

    ``"tip"``: ``n_target - n`` at the tip. ``"centreline"``: the least-squares amplitude,
    at the tip, of the lateral error along the mode ``w_i = (i/m)^2`` over the free nodes
    ``i = 1..m`` (equal to the tip error when the error has that shape).
    """
    if obs.positions.shape[2] == 3:
        return _lateral_error(obs, error)
    if error == "tip":
        return (obs.target[:, -1, 1] - obs.positions[:, -1, 1], -obs.velocities[:, -1, 1])
    if error == "centreline":
        m = obs.positions.shape[1]
        w = (np.arange(1, m + 1) / m) ** 2
        w = w / (w * w).sum()
        return (((obs.target[:, :, 1] - obs.positions[:, :, 1]) * w).sum(axis=1),
                -(obs.velocities[:, :, 1] * w).sum(axis=1))
    raise ValueError(f"error={error!r} is not one of 'tip', 'centreline'")


class _Gated(Controller):
    """Shared jam gate with hysteresis and the post-jam actuation relaxation."""

    def __init__(self, spec: ControlSpec, *, error: str, settle_error: float,
                 settle_velocity: float, settle_time: float, unjam_error: float,
                 relax_delay: float | None, relax_time: float, relax_fraction: float,
                 jam_vacuum: float, vent_on: str = "error") -> None:
        super().__init__(spec)
        if vent_on not in VENT_RULES:
            raise ValueError(f"vent_on={vent_on!r} is not one of {', '.join(VENT_RULES)}")
        self.vent_on = vent_on
        if not 0.0 <= jam_vacuum <= 1.0:
            raise ValueError(f"jam_vacuum={jam_vacuum!r} is outside [0, 1]")
        self.jam_vacuum = float(jam_vacuum)
        if error not in ("tip", "centreline"):
            raise ValueError(f"error={error!r} is not one of 'tip', 'centreline'")
        for name, val in (("settle_error", settle_error), ("settle_velocity", settle_velocity),
                          ("settle_time", settle_time), ("relax_time", relax_time)):
            if not (val >= 0 and math.isfinite(val)):
                raise ValueError(f"{name}={val!r} is outside the valid range [0, inf)")
        if not unjam_error > settle_error:
            raise ValueError(f"unjam_error={unjam_error!r} must exceed settle_error="
                             f"{settle_error!r} (hysteresis)")
        if relax_delay is not None and not relax_delay >= 0:
            raise ValueError(f"relax_delay={relax_delay!r} must be >= 0 or None")
        if not 0.0 <= relax_fraction <= 1.0:
            raise ValueError(f"relax_fraction={relax_fraction!r} is outside [0, 1]")
        self.error = error
        self.settle_error = float(settle_error)
        self.settle_velocity = float(settle_velocity)
        self.settle_time = float(settle_time)
        self.unjam_error = float(unjam_error)
        self.relax_delay = None if relax_delay is None else float(relax_delay)
        self.relax_time = float(relax_time)
        self.relax_fraction = float(relax_fraction)

    def _gate(self, e: np.ndarray, edot: np.ndarray, st: np.ndarray,
              target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Update the jam state (columns ``jammed``, ``calm_time``, ``jam_time``,
        ``jam_target``) from the error and its rate ``(n, d)`` (their magnitudes) and the
        target's lateral tip offset ``(n, d)``; return the jammed mask after this step's
        decision and the mask of envs that jam at this step."""
        cj, cc, ct = self._col("jammed"), self._col("calm_time"), self._col("jam_time")
        cg = self._cols("jam_target")
        jammed = st[:, cj] > 0.5
        e_mag = _mag(e)
        calm = (e_mag < self.settle_error) & (_mag(edot) < self.settle_velocity)
        st[:, cc] = np.where(~jammed & calm, st[:, cc] + self.dt, 0.0)
        st[:, ct] = np.where(jammed, st[:, ct] + self.dt, 0.0)
        go_jam = ~jammed & (st[:, cc] >= self.settle_time - 1e-9)
        if self.vent_on == "error":
            go_vent = jammed & (e_mag > self.unjam_error)
        else:  # "target": only a new target vents; a load's error is carried jammed
            go_vent = jammed & (_mag(target - st[:, cg]) > self.unjam_error)
        st[:, cg] = np.where(go_jam[:, None], target, st[:, cg])
        jammed = (jammed | go_jam) & ~go_vent
        st[:, cj] = jammed
        st[:, ct] = np.where(jammed, st[:, ct], 0.0)
        st[:, cc] = np.where(jammed, 0.0, st[:, cc])
        return jammed, go_jam

    def _held(self, a: np.ndarray, a_jam: np.ndarray, jammed: np.ndarray,
              st: np.ndarray) -> np.ndarray:
        """The actuation (vectors ``(n, d)``): ``a`` while vented; while jammed ``a_jam``
        (the value held at the jam, plus any feedback), kept for ``relax_delay`` s, then
        scaled down to ``relax_fraction`` of it over ``relax_time`` s (``relax_delay=None``:
        kept)."""
        jam = jammed[:, None]
        if self.relax_delay is None:
            return np.where(jam, a_jam, a)
        t = st[:, self._col("jam_time")] - self.relax_delay
        if self.relax_time > 0:
            ramp = np.clip(t / self.relax_time, 0.0, 1.0)
        else:
            ramp = (t >= -1e-9).astype(np.float64)
        return np.where(jam, a_jam * (1.0 - (1.0 - self.relax_fraction) * ramp)[:, None], a)


class PIDController(_Gated):
    """PID tracking of the target with the actuation; the vacuum gated by the error.

    Actuation (fraction of ``max_actuation``):
    ``a = clip(a_ff + kp e + ki I + kd de/dt, 0, 1)``, where ``e`` is the lateral tracking
    error (:func:`tracking_error`, units of ``L``), ``de/dt`` its rate from the observed
    velocities (derivative on the measurement: no derivative kick), ``a_ff`` the
    feed-forward actuation of the target shape (:meth:`ControlSpec.actuation_for` of the
    target's tip offset; ``feedforward=False`` drops it) and ``I = int e dt``. Anti-windup:
    ``I`` integrates only while vented, while ``|e| < integral_band`` or
    ``|de/dt| < integral_rate`` (the feed-forward does the large, fast moves: the transient
    does not charge the integrator, a steady offset, as under the payload, does), and not
    saturated in the error's direction (conditional integration); ``|ki I| <=
    integral_limit``.

    Vacuum (hysteresis): vented while tracking; jam (command ``jam_vacuum``) once
    ``|e| < settle_error`` and ``|de/dt| < settle_velocity`` have held for ``settle_time`` s;
    vent again only if ``|e| > unjam_error`` (``vent_on="target"``: only if the target's
    tip has moved by more than ``unjam_error`` since the jam, :data:`VENT_RULES`). At the
    jam the actuation is held at the PID's
    steady part ``a_ff + ki I`` (plus ``jammed_gain`` times the P and D terms; the
    integrator is frozen); after ``relax_delay`` s jammed (the vacuum lags its command by
    the env's ``vacuum_time_constant``, 0.15 s by default) it ramps to ``relax_fraction`` of
    that over ``relax_time`` s (``relax_delay=None``: held). ``vacuum`` (a number in [0, 1])
    fixes the vacuum command instead: no gate, no hold, plain PID tracking.

    Parameters (units): ``kp`` 1/L, ``ki`` 1/(L s), ``kd`` s/L, ``integral_band`` L,
    ``integral_rate`` L/s, ``integral_limit``,
    ``jammed_gain``, ``relax_fraction`` and ``jam_vacuum`` fractions, ``settle_error`` and
    ``unjam_error`` L, ``settle_velocity`` L/s, times s.

    Defaults: tuned on the default env (tendon, 0.02 s control period) for a fast, nearly
    critically damped approach; from rest, the shape error stays below
    :data:`PID_SETTLING_ERROR` (``L``) after :data:`PID_SETTLING_TIME` s on the default
    targets until the jam. The gate jams at partial vacuum, ``jam_vacuum = 0.4``, after
    ``settle_time = 0.3`` s of calm: a full vacuum compacts the sleeve and loses a few
    hundredths of ``L`` of the bend (above v = 0.5 the dilated convex side collapses), and
    an earlier jam locks a shape still ringing. Measured on the default env, 12 episodes
    (reset seeds 20000-20011) paired with never-jam: full vacuum after 0.1 s loses to it by
    1.17 +- 1.29; ``jam_vacuum`` 0.6 / 0.5 / 0.4 / 0.3 after 0.1 s beat it by 0.31 / 0.58 /
    1.50 / 1.51 (+- 0.9-1.4); 0.4 after 0.3 s by 2.81 +- 0.77 (10 of 12 episodes).
    ``vacuum=0.0`` tracks without jamming.
    """

    state_names = ("integral", "jammed", "calm_time", "jam_time", "hold", "jam_target")
    vector_states = ("integral", "hold", "jam_target")

    def __init__(self, spec: ControlSpec, *, kp: float = 2.0, ki: float = 1.0,
                 kd: float = 0.6, integral_limit: float = 0.3, integral_band: float = 0.03,
                 integral_rate: float = 0.2, feedforward: bool = True,
                 error: str = "tip", settle_error: float = 0.01, settle_velocity: float = 0.1,
                 settle_time: float = 0.3, unjam_error: float = 0.1,
                 relax_delay: float | None = 0.3, relax_time: float = 0.2,
                 relax_fraction: float = 0.0, jam_vacuum: float = 0.4,
                 jammed_gain: float = 0.0, vacuum: float | None = None,
                 vent_on: str = "error") -> None:
        super().__init__(spec, error=error, settle_error=settle_error,
                         settle_velocity=settle_velocity, settle_time=settle_time,
                         unjam_error=unjam_error, relax_delay=relax_delay,
                         relax_time=relax_time, relax_fraction=relax_fraction,
                         jam_vacuum=jam_vacuum, vent_on=vent_on)
        for name, val in (("kp", kp), ("ki", ki), ("kd", kd),
                          ("integral_limit", integral_limit), ("integral_band", integral_band),
                          ("integral_rate", integral_rate)):
            if not (val >= 0 and math.isfinite(val)):
                raise ValueError(f"{name}={val!r} is outside the valid range [0, inf)")
        if vacuum is not None and not 0.0 <= vacuum <= 1.0:
            raise ValueError(f"vacuum={vacuum!r} must be None (gated) or in [0, 1]")
        if not 0.0 <= jammed_gain <= 1.0:
            raise ValueError(f"jammed_gain={jammed_gain!r} is outside [0, 1]")
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.integral_limit = float(integral_limit)
        self.integral_band = float(integral_band)
        self.integral_rate = float(integral_rate)
        self.feedforward = bool(feedforward)
        self.vacuum = None if vacuum is None else float(vacuum)
        self.jammed_gain = float(jammed_gain)

    def _act(self, obs: Obs, st: np.ndarray) -> np.ndarray:
        e, edot = _lateral_error(obs, self.error)  # (n, d): d = 1 (2D) or 2 (3D)
        ci, ch = self._cols("integral"), self._cols("hold")
        sat = self.spec.saturate
        n = len(e)
        if self.vacuum is None:
            jammed, now = self._gate(e, edot, st, obs.target[:, -1, 1:])
        else:
            jammed = now = np.zeros(n, dtype=bool)
        a_ff = self.spec.feedforward_vector(obs.target[:, -1, 1:]) if self.feedforward \
            else np.zeros_like(e)
        # the hold: the PID's steady part (feed-forward + integral), free of P and D noise
        st[:, ch] = np.where(now[:, None], sat(a_ff + self.ki * st[:, ci]), st[:, ch])
        pd = self.kp * e + self.kd * edot
        raw = a_ff + self.ki * st[:, ci] + pd
        a = sat(raw)
        if self.ki > 0:
            fast = (_mag(e) >= self.integral_band) & (_mag(edot) >= self.integral_rate)
            if e.shape[1] == 1:  # saturated in the error's direction
                r, e1 = raw[:, 0], e[:, 0]
                wind = ((r >= 1.0) & (e1 > 0)) | ((r <= 0.0) & (e1 < 0)) | fast
            else:  # the error would push the excess over the saturation further out
                excess = raw - a
                excess = np.where(np.abs(excess) > 1e-9, excess, 0.0)
                wind = ((excess * e).sum(axis=1) > 0) | fast
            lim = self.integral_limit / self.ki
            st[:, ci] = np.clip(np.where((~jammed & ~wind)[:, None], st[:, ci] + e * self.dt,
                                         st[:, ci]), -lim, lim)
        if self.vacuum is not None:
            return self._action(np.full(n, self.vacuum), a)
        a_jam = sat(st[:, ch] + self.jammed_gain * pd)
        return self._action(self.jam_vacuum * jammed, self._held(a, a_jam, jammed, st))


class BangBangController(_Gated):
    """Full actuation while the tip is short of the target, none past it; the vacuum by the
    same hysteresis gate (and ``vent_on`` rule), hold and relaxation as
    :class:`PIDController`.

    ``a = 1`` if ``e + lead de/dt > deadband``, ``a = 0`` if it is below ``-deadband``, else
    the previous actuation (``e``: lateral tracking error, units of ``L``; ``lead`` s: the
    switching line of a relay with lead, which damps the relay's limit cycle; ``lead=0``
    switches on the sign of the error alone). At the jam the actuation is held at its
    running mean (exponential, time constant ``mean_time`` s), then relaxed as the PID's.
    Defaults tuned on the default env; ``settle_velocity`` is loose because the relay
    keeps the tip vibrating. On ``JamSegment-v1`` (lateral load, dearer tendon)
    ``mean_time=1.0, relax_delay=0.0`` is better: a small hold, let go at once (-4.46
    against -5.51 on 30 held-out seeds, with ``vent_on="target"``; ``agents/ppo.yaml``).
    """

    state_names = ("last", "mean", "jammed", "calm_time", "jam_time", "hold", "jam_target")
    vector_states = ("last", "mean", "hold", "jam_target")

    def __init__(self, spec: ControlSpec, *, deadband: float = 0.0, lead: float = 0.1,
                 error: str = "tip", settle_error: float = 0.02, settle_velocity: float = 1.0,
                 settle_time: float = 0.1, unjam_error: float = 0.1,
                 relax_delay: float | None = 0.3, relax_time: float = 0.2,
                 relax_fraction: float = 0.0, jam_vacuum: float = 1.0,
                 mean_time: float = 0.1, vent_on: str = "error") -> None:
        super().__init__(spec, error=error, settle_error=settle_error,
                         settle_velocity=settle_velocity, settle_time=settle_time,
                         unjam_error=unjam_error, relax_delay=relax_delay,
                         relax_time=relax_time, relax_fraction=relax_fraction,
                         jam_vacuum=jam_vacuum, vent_on=vent_on)
        for name, val in (("deadband", deadband), ("lead", lead)):
            if not (val >= 0 and math.isfinite(val)):
                raise ValueError(f"{name}={val!r} is outside the valid range [0, inf)")
        if not (mean_time > 0 and math.isfinite(mean_time)):
            raise ValueError(f"mean_time={mean_time!r} is outside the valid range (0, inf)")
        self.deadband, self.lead, self.mean_time = float(deadband), float(lead), float(mean_time)

    def _act(self, obs: Obs, st: np.ndarray) -> np.ndarray:
        e, edot = _lateral_error(obs, self.error)
        cl, cm, ch = self._cols("last"), self._cols("mean"), self._cols("hold")
        jammed, now = self._gate(e, edot, st, obs.target[:, -1, 1:])
        st[:, ch] = np.where(now[:, None], st[:, cm], st[:, ch])
        sw = e + self.lead * edot
        if sw.shape[1] == 1:
            a = np.where(sw > self.deadband, 1.0,
                         np.where(sw < -self.deadband, 0.0, st[:, cl]))
        else:  # full actuation toward the switching vector, once outside the deadband
            mag = _mag(sw)
            unit = sw / np.where(mag > 0, mag, 1.0)[:, None]
            a = np.where((mag > self.deadband)[:, None], self.spec.saturate(unit), st[:, cl])
        st[:, cl] = a
        st[:, cm] += (1.0 - math.exp(-self.dt / self.mean_time)) * (a - st[:, cm])
        return self._action(self.jam_vacuum * jammed, self._held(a, st[:, ch], jammed, st))


class OpenLoopController(Controller):
    """Reference schedule "bend, jam, relax", open loop in time (the target shape alone).

    The actuation ramps linearly from 0 to the feed-forward actuation of the target
    (:meth:`ControlSpec.actuation_for`) over ``ramp_time`` s (a ramp over about one period
    of the vented segment's first mode, ~0.6 s, leaves little oscillation; 0: a step), the
    vacuum is commanded to ``jam_vacuum`` from ``jam_time`` s (``None``: never), and from
    ``jam_time + relax_delay`` s the actuation ramps to ``relax_fraction`` of its value over
    ``relax_time`` s (``relax_delay=None``: never). Times in s from the episode start.
    """

    state_names = ("time",)

    def __init__(self, spec: ControlSpec, *, ramp_time: float = 0.6,
                 jam_time: float | None = 0.7, relax_delay: float | None = 0.3,
                 relax_time: float = 0.2, relax_fraction: float = 0.0,
                 jam_vacuum: float = 1.0) -> None:
        super().__init__(spec)
        for name, val in (("ramp_time", ramp_time), ("relax_time", relax_time)):
            if not (val >= 0 and math.isfinite(val)):
                raise ValueError(f"{name}={val!r} is outside the valid range [0, inf)")
        for name, val in (("jam_time", jam_time), ("relax_delay", relax_delay)):
            if val is not None and not val >= 0:
                raise ValueError(f"{name}={val!r} must be >= 0 or None")
        for name, val in (("relax_fraction", relax_fraction), ("jam_vacuum", jam_vacuum)):
            if not 0.0 <= val <= 1.0:
                raise ValueError(f"{name}={val!r} is outside [0, 1]")
        self.ramp_time = float(ramp_time)
        self.jam_time = None if jam_time is None else float(jam_time)
        self.relax_delay = None if relax_delay is None else float(relax_delay)
        self.relax_time, self.relax_fraction = float(relax_time), float(relax_fraction)
        self.jam_vacuum = float(jam_vacuum)

    def _act(self, obs: Obs, st: np.ndarray) -> np.ndarray:
        t = st[:, 0].copy()  # time of this action from the episode start, s
        st[:, 0] += self.dt
        a = self.spec.feedforward_vector(obs.target[:, -1, 1:])  # (n, d)
        if self.ramp_time > 0:
            a = a * np.clip((t + self.dt) / self.ramp_time, 0.0, 1.0)[:, None]
        if self.jam_time is None:
            return self._action(np.zeros_like(t), a)
        if self.relax_delay is not None:
            tr = t - self.jam_time - self.relax_delay
            if self.relax_time > 0:
                down = np.clip(tr / self.relax_time, 0.0, 1.0)
            else:
                down = (tr >= -1e-9).astype(np.float64)
            a = a * (1.0 - (1.0 - self.relax_fraction) * down)[:, None]
        u = self.jam_vacuum * (t >= self.jam_time - 1e-9)
        return self._action(u, a)


class NeverJamController(OpenLoopController):
    """Reference: the target's feed-forward actuation from the first step, held, and the
    vacuum always 0 (vented). An open-loop reference like the other two, so that the
    feedback controllers are compared with doing the obvious thing without feedback or
    jamming; the PID tracking without jamming is ``make_controller("pid", env, vacuum=0.0)``.
    ``ramp_time`` (s, default 0: a step) as :class:`OpenLoopController`'s."""

    def __init__(self, spec: ControlSpec, *, ramp_time: float = 0.0) -> None:
        super().__init__(spec, ramp_time=ramp_time, jam_time=None, relax_delay=None)


class AlwaysJamController(OpenLoopController):
    """Reference: the target's feed-forward actuation from the first step, held, and the
    vacuum command 1 from the first step (the sleeve jams before the segment has bent).
    ``ramp_time`` (s, default 0: a step) as :class:`OpenLoopController`'s."""

    def __init__(self, spec: ControlSpec, *, ramp_time: float = 0.0) -> None:
        super().__init__(spec, ramp_time=ramp_time, jam_time=0.0, relax_delay=None)


#: settling time (s) of the default PID on the default env's targets, from rest: the shape
#: error stays below PID_SETTLING_ERROR from then on until the jam (tests/agents)
PID_SETTLING_TIME = 0.45
#: shape error threshold of PID_SETTLING_TIME (RMS centreline error, units of L)
PID_SETTLING_ERROR = 0.02

CONTROLLERS: dict[str, type[Controller]] = {
    "pid": PIDController,
    "bang-bang": BangBangController,
    "never-jam": NeverJamController,
    "always-jam": AlwaysJamController,
    "open-loop": OpenLoopController,
}


def make_controller(name: str, env_or_observation_structure: Any, *,
                    control_period: float | None = None, feedforward: Any = None,
                    **params: Any) -> Controller:
    """Controller ``name`` (a key of :data:`CONTROLLERS`) for an env, a vector env, a
    :class:`ControlSpec` or an ``observation_structure`` dict; ``params`` go to its
    constructor. ``control_period`` (s) and ``feedforward`` (points, see
    :class:`ControlSpec`) override what :func:`control_spec` reads from the env."""
    if name not in CONTROLLERS:
        raise ValueError(f"controller {name!r} is not one of {', '.join(map(repr, CONTROLLERS))}")
    spec = control_spec(env_or_observation_structure, control_period=control_period,
                        feedforward=feedforward)
    return CONTROLLERS[name](spec, **params)
