"""Distributed learning laws: Δu_j = K_j ξ_j, each agent with its own data.

:mod:`masilc.laws.reciprocal` is the paper's law (eqs. 3.14, 4.16).
"""
