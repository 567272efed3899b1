"""``JamSegment3D-v0``: the shape-holding task of ``JamSegment-v0`` with the 3D segment.

See :class:`JamSegment3DEnv` for the specification; everything it does not restate is as in
:class:`envs.jam_segment.JamSegmentEnv`, whose code it reuses.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from jamgym import SegmentConfig
from jamgym._checks import check_real
from jamgym.detmath import cos

from .jam_segment import DEFAULT_EPISODE_LENGTH, JamSegmentEnv

__all__ = ["JamSegment3DEnv", "DEFAULT_TARGET_DIRECTIONS", "DEFAULT_MAX_TENSION_3D"]

#: directions (rad, from n1 toward n2) of the default targets: three bending planes 120
#: degrees apart, none of them a tendon's plane (30, 150 and 270 degrees)
DEFAULT_TARGET_DIRECTIONS = (math.pi / 6, 5 * math.pi / 6, 3 * math.pi / 2)

#: default ``max_actuation`` of the 3D env: tendon tension (N) at a tendon fraction of 1
DEFAULT_MAX_TENSION_3D = 4.0

# 2D defaults, in seconds of the unscaled segment's dynamics: the 3D defaults are these
# times ``time_scale = sqrt(config.mass_scaling)``
_CONTROL_PERIOD = 0.02
_VACUUM_TIME_CONSTANT = 0.15
_SETTLE_TIME = 0.4


class JamSegment3DEnv(JamSegmentEnv):
    """Shape holding with the 3D granular-jamming segment, in any bending plane.

    ## Description

    The 3D segment (:class:`jamgym.Segment` with ``SegmentConfig(dim=3)``: a discrete
    elastic rod core in a sleeve of packed glass spheres inside a triangulated latex tube)
    hangs from its clamped base. ``K`` tendons (default four, at 0, 90, 180 and 270 degrees
    around the axis from ``n1`` toward ``n2``) run from anchors beside the base to the tip,
    each pulling the tip toward its own side; vacuum jams the sleeve. The task is
    ``JamSegment-v0``'s: bend to a cached target shape, hold it, keep holding it when a
    payload is hung, cheaply. The targets lie in different bending planes.

    ## Time scale

    The default 3D segment scales every particle's inertia by ``mass_scaling = 25`` (not
    its weight) to afford a 5x larger time step; every motion then runs
    ``time_scale = sqrt(mass_scaling)`` = 5 times slower than the unscaled segment's
    (statics unchanged). Measured on the default segment: the vented segment's swing after
    a 1 N tendon step peaks after 1.3 s (a period of about 2.5 s, ~2.5 rad/s; the planar
    segment's is ~8-9 rad/s). The timings of this env are therefore the 2D env's,
    multiplied by ``time_scale``: control period 0.02 s x 5 = 0.1 s, vacuum lag
    0.15 s x 5 = 0.75 s, so that an episode of 100 steps covers the same dynamics as a
    ``JamSegment-v0`` episode;
    the settling damping is ``SETTLE_DAMPING / time_scale`` (4 /s: near critical for that
    mode, as the 2D env's 20 /s is for its own), and velocities are observed as the
    distance covered in ``0.1 s x time_scale``. :attr:`time_scale` tells controllers how
    to read time (:func:`agents.controllers.control_spec`).

    ## Action Space

    ``Box(0, 1, (1 + K,), float32)`` (values outside are clipped; default ``K = 4``):

    | Num     | Action                      | Min | Max | Unit                          |
    |---------|-----------------------------|-----|-----|-------------------------------|
    | 0       | vacuum command ``u``        | 0   | 1   | fraction of ``config.p_max``  |
    | 1 .. K  | tendon ``k`` tension ``a_k``| 0   | 1   | fraction of ``max_actuation`` |

    The vacuum follows the command with the 2D env's first-order lag; tendon ``k`` pulls
    the tip toward its anchor at ``config.tendon_angles[k - 1]`` with ``a_k max_actuation``
    newtons, held over the control step.

    ## Observation Space

    As ``JamSegment-v0``'s, with (s, n1, n2) triples (rest frame :attr:`jamgym.Segment.frame`:
    axis, n1, n2) per free core node:

    | Name           | Size   | Bounds    | Meaning                                       |
    |----------------|--------|-----------|-----------------------------------------------|
    | ``positions``  | 3 n    | [-2, 2]   | core centreline, (x_i - x_base) / L           |
    | ``velocities`` | 3 n    | [-10, 10] | core velocities times ``0.1 s x time_scale``/L|
    | ``vacuum``     | 1      | [0, 1]    | actual vacuum level ``v``                     |
    | ``last_action``| 1 + K  | [0, 1]    | the previous action (zeros after reset)       |
    | ``target``     | 3 n    | [-2, 2]   | target centreline / L (same frame)            |
    | ``time``       | 1      | [0, 1]    | control step / ``episode_length``             |
    | ``payload``    | 1      | [0, 1]    | only with ``observe_payload=True``            |

    With the default segment (21 core nodes, 4 tendons) the observation has 187 entries.

    ## Rewards

    ``JamSegment-v0``'s, ``r = -(w_shape e_shape + w_payload e_payload + w_act a^2 + w_vac v)``
    with ``e_shape`` the RMS 3D distance between the core centreline and the target over
    all free nodes (units of ``L``, capped at 2) and ``a^2 = sum_k a_k^2`` (for a pull by
    adjacent tendons 90 degrees apart, the squared fraction of their resultant); the same
    ``info`` terms and the same unstable penalty.

    ## Starting State and targets

    The settled, vented, unloaded segment (``settle_time`` of damped settling), restored
    bit for bit at every reset. Target ``j`` is the settled vented centreline (damped, no
    payload) under the tendon tensions ``T_k = f_j max_actuation max(0, cos(angle_k -
    phi_j))`` with ``f_j = target_actuations[j]`` and ``phi_j = target_directions[j]``
    (:meth:`jamgym.Segment.set_tendon_tension`'s sharing for a bend toward ``phi_j``: a
    resultant pull of ``f_j max_actuation`` toward ``phi_j`` for the default tendons),
    settled until the core moves less than 5e-4 L per 0.25 s (at least 1.5 s, at most
    7.5 s). Each is simulated once per process (25-30 s of CPU for the default segment)
    and cached for every env of the same segment. Default targets: fractions 0.4, 0.6 and
    0.8 of 4 N toward 30, 150 and 270 degrees (three bending planes, three magnitudes):
    tip 0.136 L off the axis toward 31 degrees, 0.326 L toward 153 degrees and 0.421 L
    toward 269 degrees (measured at 17a8daf; a pull shared by two tendons also compresses
    the core more, so it bends further than one tendon's pull of the same resultant). At
    84a44b7, whose fused multiply-adds settle the packing differently, the controllers'
    calibration reads tip offsets of 0.142, 0.340 and 0.490 L (0.150, 0.349 and 0.435
    before).

    ## Episode End, Arguments

    As ``JamSegment-v0``; the arguments are its arguments without ``actuation`` (always
    tendons) and with:

    | Argument               | Default           | Meaning                                    |
    |------------------------|-------------------|--------------------------------------------|
    | ``config``             | SegmentConfig(dim=3) | the 3D segment                          |
    | ``control_period``     | 0.02 x time_scale | s per control step (0.1 s by default)      |
    | ``max_actuation``      | 4.0               | N of one tendon at ``a_k = 1``             |
    | ``vacuum_time_constant``| 0.15 x time_scale| s (0.75 s by default)                      |
    | ``target_actuations``  | (0.4, 0.6, 0.8)   | resultant tendon fraction of each target   |
    | ``target_directions``  | (pi/6, 5pi/6, 3pi/2) | bending direction of each target, rad  |
    |                        |                   | from n1 toward n2                          |
    | ``settle_time``        | 0.4 x time_scale  | s of damped settling (2 s by default)      |
    | ``model``              | "dem"             | ``"dem"`` or ``"reduced"``: the 3D         |
    |                        |                   | reduced-order segment (ReducedSegment3D)   |

    Defaults measured on the default 3D segment (vented, settled; one tendon at 0 degrees,
    damped settling): 2 N bends the tip 0.17 L off the axis, 3 N 0.35 L, 4 N 0.58 L
    (the tip 0.46 L below the base: bent, still hanging); 5 N folds it up toward its base
    (the tip 0.18 L below the base level, its offset back down to 0.48 L; 6 N: 0.06 L
    below, 0.36 L off). ``max_actuation`` = 4 N stays below the folding tension, as the 2D
    env's 1.5 N stays below its 1.6 N, for a pull in a tendon's plane; two adjacent
    tendons at full pull with a resultant of 5.7 N (between their planes) and can fold it
    (the action space does not forbid that; the reward's shape term does).
    ``settle_time`` = 2 s: with the settling damping the vented segment's tip has stopped
    slumping after 1.0 s (its axial position within 2e-4 L of the final one) and the core
    moves less than 1e-4 L per 0.1 s after 1.5 s.

    Cost (measured, one thread, CPU time): 1.7 control steps per second at half vacuum
    (0.17 simulated s per CPU s; vented 0.27, 2.6 steps/s), against 8.6 steps/s of
    ``JamSegment-v0`` measured alongside: about the same cost per simulated second, five
    times longer steps.
    """

    _DIM = 3

    def __init__(
        self,
        config: SegmentConfig | None = None,
        *,
        control_period: float | None = None,
        episode_length: int = DEFAULT_EPISODE_LENGTH,
        payload_range: tuple[float, float] = (0.01, 0.05),
        payload_time_range: tuple[float, float] = (0.4, 0.6),
        shape_weight: float = 1.0,
        payload_weight: float = 1.0,
        actuation_weight: float = 0.05,
        vacuum_weight: float = 0.01,
        max_actuation: float | None = None,
        vacuum_time_constant: float | None = None,
        target_actuations: tuple[float, ...] = (0.4, 0.6, 0.8),
        target_directions: tuple[float, ...] = DEFAULT_TARGET_DIRECTIONS,
        settle_time: float | None = None,
        segment_seed: int = 0,
        observe_payload: bool = False,
        lateral_load_range: tuple[float, float] = (0.0, 0.0),
        conditioning_cycles: int = 0,
        model: str = "dem",
        reduced_params: Mapping[str, Any] | None = None,
        render_mode: str | None = None,
    ) -> None:
        kwargs = dict(
            config=config, control_period=control_period, episode_length=episode_length,
            payload_range=payload_range, payload_time_range=payload_time_range,
            shape_weight=shape_weight, payload_weight=payload_weight,
            actuation_weight=actuation_weight, vacuum_weight=vacuum_weight,
            max_actuation=max_actuation, vacuum_time_constant=vacuum_time_constant,
            target_actuations=target_actuations, target_directions=target_directions,
            settle_time=settle_time, segment_seed=segment_seed,
            observe_payload=observe_payload, lateral_load_range=lateral_load_range,
            conditioning_cycles=conditioning_cycles, model=model,
            reduced_params=reduced_params, render_mode=render_mode)
        cfg = SegmentConfig(dim=3) if config is None else config
        if isinstance(cfg, SegmentConfig) and cfg.dim == 3:
            ts = math.sqrt(cfg.mass_scaling)
        else:
            ts = 1.0  # the base class refuses it with a clear message
        if isinstance(target_directions, (str, bytes)) or not hasattr(target_directions,
                                                                       "__len__"):
            raise TypeError("target_directions must be a sequence of angles (rad), got "
                            f"{target_directions!r}")
        self.target_directions = tuple(
            check_real(f"target_directions[{i}]", phi) for i, phi in
            enumerate(target_directions))
        if hasattr(target_actuations, "__len__") and \
                len(self.target_directions) != len(target_actuations):
            raise ValueError(f"target_directions={tuple(target_directions)!r} must hold one "
                             f"angle per target ({len(target_actuations)} "
                             "target_actuations)")
        super().__init__(
            config=cfg,
            control_period=_CONTROL_PERIOD * ts if control_period is None else control_period,
            episode_length=episode_length, payload_range=payload_range,
            payload_time_range=payload_time_range, shape_weight=shape_weight,
            payload_weight=payload_weight, actuation_weight=actuation_weight,
            vacuum_weight=vacuum_weight, actuation="tendon",
            max_actuation=DEFAULT_MAX_TENSION_3D if max_actuation is None else max_actuation,
            vacuum_time_constant=(_VACUUM_TIME_CONSTANT * ts if vacuum_time_constant is None
                                  else vacuum_time_constant),
            target_actuations=target_actuations,
            settle_time=_SETTLE_TIME * ts if settle_time is None else settle_time,
            segment_seed=segment_seed, observe_payload=observe_payload,
            lateral_load_range=lateral_load_range, conditioning_cycles=conditioning_cycles,
            model=model, reduced_params=reduced_params, render_mode=render_mode)
        self._kwargs = kwargs  # this class's own arguments

    # ------------------------------------------------------------------ hooks
    @property
    def time_scale(self) -> float:
        """``sqrt(config.mass_scaling)``: simulated seconds per second of the unscaled
        segment's dynamics (5 for the default segment; see the class docstring)."""
        return math.sqrt(self.config.mass_scaling)

    @property
    def n_tendons(self) -> int:
        """Number of tendons ``K`` (the action has ``1 + K`` entries)."""
        return len(self.config.tendon_angles)

    @classmethod
    def _n_action_for(cls, cfg: SegmentConfig) -> int:
        return 1 + len(cfg.tendon_angles)

    def _make_frame(self) -> np.ndarray:
        return self.segment.frame.T  # columns: axis, n1, n2

    def _draw_lateral_angle(self, rng: np.random.Generator) -> float:
        """Direction of the lateral load: uniform in [0, 2 pi) from n1 toward n2."""
        return float(rng.uniform(0.0, 2.0 * math.pi))

    def _lateral_direction(self, angle: float) -> np.ndarray:
        return math.cos(angle) * self._frame[:, 1] + math.sin(angle) * self._frame[:, 2]

    def target_tensions(self, j: int) -> np.ndarray:
        """Tendon tensions (N) that make target ``j`` (see the class docstring)."""
        ang = np.asarray(self.config.tendon_angles)
        share = np.maximum(0.0, cos(ang - self.target_directions[j]))
        share = np.where(share > 1e-12, share, 0.0)
        return self.target_actuations[j] * self.max_actuation * share

    def _target_key(self, j: int) -> tuple:
        return (self._segment_key, "tendons", self.max_actuation, self.target_actuations[j],
                self.target_directions[j])

    def _target_load(self, j: int) -> np.ndarray:
        return self.target_tensions(j)

    def _actuation(self, act: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        frac = np.array(act[1:], dtype=np.float64)
        return frac * self.max_actuation, frac

    def _actuation_terms(self, a: Any) -> tuple[float, float]:
        a = np.asarray(a, dtype=np.float64)
        cost = float((a * a).sum())
        return cost, -self.actuation_weight * cost

    def _apply_actuation(self, load: Any) -> None:
        t = np.broadcast_to(np.asarray(load, dtype=np.float64), (self.n_tendons,))
        self.segment.set_tendon_tensions(t)

    # ------------------------------------------------------------------ rendering
    def _render_frame(self) -> np.ndarray:
        """A fixed-camera 3D view: beads coloured by their total normal contact force (log
        scale), membrane nodes (grey, darker under vacuum), the core (blue), the target
        (red dashed) and the tendons (dotted, thicker with their tension)."""
        from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the projection)

        seg = self.segment
        cfg = self.config
        fig = self._figure()
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0), projection="3d")
        ax.computed_zorder = False  # drawn in order: sleeve, then core, target, tendons
        half = 0.55 * cfg.length + cfg.outer_radius  # the cube shown: any bend fits
        mid = self._base + 0.5 * cfg.length * self._axis
        # marker areas (points^2) from the radii: the cube of side 2 half is drawn about
        # 0.7 of the figure wide (the sleeve's markers shrunk to keep the core visible)
        pt_per_m = 0.7 * fig.get_figwidth() * 72.0 / (2.0 * half)
        core = seg.core_positions()
        if self.model == "dem":
            x = seg.world.positions
            r = seg.world.radii
            beads = seg.parts.beads
            if len(beads):
                ax.scatter(x[beads, 0], x[beads, 1], x[beads, 2],
                           s=(1.2 * r[beads] * pt_per_m) ** 2, c=self._bead_force_colours(),
                           cmap="viridis", vmin=-4.0, vmax=1.0, depthshade=True,
                           linewidths=0, alpha=0.35)
            shell = np.concatenate([seg.parts.membrane, seg.parts.base_cap,
                                    seg.parts.tip_cap])
            if len(shell):
                grey = 0.7 * (1.0 - self._vacuum)  # darker under vacuum
                ax.scatter(x[shell, 0], x[shell, 1], x[shell, 2],
                           s=(0.8 * r[shell] * pt_per_m) ** 2, color=(grey, grey, grey),
                           alpha=0.15, depthshade=False, linewidths=0)
        else:  # the reduced model has no beads: its sleeve as a tube of the outer radius
            grey = 0.55 + 0.35 * (1.0 - self._vacuum)
            ax.plot(core[:, 0], core[:, 1], core[:, 2], "-", color=(grey, grey, grey),
                    lw=2.0 * cfg.outer_radius * pt_per_m, alpha=0.5, solid_capstyle="round")
        ax.plot(core[:, 0], core[:, 1], core[:, 2], "-", color="tab:blue", lw=3)
        tgt = self._target
        ax.plot(tgt[:, 0], tgt[:, 1], tgt[:, 2], "--", color="tab:red", lw=1.5)
        for k, anchor in enumerate(seg.tendon_anchors):
            ax.plot([core[-1, 0], anchor[0]], [core[-1, 1], anchor[1]],
                    [core[-1, 2], anchor[2]], ":", color="k",
                    lw=0.5 + 2.0 * float(self._last_action[1 + k]))
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_zlim(mid[2] - half, mid[2] + half)
        ax.set_box_aspect((1.0, 1.0, 1.0), zoom=1.25)
        ax.view_init(elev=20.0, azim=-60.0)
        ax.set_axis_off()
        tendons = " ".join(f"{v:.2f}" for v in self._last_action[1:])
        fig.text(0.02, 0.97, f"t = {self._step_count * self._period:.2f} s  "
                 f"v = {self._vacuum:.2f}  a = [{tendons}]"
                 + (f"  payload {1e3 * self._payload_mass:.0f} g" if self._hung else "")
                 + ("  (reduced)" if self.model == "reduced" else ""),
                 va="top", fontsize=7)
        return self._frame_pixels(fig)
