"""Integrators: the default one (direct light through shadow paths) and the path tracer."""
