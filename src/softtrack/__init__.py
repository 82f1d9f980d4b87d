"""softtrack: G1 whole-body motion tracking on deformable terrain."""
__version__ = "0.1.0"
