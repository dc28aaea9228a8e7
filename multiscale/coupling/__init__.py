"""Semi-concurrent FEM-DEM coupling (Andrade & Tu 2009, sections 3-4): DEM cells drive the per-point
friction and dilatancy of the continuum plasticity through the parameter-law hook."""
