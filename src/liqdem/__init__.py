"""liqdem: cyclic soil degradation laws from grain-scale (DEM) simulation of sand."""

__version__ = "0.1.0"
