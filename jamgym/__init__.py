"""jamgym: bonded-particle DEM of granular-jamming soft robotic segments.

The physics core: :class:`World` (a generic 2D/3D DEM engine), :class:`ContactModel`,
packing generation, and (later) the jamming segment and its Gymnasium environments.
"""

from .config import ContactModel
from .packing import Box, JammingResult, PackingResult, jamming_point, random_packing
from .segment import Segment, SegmentConfig
from .world import Contacts, SimulationError, World

__version__ = "0.1.0"

__all__ = ["World", "ContactModel", "Contacts", "SimulationError", "Segment", "SegmentConfig",
           "Box", "JammingResult", "PackingResult", "jamming_point", "random_packing",
           "__version__"]
