"""VeniBot Twin: the desktop digital twin of the VeniBot venipuncture robot."""

__version__ = "0.1.0"
