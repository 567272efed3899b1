"""``JamSegment-v0``: hold a bent shape with a tendon and the vacuum, then keep it under a payload.

See :class:`JamSegmentEnv` for the specification (spaces, reward, episode, arguments).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import fields
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from jamgym import ReducedConfig, ReducedSegment, Segment, SegmentConfig, SimulationError
from jamgym._checks import check_choice, check_int, check_real
from jamgym.detmath import matmul

from . import shipped

__all__ = ["JamSegmentEnv", "DEFAULT_EPISODE_LENGTH", "V1_KWARGS", "MODELS"]

#: the physics an env can run (its ``model`` argument): the DEM :class:`jamgym.Segment`, or
#: the reduced-order :class:`jamgym.ReducedSegment` (planar and 3D; calibrated on the DEM
#: default, docs/reduced.md)
MODELS = ("dem", "reduced")

#: ``ReducedConfig`` fields that ``reduced_params`` may not change: they fix the
#: observation's size and frame, which are the DEM config's
_REDUCED_FIXED = ("length", "n_nodes", "axis", "dim")

DEFAULT_EPISODE_LENGTH = 100
"""Control steps per episode (the env truncates itself; the ids register no time limit)."""

#: damping rate (1/s) of the settling runs that make the starting state and the targets:
#: near critical for the vented hanging segment's first (pendulum-like) mode, ~8-9 rad/s
SETTLE_DAMPING = 20.0
#: velocities are observed as the distance (in units of L) covered in this time, s
VELOCITY_TIME = 0.1
#: bounds of the observed positions (units of L) and velocities (see VELOCITY_TIME)
POSITION_BOUND = 2.0
VELOCITY_BOUND = 10.0
#: per-step shape error and payload deflection are capped here (units of L) in the reward
ERROR_CAP = 2.0

#: the arguments that make ``JamSegment-v1`` of this class (registered in ``jamgym``)
V1_KWARGS = {"lateral_load_range": (0.05, 0.15), "actuation_weight": 0.2,
             "conditioning_cycles": 1}

#: s (times ``time_scale``) at full vacuum in each conditioning cycle of the start state
CONDITIONING_JAM_TIME = 0.2

#: the weighted reward terms in ``info``; the reward is their sum
_WEIGHTED = ("reward_shape", "reward_payload", "reward_actuation", "reward_vacuum",
             "reward_unstable")

_DEFAULT_MAX_ACTUATION = {"tendon": 1.5, "tip_force": 0.2}

# Process-wide caches, shared by every env of the same segment (configuration and packing
# seed): the settled starting state, and the target centrelines (the settled, vented
# segment under a fixed actuation). Both are pure functions of their keys.
# Only an env's own computations fill them (never an unpickled env: see __setstate__).
_START_CACHE: dict[tuple, dict] = {}
_TARGET_CACHE: dict[tuple, np.ndarray] = {}

#: version of the pickled state (:meth:`JamSegmentEnv.__getstate__`)
_PICKLE_VERSION = 2


def _check_range(name: str, value, lo: float, hi: float | None) -> tuple[float, float]:
    try:
        a, b = value
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a pair (low, high), got {value!r}") from None
    a = check_real(f"{name}[0]", a, lo, hi)
    b = check_real(f"{name}[1]", b, lo, hi)
    if a > b:
        raise ValueError(f"{name}={tuple(value)!r} must have low <= high")
    return (a, b)


def is_calibrated(config: SegmentConfig) -> bool:
    """Whether ``model="reduced"`` has DEM-calibrated parameters for ``config``
    (:func:`jamgym.calibrate.calibrated_config`; today only ``SegmentConfig()`` and
    ``SegmentConfig(dim=3)``)."""
    from jamgym.calibrate import calibrated_config

    try:
        calibrated_config(config.dim, segment_config=config)
    except ValueError:
        return False
    return True


class JamSegmentEnv(gym.Env[np.ndarray, np.ndarray]):
    """Shape holding with a planar granular-jamming segment.

    ## Description

    A 15 cm soft segment (:class:`jamgym.Segment`: an elastic core in a sleeve of glass
    beads closed by a latex membrane) hangs from its clamped base. A tendon from the tip to
    an anchor beside the base (on the segment's ``+normal`` side) bends it; vacuum in the
    membrane jams the beads and stiffens it. Each episode asks for a bent target shape,
    reached by the same segment in a previous (cached) simulation, and hangs a payload of
    sampled mass at the tip at a sampled time: the agent must bend the segment to the target
    and keep it there, cheaply, when the payload comes. Jamming locks the shape, so that the
    tendon can be released.

    ``JamSegment-v1`` (the same class with :data:`V1_KWARGS`) is the task in which jamming
    pays. In v0 the payload hangs along the axis of the hanging segment and the tendon is
    cheap, so a PID that never jams beats every jamming controller (docs/controllers.md). v1
    changes three things:

    - with the payload comes a lateral tip load of 0.05-0.15 N, toward or away from the
      tendon side. A vented segment, ~9 N/m, gives way by 0.04-0.11 L; a jammed one,
      ~1000 N/m, by a fraction of a millimetre;
    - holding the tendon costs four times more (``actuation_weight`` 0.2);
    - the start state has been through one vacuum cycle. Before the planar pressure-loop
      fix (2026-12-25) that compacted the sleeve for good, an artefact of the fault (the
      loop pushed the sleeve along the axis): the first jam shortened a fresh segment by
      7.5 % of L and left it 2-5 % shorter vented. Since the fix the vented sleeve carries
      no axial load and the core restores the length after every cycle (within 0.11 % of
      L over 5 packings x 5 cycles); a jam shortens by 3.2-7.8 %, with no trend over the
      cycles. The cycle now only rearranges the beads; it stays, as it defines the task.

    ## Action Space

    ``Box(0, 1, (2,), float32)`` (values outside are clipped):

    | Num | Action                | Min | Max | Unit                                   |
    |-----|-----------------------|-----|-----|----------------------------------------|
    | 0   | vacuum command ``u``  | 0   | 1   | fraction of ``config.p_max``           |
    | 1   | actuation ``a``       | 0   | 1   | fraction of ``max_actuation`` (N)      |

    The actual vacuum ``v`` follows the command through a first-order lag of time constant
    ``vacuum_time_constant``, integrated exactly (``v <- u + (v - u) exp(-h / tau)``) over
    sub-intervals ``h`` of at most ``tau / 8`` of the control step, each holding the exact
    mean of the exponential over it. The actuation is held for the whole control step:
    ``actuation="tendon"`` sets the tendon tension ``a * max_actuation``;
    ``actuation="tip_force"`` pushes the tip with ``a * max_actuation`` along the fixed rest
    normal. The physics runs ``round(control_period / config.dt)`` segment time steps per
    control step.

    ## Observation Space

    A bounded ``float32`` ``Box``. Positions are relative to the base and expressed in the
    rest frame of the segment (component 0 along the rest axis, component 1 along its
    normal), in units of ``L = config.length``; the base node (clamped) is left out, so each
    centreline has ``n = config.n_core - 1`` points. Every value is clipped to its bounds.
    :attr:`observation_structure` maps each name to its slice:

    | Name           | Size  | Bounds        | Meaning                                       |
    |----------------|-------|---------------|-----------------------------------------------|
    | ``positions``  | 2 n   | [-2, 2]       | core centreline, (x_i - x_base) / L           |
    | ``velocities`` | 2 n   | [-10, 10]     | core velocities times 0.1 s, / L              |
    | ``vacuum``     | 1     | [0, 1]        | actual vacuum level ``v``                     |
    | ``last_action``| 2     | [0, 1]        | the previous action (zeros after reset)       |
    | ``target``     | 2 n   | [-2, 2]       | target centreline / L (same frame)            |
    | ``time``       | 1     | [0, 1]        | control step / ``episode_length``             |
    | ``payload``    | 1     | [0, 1]        | hung payload / ``payload_range[1]``; only     |
    |                |       |               | with ``observe_payload=True``                 |

    With the default segment (21 core nodes) the observation has 124 entries (125 with the
    payload).

    ## Rewards

    Each step, with the state at the end of the control step,

    ``r = -(w_shape e_shape + w_payload e_payload + w_act a^2 + w_vac v)``

    - ``e_shape``: RMS distance between the core centreline and the target over all free
      core nodes (not the tip alone), in units of ``L`` (capped at 2);
    - ``e_payload``: distance of the tip from where it was when the payload was hung, in
      units of ``L`` (0 before; capped at 2);
    - ``a^2``: actuation cost (``a`` the actuation fraction); ``v``: the actual vacuum.

    ``info`` reports each raw term (``shape_error``, ``payload_deflection``,
    ``actuation_cost``, ``vacuum_cost``) and each weighted term (``reward_shape``,
    ``reward_payload``, ``reward_actuation``, ``reward_vacuum``, ``reward_unstable``; they
    sum to the reward). A step that ends the episode as unstable gets only
    ``reward_unstable = -c_max (episode_length - k)``, where
    ``c_max = 2 w_shape + 2 w_payload + w_act + w_vac`` is the largest per-step cost and
    ``k`` the number of steps taken before it, so that diverging never pays (its raw terms
    in ``info`` are those of the last good step).

    ## Starting State

    The segment at rest: vented, unloaded, settled under gravity (``settle_time`` of damped
    motion after construction), the same state every episode (restored bit for bit). Per
    episode ``reset`` samples, from ``self.np_random``: the target (uniformly one of the
    ``len(target_actuations)`` cached target shapes), the payload mass (uniform in
    ``payload_range``) and the payload time (uniform in ``payload_time_range``, as a fraction
    of ``episode_length``; the payload is hung at the start of control step
    ``ceil(fraction * episode_length)``).

    Targets: target ``j`` is the settled centreline of the vented segment under the constant
    actuation ``target_actuations[j] * max_actuation`` (damped settling, no payload), so it
    is a shape this segment takes. The registered envs' targets and settled starts ship with
    the package (:mod:`envs.shipped`: the same on every machine); other arguments simulate
    theirs once per process the first time they are sampled (about 5 s of wall time for the
    default segment) and cache them for every env of the same segment. Default targets
    (0.6, 0.9 and 1.2 N of tendon), shipped: tip 9.4, 18.7 and 36.1 mm off the rest axis
    (0.0628, 0.1250 and 0.2408 L; the start's tip -0.0036 L). Simulated elsewhere before
    they shipped, they came out up to 12 % apart (0.056, 0.120, 0.267 L at 84a44b7).

    ``reset(options=...)`` accepts ``target_index`` (int), ``payload_mass`` (kg) and
    ``payload_fraction`` (fraction of the episode) to fix these draws (the random draws are
    still made, so the generator advances the same way).

    Lateral load (``lateral_load_range`` with an upper bound above 0): ``reset`` then also
    draws a magnitude, uniform in the range (N), and a direction ``lateral_angle``: 0 or pi,
    equally likely (3D: uniform in [0, 2 pi) from n1 toward n2). These two draws come after
    the others, and only then, so that v0's draws are unchanged. From the payload's step on,
    the tip carries the force ``lateral_load * cos(lateral_angle) * normal`` (3D:
    ``cos n1 + sin n2``), on top of a ``"tip_force"`` actuation. The options
    ``lateral_load`` (N) and ``lateral_angle`` (rad) fix them; ``info`` reports both.

    ## Episode End

    - Termination: the simulation diverges (:class:`jamgym.SimulationError`) or yields a
      non-finite value. ``info["unstable"]`` is then ``True`` (``False`` on every other
      step), ``info["error"]`` says why, the observation is the last finite one and the
      reward is the penalty above; call ``reset`` next.
    - Truncation: after ``episode_length`` control steps. The env truncates itself (the
      ids are registered without a ``TimeLimit``, so ``episode_length`` governs
      ``gymnasium.make`` and ``make_vec`` too).

    After either, ``step`` raises a ``RuntimeError`` until ``reset`` is called.

    ## Arguments

    ``gymnasium.make("jamgym:JamSegment-v0", **kwargs)`` or ``JamSegmentEnv(**kwargs)``:

    | Argument               | Default          | Meaning                                     |
    |------------------------|------------------|---------------------------------------------|
    | ``config``             | SegmentConfig()  | the segment (:class:`jamgym.SegmentConfig`) |
    | ``control_period``     | 0.02             | s per control step, >= ``config`` dt        |
    | ``episode_length``     | 100              | control steps per episode                   |
    | ``payload_range``      | (0.01, 0.05)     | payload mass range, kg                      |
    | ``payload_time_range`` | (0.4, 0.6)       | payload time range, fraction of the episode |
    | ``shape_weight``       | 1.0              | ``w_shape``                                 |
    | ``payload_weight``     | 1.0              | ``w_payload``                               |
    | ``actuation_weight``   | 0.05             | ``w_act``                                   |
    | ``vacuum_weight``      | 0.01             | ``w_vac``                                   |
    | ``actuation``          | "tendon"         | ``"tendon"`` or ``"tip_force"``             |
    | ``max_actuation``      | 1.5 / 0.2        | N at ``a = 1`` (tendon / tip force default) |
    | ``vacuum_time_constant``| 0.15            | s, pneumatic lag of the vacuum (0: none)    |
    | ``target_actuations``  | (0.4, 0.6, 0.8)  | actuation fractions of the target shapes    |
    | ``settle_time``        | 0.4              | s of damped settling for the start state    |
    | ``segment_seed``       | 0                | seed of the bead packing                    |
    | ``observe_payload``    | False            | append the hung payload to the observation  |
    | ``lateral_load_range`` | (0, 0)           | N, magnitude of the lateral tip load        |
    | ``conditioning_cycles``| 0                | vacuum cycles of the start state (0-10)     |
    | ``model``              | "dem"            | ``"dem"`` or ``"reduced"`` (see below)      |
    | ``reduced_params``     | None             | ReducedConfig fields to change (reduced)    |
    | ``render_mode``        | None             | ``None`` or ``"rgb_array"``                 |

    Defaults: the tendon maximum, 1.5 N, stays below the tension that folds the hanging
    default segment up toward its base (1.6 N does, measured); the tip-force maximum, 0.2 N,
    is the figures' tip load. ``settle_time`` = 0.4 s: the vented beads have finished
    slumping after 0.3 s (measured).

    The vacuum time constant is an estimate, not a measurement: vacuum-driven jamming
    grippers and jamming continuum segments on short vacuum lines (e.g. Brown et al., PNAS
    107, 2010; Cheng et al., ICRA 2012; Ranzani et al., Bioinspir. Biomim. 10, 2015) jam and
    unjam on the order of a few tenths of a second, which for a bag of a few tens of
    millilitres we read as a first-order time constant of about 0.1-0.3 s; 0.15 s is taken
    in that range.

    ## Physics: ``model="dem"`` or ``"reduced"``

    ``model="dem"`` (default) simulates the bonded-particle DEM :class:`jamgym.Segment`.
    ``model="reduced"`` simulates the planar reduced-order :class:`jamgym.ReducedSegment`
    built by ``ReducedConfig.from_segment(config)`` (same length, node count, core EI and
    EA, axis, gravity and tendon anchor; the moving mass from
    :func:`jamgym.reduced.estimate_segment_mass`, so no DEM segment is built), with
    ``reduced_params`` (a mapping of other :class:`jamgym.ReducedConfig` fields, e.g.
    ``{"dt": 2e-3}``; not ``length``, ``n_nodes``, ``axis``) changed. It steps at its own
    ``dt`` (default 1e-3 s: 20 steps per control step); the env ran 270-310 times as many
    steps/s as the DEM env on one thread (``benchmarks/reduced_env.py``,
    docs/environments.md).
    Everything else is the same: spaces, reward, episode length, the vacuum lag, the
    tendon, payload and lateral load, the random draws of ``reset`` for a seed, divergence
    handling, pickling, and the targets, which are the DEM's (the shipped ones; otherwise
    simulated by a DEM env of the same arguments), so a policy moves between the two models
    unchanged. The start state is the reduced segment's own, made by the same protocol
    (``settle_time`` of damped settling, ``conditioning_cycles`` vacuum cycles, velocities
    zeroed). ``render`` draws its centreline and a sleeve band of ``config.outer_radius``.

    The reduced model's parameters for ``config = SegmentConfig()`` (the registered envs)
    come in two layers: the static calibration on a freshly jammed DEM segment
    (``jamgym/data/reduced_2d.json``, ``jamgym calibrate``), and over it the **env-path
    fit** (``envs/data/reduced_env_2d.json``, :mod:`envs.fidelity`): the sleeve law,
    shortening, compaction and damping refitted to 20 DEM episodes of ``JamSegment-v1``
    under random piecewise-constant actions and to the vented static shapes, because the
    DEM's jammed sleeve after the env's vented settle is several times softer than a
    freshly jammed one. ``reduced_params`` go over both. Measured on 20 other DEM
    episodes: the centreline stays 0.02-0.05 L from the DEM's (median of the time
    averages 0.038 L) and the returns differ by a median 10 %; the baseline controllers
    rank the same (Spearman 0.9) but their returns differ by up to 5 (docs/reduced.md).
    Other configs get ``ReducedConfig.from_segment``'s uncalibrated placeholders (with a
    warning). Use it for fast experiments, and evaluate on the DEM.

    ## Version History

    | Version | Change                                                              |
    |---------|---------------------------------------------------------------------|
    | v0      | Initial version                                                     |
    | v1      | lateral tip load with the payload, ``actuation_weight`` 0.2, one     |
    |         | conditioning vacuum cycle (:data:`V1_KWARGS`); same spaces            |
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    #: the segment dimension this env takes (``config.dim``)
    _DIM = 2

    def __init__(
        self,
        config: SegmentConfig | None = None,
        *,
        control_period: float = 0.02,
        episode_length: int = DEFAULT_EPISODE_LENGTH,
        payload_range: tuple[float, float] = (0.01, 0.05),
        payload_time_range: tuple[float, float] = (0.4, 0.6),
        shape_weight: float = 1.0,
        payload_weight: float = 1.0,
        actuation_weight: float = 0.05,
        vacuum_weight: float = 0.01,
        actuation: str = "tendon",
        max_actuation: float | None = None,
        vacuum_time_constant: float = 0.15,
        target_actuations: tuple[float, ...] = (0.4, 0.6, 0.8),
        settle_time: float = 0.4,
        segment_seed: int = 0,
        observe_payload: bool = False,
        lateral_load_range: tuple[float, float] = (0.0, 0.0),
        conditioning_cycles: int = 0,
        model: str = "dem",
        reduced_params: Mapping[str, Any] | None = None,
        render_mode: str | None = None,
    ) -> None:
        cfg = SegmentConfig(dim=self._DIM) if config is None else config
        if not isinstance(cfg, SegmentConfig):
            raise TypeError(f"config must be a jamgym.SegmentConfig, got {type(cfg).__name__}")
        if cfg.dim != self._DIM:
            raise ValueError(f"config.dim={cfg.dim!r}: {type(self).__name__} needs a "
                             f"SegmentConfig(dim={self._DIM}) (JamSegmentEnv: dim=2, "
                             "JamSegment3DEnv: dim=3)")
        self.config = cfg
        self.control_period = check_real("control_period", control_period, 0.0, None,
                                         lo_open=True)
        self.episode_length = check_int("episode_length", episode_length, 1, None)
        self.payload_range = _check_range("payload_range", payload_range, 0.0, None)
        self.payload_time_range = _check_range("payload_time_range", payload_time_range,
                                               0.0, 1.0)
        self.shape_weight = check_real("shape_weight", shape_weight, 0.0, None)
        self.payload_weight = check_real("payload_weight", payload_weight, 0.0, None)
        self.actuation_weight = check_real("actuation_weight", actuation_weight, 0.0, None)
        self.vacuum_weight = check_real("vacuum_weight", vacuum_weight, 0.0, None)
        self.actuation = check_choice("actuation", actuation, ("tendon", "tip_force"))
        self.max_actuation = check_real(
            "max_actuation",
            _DEFAULT_MAX_ACTUATION[actuation] if max_actuation is None else max_actuation,
            0.0, None, lo_open=True)
        self.vacuum_time_constant = check_real("vacuum_time_constant", vacuum_time_constant,
                                               0.0, None)
        if isinstance(target_actuations, (str, bytes)) or not hasattr(target_actuations,
                                                                       "__len__"):
            raise TypeError("target_actuations must be a sequence of fractions in [0, 1], "
                            f"got {target_actuations!r}")
        if len(target_actuations) == 0:
            raise ValueError("target_actuations must hold at least one fraction in [0, 1], "
                             "got an empty sequence")
        self.target_actuations = tuple(check_real(f"target_actuations[{i}]", f, 0.0, 1.0)
                                       for i, f in enumerate(target_actuations))
        self.settle_time = check_real("settle_time", settle_time, 0.0, None)
        self.segment_seed = check_int("segment_seed", segment_seed, 0, None)
        if not isinstance(observe_payload, (bool, np.bool_)):
            raise TypeError(f"observe_payload must be a bool, got {observe_payload!r}")
        self.observe_payload = bool(observe_payload)
        self.lateral_load_range = _check_range("lateral_load_range", lateral_load_range,
                                               0.0, None)
        self.conditioning_cycles = check_int("conditioning_cycles", conditioning_cycles, 0,
                                             10)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode={render_mode!r} is not one of None, "
                             + ", ".join(map(repr, self.metadata["render_modes"])))
        self.render_mode = render_mode
        self.model = check_choice("model", model, MODELS)
        if reduced_params is not None and not isinstance(reduced_params, Mapping):
            raise TypeError("reduced_params must be a mapping of ReducedConfig fields, got "
                            f"{reduced_params!r}")
        if reduced_params and self.model != "reduced":
            raise ValueError(f"reduced_params={dict(reduced_params)!r} is only for "
                             f"model='reduced' (model={self.model!r})")
        self._kwargs = dict(
            config=cfg, control_period=control_period, episode_length=episode_length,
            payload_range=payload_range, payload_time_range=payload_time_range,
            shape_weight=shape_weight, payload_weight=payload_weight,
            actuation_weight=actuation_weight, vacuum_weight=vacuum_weight,
            actuation=actuation, max_actuation=max_actuation,
            vacuum_time_constant=vacuum_time_constant, target_actuations=target_actuations,
            settle_time=settle_time, segment_seed=segment_seed,
            observe_payload=observe_payload, lateral_load_range=lateral_load_range,
            conditioning_cycles=conditioning_cycles, model=model,
            reduced_params=reduced_params, render_mode=render_mode)

        # the segment, built once; its settled state is the start of every episode
        self.reduced_config: ReducedConfig | None = None
        if self.model == "dem":
            self.segment = seg = Segment(cfg, seed=self.segment_seed)
        else:
            self.reduced_config = self._reduced_config(cfg, reduced_params)
            self.segment = seg = ReducedSegment(self.reduced_config, seed=self.segment_seed)
        if self.control_period < seg.dt:
            raise ValueError(f"control_period={control_period!r} is outside the valid range "
                             f"[{seg.dt:.4g}, inf) (at least one segment time step, "
                             f"config dt = {seg.dt:.4g} s)")
        self._n_sub = max(1, int(round(self.control_period / seg.dt)))
        self._period = self._n_sub * seg.dt  # the simulated control period, s
        self._n_chunks = 1 if self.vacuum_time_constant == 0 else \
            max(1, math.ceil(8.0 * self._period / self.vacuum_time_constant))
        self._chunk_steps = np.diff(np.linspace(0, self._n_sub, self._n_chunks + 1)
                                    .round().astype(np.int64))
        self._chunk_steps = self._chunk_steps[self._chunk_steps > 0]
        # the DEM segment's key (its start and, with the actuation, its targets: the targets
        # of a reduced env are the DEM's); the start of a reduced env has its own key
        self._segment_key = (cfg, self.segment_seed, self.settle_time,
                             self.conditioning_cycles)
        self._start_key = self._segment_key if self.model == "dem" else \
            ("reduced", self.reduced_config, self.settle_time, self.conditioning_cycles)
        self._side_force = np.zeros(cfg.dim)  # lateral tip load of this episode, N (world)
        self._lateral_load = 0.0
        self._lateral_angle = 0.0
        self._settle_damping = SETTLE_DAMPING / self.time_scale
        self._velocity_time = VELOCITY_TIME * self.time_scale
        self._start_state = self._settled_state()
        self._targets: dict[int, np.ndarray] = {}  # the target shapes this env has used
        self._axis = np.asarray(cfg.axis, dtype=float)
        self._nrm = seg.normal
        self._frame = self._make_frame()  # world -> rest-frame columns (s, n) / (s, n1, n2)
        self.metadata = {**type(self).metadata, "render_fps": round(1.0 / self._period)}

        self.observation_structure, self.observation_space, self.action_space = \
            self._layout(cfg, self.observe_payload)
        self._obs_low = self.observation_space.low
        self._obs_high = self.observation_space.high
        n_act = self._n_action
        d = cfg.dim

        self._c_max = (ERROR_CAP * (self.shape_weight + self.payload_weight)
                       + self.actuation_weight + self.vacuum_weight)
        self._fig = None
        self._needs_reset = True
        self._step_count = 0
        self._vacuum = 0.0
        self._last_action = np.zeros(n_act)
        self._pending_action = np.zeros(n_act)
        self._target = np.zeros((cfg.n_core, d))
        self._target_index = 0
        self._payload_mass = 0.0
        self._payload_step = 0
        self._hung = False
        self._tip_at_hang = np.zeros(d)
        self._last_obs = None
        self._last_info: dict[str, Any] = {}
        self._base = np.zeros(d)

    # ------------------------------------------------------------------ spaces
    @classmethod
    def _n_action_for(cls, cfg: SegmentConfig) -> int:
        """Entries of the action for a segment of ``cfg``."""
        return 2

    @classmethod
    def _layout(cls, cfg: SegmentConfig, observe_payload: bool
                ) -> tuple[dict[str, slice], spaces.Box, spaces.Box]:
        """(observation structure, observation space, action space) for ``cfg``."""
        n = cfg.n_core - 1
        d = cfg.dim
        n_act = cls._n_action_for(cfg)
        sizes = [("positions", d * n, -POSITION_BOUND, POSITION_BOUND),
                 ("velocities", d * n, -VELOCITY_BOUND, VELOCITY_BOUND),
                 ("vacuum", 1, 0.0, 1.0), ("last_action", n_act, 0.0, 1.0),
                 ("target", d * n, -POSITION_BOUND, POSITION_BOUND), ("time", 1, 0.0, 1.0)]
        if observe_payload:
            sizes.append(("payload", 1, 0.0, 1.0))
        structure: dict[str, slice] = {}
        lo, hi, k = [], [], 0
        for name, size, a, b in sizes:
            structure[name] = slice(k, k + size)
            lo += [a] * size
            hi += [b] * size
            k += size
        obs = spaces.Box(np.array(lo, dtype=np.float32), np.array(hi, dtype=np.float32),
                         dtype=np.float32)
        return structure, obs, spaces.Box(0.0, 1.0, (n_act,), dtype=np.float32)

    @classmethod
    def spaces_for(cls, config: SegmentConfig | None = None, observe_payload: bool = False,
                   **_other: Any) -> tuple[spaces.Box, spaces.Box]:
        """(observation space, action space) of the env these arguments make, without
        building its segment (the other arguments do not change the spaces)."""
        cfg = SegmentConfig(dim=cls._DIM) if config is None else config
        if not isinstance(cfg, SegmentConfig):
            raise TypeError(f"config must be a jamgym.SegmentConfig, got {type(cfg).__name__}")
        _, obs, act = cls._layout(cfg, bool(observe_payload))
        return obs, act

    # ------------------------------------------------------------------ dimension hooks
    # (overridden by envs.jam_segment3d.JamSegment3DEnv)
    @property
    def time_scale(self) -> float:
        """Simulated seconds per second of the unscaled segment's dynamics: 1 here (the
        planar segment's timings are its own); the 3D env's ``sqrt(mass_scaling)``. The
        settling damping is ``SETTLE_DAMPING / time_scale`` and velocities are observed
        over ``VELOCITY_TIME * time_scale``."""
        return 1.0

    @property
    def _n_action(self) -> int:
        return self._n_action_for(self.config)

    def _make_frame(self) -> np.ndarray:
        return np.stack([self._axis, self._nrm], axis=1)

    def _draw_lateral_angle(self, rng: np.random.Generator) -> float:
        """Direction of the lateral load, rad: 0 (``+normal``, the tendon's side) or pi."""
        return float(math.pi * rng.integers(2))

    def _lateral_direction(self, angle: float) -> np.ndarray:
        """Unit lateral vector (world frame) at ``angle`` from the first lateral axis of
        the rest frame (2D: ``cos(angle) normal``)."""
        return math.cos(angle) * self._frame[:, 1]

    def _target_key(self, j: int) -> tuple:
        return (self._segment_key, self.actuation, self.max_actuation,
                self.target_actuations[j])

    def _target_load(self, j: int) -> Any:
        """What :meth:`_apply_actuation` takes to hold target ``j``."""
        return self.target_actuations[j] * self.max_actuation

    def _actuation(self, act: np.ndarray) -> tuple[Any, Any]:
        """(load for :meth:`_apply_actuation`, actuation ``a`` for :meth:`_terms`) of a
        clipped action."""
        return float(act[1]) * self.max_actuation, float(act[1])

    def _actuation_terms(self, a: Any) -> tuple[float, float]:
        """(raw actuation cost, weighted reward term) of actuation ``a``."""
        return a * a, -self.actuation_weight * a * a

    # ------------------------------------------------------------------ cached states
    def _settled_state(self) -> dict:
        """The vented, unloaded segment after ``settle_time`` of damped motion and
        ``conditioning_cycles`` vacuum cycles (each: full vacuum for
        ``CONDITIONING_JAM_TIME``, then vented for ``settle_time``), cached; the registered
        envs' states ship with the package (:mod:`envs.shipped`)."""
        state = _START_CACHE.get(self._start_key)
        if state is None and self.model == "reduced":  # instant: made, never shipped
            state = self._settled_reduced_state()
            _START_CACHE[self._start_key] = state
        if state is None:  # the shipped state of a registered env's segment (envs.shipped)
            state = shipped.load_start(self._segment_key, self.segment.get_state())
            if state is not None:
                _START_CACHE[self._segment_key] = state
        if state is None:
            seg = self.segment
            rate = seg.world.damping_rate
            seg.world.damping_rate = self._settle_damping
            self._settle_and_condition(seg)
            seg.world.damping_rate = rate
            n = seg.world.n
            seg.world.set_velocities(np.arange(n), np.zeros((n, seg.dim)))
            seg.world.set_angular_velocities(np.arange(n), np.zeros(n) if seg.dim == 2
                                             else np.zeros((n, 3)))
            state = seg.get_state()
            _START_CACHE[self._segment_key] = state
        return state

    def _settle_and_condition(self, seg: Segment | ReducedSegment) -> None:
        """The start's protocol after the build: ``settle_time`` vented, then
        ``conditioning_cycles`` vacuum cycles (full vacuum for ``CONDITIONING_JAM_TIME``,
        vented for ``settle_time``)."""
        seg.run(self.settle_time)
        for _ in range(self.conditioning_cycles):  # jam fully, vent, settle again
            seg.set_vacuum(1.0)
            seg.run(CONDITIONING_JAM_TIME * self.time_scale)
            seg.set_vacuum(0.0)
            seg.run(self.settle_time)

    def _settled_reduced_state(self) -> dict:
        """:meth:`_settled_state` of the reduced segment: the same protocol (vented,
        unloaded, ``settle_time`` at the settling damping rate, ``conditioning_cycles``
        vacuum cycles, velocities zeroed), run on a copy of the segment whose only change is
        the damping rate; its state, with this segment's config. A fraction of a second."""
        seg = self.segment
        settling = ReducedSegment(seg.config.with_(damping_rate=self._settle_damping),
                                  seed=self.segment_seed)
        self._settle_and_condition(settling)
        state = settling.get_state()
        state["v"] = np.zeros_like(state["v"])
        state["config"] = seg.config
        seg.check_state(state)
        return state

    def _target_shape(self, j: int) -> np.ndarray:
        """Core positions (world frame, m) of target ``j`` (simulated once, cached). The
        targets of ``model="reduced"`` are the DEM's (shipped, or simulated by a DEM env of
        the same arguments), so both models face the same task."""
        shape = self._targets.get(j)
        if shape is None:
            key = self._target_key(j)
            shape = _TARGET_CACHE.get(key)
            if shape is None:
                shape = shipped.load_target(key, self.config.n_core, self.config.dim)
            if shape is None and self.model != "dem":
                twin = type(self)(**{**self._kwargs, "model": "dem", "reduced_params": None,
                                     "render_mode": None})
                shape = twin._target_shape(j)
                twin.close()
            if shape is None:
                shape = self._simulate_target(self._target_load(j))
            _TARGET_CACHE[key] = shape
            self._targets[j] = shape
        return shape.copy()

    def _simulate_target(self, load: Any, chunk: float = 0.05, t_min: float = 0.3,
                         t_max: float = 1.5, tol: float = 5e-4) -> np.ndarray:
        """Settle the vented segment (damped) under ``load`` until the core moves less than
        ``tol * L`` per ``chunk`` s (at least ``t_min``, at most ``t_max`` s; the three
        times are multiplied by :attr:`time_scale`)."""
        ts = self.time_scale
        chunk, t_min, t_max = chunk * ts, t_min * ts, t_max * ts
        seg = self.segment
        seg.set_state(self._start_state)
        seg.world.damping_rate = self._settle_damping
        seg.set_vacuum(0.0)
        self._apply_actuation(load)
        t, prev = 0.0, seg.core_positions()
        while t < t_max - 1e-12:
            seg.run(chunk)
            t += chunk
            x = seg.core_positions()
            moved = float(np.abs(x - prev).max())
            prev = x
            if t >= t_min and moved < tol * self.config.length:
                break
        seg.set_state(self._start_state)  # also restores the damping rate and the loads
        return prev

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _reduced_config(cfg: SegmentConfig, params: Mapping[str, Any] | None
                        ) -> ReducedConfig:
        """The reduced model of ``cfg`` with ``params`` (ReducedConfig fields) changed: the
        DEM-calibrated parameters (:func:`jamgym.calibrate.calibrated_config`, shipped) when
        ``cfg`` is the config they were calibrated on (``SegmentConfig()``,
        ``SegmentConfig(dim=3)``), otherwise ``ReducedConfig.from_segment(cfg)``'s
        uncalibrated placeholders, with a warning; their moving mass estimated from ``cfg``
        (planar: :func:`jamgym.reduced.estimate_segment_mass`, no DEM segment is built;
        3D: the DEM segment is built once to weigh it, about 20 s)."""
        params = dict(params or {})
        names = [f.name for f in fields(ReducedConfig)]
        unknown = sorted(set(params) - set(names))
        if unknown:
            raise ValueError(f"reduced_params keys {unknown} are not ReducedConfig fields "
                             f"(valid: {', '.join(n for n in names if n not in _REDUCED_FIXED)})")
        fixed = sorted(set(params) & set(_REDUCED_FIXED))
        if fixed:
            raise ValueError(f"reduced_params may not set {fixed}: they follow config (the "
                             "observation's size and frame)")
        from jamgym.calibrate import calibrated_config

        try:
            base = calibrated_config(cfg.dim, segment_config=cfg)
        except ValueError as why:  # another config: no calibration for it
            base = None
            warnings.warn(f"model='reduced': {why}; the reduced model uses its uncalibrated "
                          "placeholders (ReducedConfig.from_segment)", stacklevel=3)
        mass = params.pop("mass", "estimate" if cfg.dim == 2 else None)
        if base is not None:  # the env-path fit over the static calibration
            from .fidelity import env_params

            params = {**env_params(dim=cfg.dim), **params}
        try:
            if base is not None:
                if mass not in ("estimate", None):
                    params["mass"] = mass
                return base.with_(**params) if params else base
            return ReducedConfig.from_segment(cfg, mass=mass, **params)
        except (TypeError, ValueError) as err:
            raise type(err)(f"reduced_params: {err}") from None

    @property
    def reduced_calibrated(self) -> bool:
        """Whether a ``model="reduced"`` env runs the DEM-calibrated parameters (False: the
        placeholders of a config that has no calibration; also False for the DEM)."""
        return self.reduced_config is not None and is_calibrated(self.config)

    def _physics_steps(self) -> int:
        """Time steps the segment has taken (for the errors' ``step``)."""
        seg = self.segment
        return seg.world.steps if self.model == "dem" else seg._steps

    def _apply_actuation(self, load: Any) -> None:
        if self.actuation == "tendon":
            self.segment.set_tendon_tension(load)
        else:
            self.segment.set_tip_force(load * self._nrm + self._side_force)

    def _local(self, x: np.ndarray) -> np.ndarray:
        """World-frame points relative to the base -> (along axis, along normal) / L."""
        return matmul(x - self._base, self._frame) / self.config.length

    def _observe(self) -> np.ndarray:
        seg = self.segment
        cfg = self.config
        parts = [self._local(seg.core_positions()[1:]).ravel(),
                 (matmul(seg.core_velocities()[1:], self._frame)
                  * (self._velocity_time / cfg.length)).ravel(),
                 [self._vacuum], self._last_action,
                 self._local(self._target[1:]).ravel(),
                 [min(self._step_count / self.episode_length, 1.0)]]
        if self.observe_payload:
            scale = self.payload_range[1] if self.payload_range[1] > 0 else 1.0
            parts.append([seg._payload / scale if self._hung else 0.0])
        obs = np.concatenate([np.asarray(p, dtype=np.float64).ravel() for p in parts])
        if not np.isfinite(obs).all():
            raise SimulationError("non-finite observation", step=self._physics_steps(),
                                  particle=-1)
        return np.clip(obs.astype(np.float32), self._obs_low, self._obs_high)

    def _terms(self, a: Any) -> dict[str, float]:
        seg = self.segment
        L = self.config.length
        x = seg.core_positions()
        d = x[1:] - self._target[1:]
        e_shape = float(np.sqrt((d * d).sum(axis=1).mean())) / L
        e_pay = float(np.linalg.norm(seg.tip_position() - self._tip_at_hang)) / L \
            if self._hung else 0.0
        if not (math.isfinite(e_shape) and math.isfinite(e_pay)):
            raise SimulationError("non-finite reward term", step=self._physics_steps(),
                                  particle=-1)
        cost, r_act = self._actuation_terms(a)
        terms = {"shape_error": e_shape, "payload_deflection": e_pay,
                 "actuation_cost": cost, "vacuum_cost": self._vacuum}
        terms["reward_shape"] = -self.shape_weight * min(e_shape, ERROR_CAP)
        terms["reward_payload"] = -self.payload_weight * min(e_pay, ERROR_CAP)
        terms["reward_actuation"] = r_act
        terms["reward_vacuum"] = -self.vacuum_weight * self._vacuum
        terms["reward_unstable"] = 0.0
        return terms

    def _info(self) -> dict[str, Any]:
        return {"target_index": self._target_index, "payload_mass": self._payload_mass,
                "payload_step": self._payload_step, "payload_hung": self._hung,
                "lateral_load": self._lateral_load, "lateral_angle": self._lateral_angle,
                "vacuum": self._vacuum, "time": self._step_count * self._period,
                "tip_deflection": self.segment.tip_deflection(), "unstable": False}

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        opts = dict(options or {})
        valid = ("target_index", "payload_mass", "payload_fraction", "lateral_load",
                 "lateral_angle")
        unknown = set(opts) - set(valid)
        if unknown:
            raise ValueError(f"reset options {sorted(unknown)} are not supported (valid: "
                             + ", ".join(map(repr, valid)) + ")")
        rng = self.np_random
        j = int(rng.integers(len(self.target_actuations)))
        mass = float(rng.uniform(*self.payload_range))
        frac = float(rng.uniform(*self.payload_time_range))
        if "target_index" in opts:
            j = check_int("options['target_index']", opts["target_index"], 0,
                          len(self.target_actuations) - 1)
        if "payload_mass" in opts:
            mass = check_real("options['payload_mass']", opts["payload_mass"], 0.0, None)
        if "payload_fraction" in opts:
            frac = check_real("options['payload_fraction']", opts["payload_fraction"],
                              0.0, 1.0)
        load, angle = 0.0, 0.0
        if self.lateral_load_range[1] > 0.0:  # drawn only when enabled (v0 draws 3 values)
            load = float(rng.uniform(*self.lateral_load_range))
            angle = self._draw_lateral_angle(rng)
        if "lateral_load" in opts:
            load = check_real("options['lateral_load']", opts["lateral_load"], 0.0, None)
        if "lateral_angle" in opts:
            angle = check_real("options['lateral_angle']", opts["lateral_angle"])
        self._lateral_load, self._lateral_angle = load, angle
        self._side_force = np.zeros(self.config.dim)
        self._target_index = j
        self._target = self._target_shape(j)
        self._payload_mass = mass
        self._payload_step = int(math.ceil(frac * self.episode_length - 1e-9))

        seg = self.segment
        seg.set_state(self._start_state)
        seg.set_vacuum(0.0)
        seg.set_payload(0.0)
        self._apply_actuation(0.0)
        self._base = seg.core_positions()[0].copy()
        self._vacuum = 0.0
        self._last_action = np.zeros(self._n_action)
        self._step_count = 0
        self._hung = False
        self._tip_at_hang = seg.tip_position().copy()
        self._needs_reset = False
        self._last_obs = self._observe()
        info = self._info()
        self._last_info = {**info, "shape_error": self._terms(0.0)["shape_error"],
                           "payload_deflection": 0.0, "actuation_cost": 0.0,
                           "vacuum_cost": 0.0}
        return self._last_obs.copy(), info

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        u, a = self._begin_step(action)
        seg = self.segment
        try:
            for n, mean, v1 in self._vacuum_plan(u):
                seg.set_vacuum(mean)
                seg.step(n)
                self._vacuum = v1
        except SimulationError as err:
            return self._fail(err)
        return self._finish_step(a)

    # the three parts of a step, shared with the vector env (envs.vector)
    def _begin_step(self, action) -> tuple[float, Any]:
        """Check and clip the action, hang the payload when due, set the actuation.
        Returns (vacuum command u, actuation a: the fraction, or the 3D env's tendon
        fractions)."""
        if self._needs_reset:
            ended = "before reset()" if self._last_obs is None else \
                "after the episode ended (terminated or truncated)"
            raise RuntimeError(f"{type(self).__name__}.step called {ended}: call reset() "
                               "first")
        act = np.asarray(action, dtype=np.float64)
        if act.shape != (self._n_action,):
            raise ValueError(f"action must have shape ({self._n_action},), got shape "
                             f"{act.shape}")
        if not np.isfinite(act).all():
            raise ValueError(f"action={act.tolist()} has a non-finite component")
        act = np.clip(act, 0.0, 1.0)
        self._pending_action = act
        seg = self.segment
        if not self._hung and self._step_count >= self._payload_step:
            self._tip_at_hang = seg.tip_position().copy()
            seg.set_payload(self._payload_mass)
            self._hung = True
            if self._lateral_load > 0.0:
                self._side_force = self._lateral_load * self._lateral_direction(
                    self._lateral_angle)
                if self.actuation == "tendon":
                    seg.set_tip_force(self._side_force)
        load, a = self._actuation(act)
        self._apply_actuation(load)
        return float(act[0]), a

    def _vacuum_plan(self, u: float) -> list[tuple[int, float, float]]:
        """Sub-intervals of this control step: (segment steps, vacuum level held over it
        (the exact mean of the lag), vacuum level at its end)."""
        tau = self.vacuum_time_constant
        dt = self.segment.dt
        v0 = self._vacuum
        plan = []
        for n in self._chunk_steps:
            h = n * dt
            if tau == 0.0:
                mean, v1 = u, u
            else:
                decay = math.exp(-h / tau)
                mean = u + (v0 - u) * tau / h * (1.0 - decay)
                v1 = u + (v0 - u) * decay
            v1 = min(max(v1, 0.0), 1.0)
            plan.append((int(n), min(max(mean, 0.0), 1.0), v1))
            v0 = v1
        return plan

    def _finish_step(self, a: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """After the physics of a step: observation, reward terms, info."""
        try:
            self._step_count += 1
            self._last_action = self._pending_action
            terms = self._terms(a)
            obs = self._observe()
        except SimulationError as err:
            self._step_count -= 1
            return self._fail(err)
        self._last_obs = obs
        reward = float(sum(terms[name] for name in _WEIGHTED))
        info = self._info()
        info.update(terms)
        self._last_info = info
        truncated = self._step_count >= self.episode_length
        self._needs_reset = truncated
        return obs.copy(), reward, False, truncated, dict(info)

    def _fail(self, err: SimulationError) -> tuple[np.ndarray, float, bool, bool, dict]:
        """The segment state is lost: report the last finite observation and the last good
        raw terms, and a penalty larger than any remaining run of steps could cost."""
        self._needs_reset = True
        k = self._step_count
        self._step_count += 1
        penalty = -self._c_max * max(self.episode_length - k, 1)
        info = dict(self._last_info)
        info.update({name: 0.0 for name in _WEIGHTED})
        info.update(reward_unstable=penalty, unstable=True, error=str(err),
                    time=self._step_count * self._period, vacuum=self._vacuum,
                    payload_hung=self._hung)
        return self._last_obs.copy(), float(penalty), True, False, info

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn(f"{type(self).__name__}.render() without a render_mode: pass "
                            "render_mode='rgb_array' to the constructor")
            return None
        return self._render_frame()

    def _figure(self):
        """The env's Agg figure (4 x 4 in at 100 dpi, made once), cleared."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        if self._fig is None:
            self._fig = Figure(figsize=(4, 4), dpi=100)
            FigureCanvasAgg(self._fig)
        self._fig.clear()
        return self._fig

    def _bead_force_colours(self) -> np.ndarray:
        """log10 of each bead's total normal contact force (N, floored at 1e-4): the
        renderings' colour scale, -4 to 1."""
        seg = self.segment
        c = seg.world.contacts()
        f = np.zeros(seg.world.n)
        np.add.at(f, c.pairs[:, 0], c.normal_forces)
        np.add.at(f, c.pairs[:, 1], c.normal_forces)
        return np.log10(np.maximum(f[seg.parts.beads], 1e-4))

    @staticmethod
    def _frame_pixels(fig) -> np.ndarray:
        fig.canvas.draw()
        return np.ascontiguousarray(np.asarray(fig.canvas.buffer_rgba())[:, :, :3])

    def _render_frame(self) -> np.ndarray:
        seg = self.segment
        cfg = self.config
        fig = self._figure()
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        if self.model == "dem":
            self._draw_particles(ax)
        else:
            self._draw_sleeve_outline(ax)
        core = seg.core_positions()
        ax.plot(core[:, 0], core[:, 1], "-", color="tab:blue", lw=3)
        ax.plot(self._target[:, 0], self._target[:, 1], "--", color="tab:red", lw=1.5)
        if self.actuation == "tendon":
            anchor = seg.tendon_anchor
            ax.plot([core[-1, 0], anchor[0]], [core[-1, 1], anchor[1]], ":", color="k",
                    lw=0.8 + 2.0 * self._last_action[1])
        span = cfg.length + 2 * cfg.outer_radius
        mid = self._base + 0.5 * cfg.length * self._axis
        ax.set_xlim(mid[0] - 0.75 * span, mid[0] + 0.75 * span)
        ax.set_ylim(mid[1] - 0.75 * span, mid[1] + 0.75 * span)
        ax.set_aspect("equal")
        ax.set_axis_off()
        ax.text(0.02, 0.97, f"t = {self._step_count * self._period:.2f} s  "
                f"v = {self._vacuum:.2f}  a = {self._last_action[1]:.2f}"
                + (f"  payload {1e3 * self._payload_mass:.0f} g" if self._hung else "")
                + ("  (reduced)" if self.model == "reduced" else ""),
                transform=ax.transAxes, va="top", fontsize=8)
        return self._frame_pixels(fig)

    def _draw_sleeve_outline(self, ax) -> None:
        """The reduced segment's sleeve: the band of half-width ``config.outer_radius``
        around the centreline (normals from the centreline's tangents), filled grey,
        darker under vacuum (no beads: the model has none)."""
        from matplotlib.patches import Polygon

        x = self.segment.core_positions()
        t = np.gradient(x, axis=0)
        t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
        nrm = np.stack([-t[:, 1], t[:, 0]], axis=1) * self.config.outer_radius
        outline = np.concatenate([x + nrm, (x - nrm)[::-1]])
        grey = 0.55 + 0.35 * (1.0 - self._vacuum)  # darker under vacuum
        ax.add_patch(Polygon(outline, closed=True, facecolor=(grey, grey, grey),
                             edgecolor="0.25", lw=1.2))

    def _draw_particles(self, ax) -> None:
        """The DEM segment's beads (coloured by their contact force) and membrane."""
        from matplotlib.collections import PatchCollection
        from matplotlib.patches import Circle

        seg = self.segment
        x = seg.world.positions
        r = seg.world.radii
        beads = seg.parts.beads
        if len(beads):
            # beads coloured by the total normal contact force on them (log scale)
            fb = self._bead_force_colours()
            pc = PatchCollection([Circle(x[i], r[i]) for i in beads], cmap="viridis",
                                 edgecolor="none")
            pc.set_array(fb)
            pc.set_clim(-4.0, 1.0)
            ax.add_collection(pc)
        shell = np.concatenate([seg.parts.membrane, seg.parts.base_cap, seg.parts.tip_cap])
        if len(shell):
            grey = 0.7 * (1.0 - self._vacuum)  # darker under vacuum
            ax.add_collection(PatchCollection([Circle(x[i], r[i]) for i in shell],
                                              facecolor=(grey, grey, grey), edgecolor="none"))

    def close(self) -> None:
        self._fig = None

    # ------------------------------------------------------------------ pickling
    #: attributes rebuilt on unpickling instead of travelling (the render figure)
    _NOT_PICKLED = ("_fig",)

    def __getstate__(self) -> dict:
        """Every attribute (the segment, the episode, the generator, this env's own start
        state and targets) except :attr:`_NOT_PICKLED`: a copy continues bit for bit."""
        state = {k: v for k, v in self.__dict__.items() if k not in self._NOT_PICKLED}
        state["_pickle_version"] = _PICKLE_VERSION
        return state

    def __setstate__(self, state: dict) -> None:
        """Restore :meth:`__getstate__`'s attributes. The restored env keeps its start
        state and targets to itself: the process-wide caches are neither read nor
        written (a pickle from another machine feeds no other env)."""
        version = state.get("_pickle_version")
        if version != _PICKLE_VERSION:
            raise ValueError(f"cannot unpickle a {type(self).__name__} of pickle version "
                             f"{version!r} (this jamgym writes and reads version "
                             f"{_PICKLE_VERSION}): make the env anew")
        state = dict(state)
        del state["_pickle_version"]
        # attributes added since version 2 began (a pickle of a DEM env made before them)
        state.setdefault("model", "dem")
        state.setdefault("reduced_config", None)
        if "_segment_key" in state:
            state.setdefault("_start_key", state["_segment_key"])
        self.__dict__.update(state)
        for name in self._NOT_PICKLED:
            setattr(self, name, None)
