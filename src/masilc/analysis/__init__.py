"""Convergence analysis of a learning law from identified data, before any learning trial."""
