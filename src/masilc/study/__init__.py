"""Studies: a base scenario and a grid of overrides, each point an independent run.

:mod:`masilc.study.spec` reads and validates a study file and expands its
grid; :mod:`masilc.study.point` runs one point exactly as ``masilc run``
would; :mod:`masilc.study.sweep` runs the points on Dask distributed and
keeps the results table (Parquet with a CSV beside it) and the figure.
"""
