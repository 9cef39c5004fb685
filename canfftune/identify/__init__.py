"""Identification: pure numpy/scipy in SI units (S-curve program, filter, fit, gains). No I/O."""
