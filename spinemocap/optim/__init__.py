"""Numerical optimisers, independent of the tape: solver-agnostic LPs, Levenberg–Marquardt, particle BP."""
