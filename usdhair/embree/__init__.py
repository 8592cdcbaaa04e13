"""Embree: the ctypes binding, the numba ray loops and the shadow-path methods."""
