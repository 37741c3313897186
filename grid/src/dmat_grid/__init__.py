"""dmat-grid: a game's whole grid of training and evaluation runs, from one
spec, on one machine or a Ray cluster (see docs/grid.md)."""

from .spec import Spec, SpecError, Stage, load

__all__ = ["Spec", "SpecError", "Stage", "load"]
__version__ = "0.1.0"
