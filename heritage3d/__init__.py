"""heritage3d: photographs of a statue -> a semantically indexed 3D model."""
import logging

__version__ = "0.1.0"

logger = logging.getLogger("heritage3d")
