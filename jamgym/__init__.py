"""jamgym: bonded-particle DEM of granular-jamming soft robotic segments.

The physics core: :class:`World` (a generic 2D/3D DEM engine), :class:`ContactModel`,
packing generation, and (later) the jamming segment and its Gymnasium environments.
"""

from .config import ContactModel
from .packing import Box, JammingResult, PackingResult, jamming_point, random_packing
from .reduced import ReducedConfig, ReducedSegment, ReducedSegment3D, step_reduced
from .segment import Segment, SegmentConfig
from .world import Contacts, SimulationError, World, step_worlds

__version__ = "0.1.0"

__all__ = ["World", "ContactModel", "Contacts", "SimulationError", "Segment", "SegmentConfig",
           "ReducedSegment", "ReducedSegment3D", "ReducedConfig", "step_reduced",
           "Box", "JammingResult", "PackingResult", "jamming_point", "random_packing",
           "step_worlds", "__version__"]

# Gymnasium registration (string entry points only: importing jamgym never imports the envs
# package, and jamgym works without gymnasium installed). No ``max_episode_steps``: the envs
# truncate themselves after their ``episode_length`` (a registered TimeLimit would cut an
# ``episode_length`` above it short without a word).
try:
    import gymnasium as _gymnasium
except ImportError:  # pragma: no cover - gymnasium is a dependency, but keep the core usable
    _gymnasium = None
if _gymnasium is not None and "JamSegment-v0" not in _gymnasium.registry:
    _gymnasium.register(
        id="JamSegment-v0",
        entry_point="envs.jam_segment:JamSegmentEnv",
        vector_entry_point="envs.vector:JamSegmentVectorEnv",
    )
if _gymnasium is not None and "JamSegment-v1" not in _gymnasium.registry:
    _gymnasium.register(
        id="JamSegment-v1",
        entry_point="envs.jam_segment:JamSegmentEnv",
        vector_entry_point="envs.vector:JamSegmentVectorEnv",
        kwargs={"lateral_load_range": (0.05, 0.15), "actuation_weight": 0.2,
                "conditioning_cycles": 1},  # = envs.jam_segment.V1_KWARGS
    )
if _gymnasium is not None and "JamSegment3D-v0" not in _gymnasium.registry:
    _gymnasium.register(
        id="JamSegment3D-v0",
        entry_point="envs.jam_segment3d:JamSegment3DEnv",
        vector_entry_point="envs.vector:JamSegment3DVectorEnv",
    )
del _gymnasium
