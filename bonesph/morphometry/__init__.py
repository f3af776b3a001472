"""Morphometry of segmented trabecular bone volumes."""

from bonesph.morphometry.metrics import Morphometry, measure
from bonesph.morphometry.thickness import local_thickness

__all__ = ["Morphometry", "measure", "local_thickness"]
