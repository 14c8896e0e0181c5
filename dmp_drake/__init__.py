"""dmp_drake: DMPs with a second, non-fading forcing term f2 that compensates gravity on a
passive compliant (series-elastic) 2-DOF arm, after Basa & Schneider, in Drake."""

from .config import DmpConfig
from .mixing import NodeGrid, PAPER_GRID, OutsideGridError
from .systems import CanonicalSystem, DmpSystem, Mixer

__version__ = "0.1.0"
__all__ = ["CanonicalSystem", "DmpSystem", "Mixer", "DmpConfig", "NodeGrid", "PAPER_GRID",
           "OutsideGridError", "__version__"]
