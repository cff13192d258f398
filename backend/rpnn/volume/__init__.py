"""Volumes: VDB float grids on disk -> dense densities, majorant grid and mip pyramid."""
