"""Surface extraction (re-exported from :mod:`gpatlas.gp.surface`, where the strategies that
pick points of the predicted surface can reach it without depending on ``eval``)."""

from gpatlas.gp.surface import SurfaceParams, extract_surface, grid_values, zero_level_points

__all__ = ["SurfaceParams", "extract_surface", "grid_values", "zero_level_points"]
