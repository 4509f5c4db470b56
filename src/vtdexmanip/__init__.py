"""vtdexmanip: visual-tactile dexterous manipulation on MuJoCo."""

__version__ = "0.1.0"
