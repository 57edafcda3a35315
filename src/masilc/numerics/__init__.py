"""Generic numerics below every layer of masilc: nothing here knows agents, laws or trials.

:mod:`masilc.numerics.radius` gives certain intervals on the spectral radius of
nonnegative and sparse matrices (Perron bounds) and on the 2-norm, used by the
topology (rho, ρ(I − P)) and by the analysis of the lifted error map;
:mod:`masilc.numerics.boxqp` solves a strictly convex quadratic programme under
box constraints (the projected norm-optimal update of every agent).
"""
