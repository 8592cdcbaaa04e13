"""Integrators behind one protocol (``base.Integrator``, run by ``RenderSession.render``):
the default one (``direct``: direct light through shadow paths, dual scattering) and the
path tracer (``path``); film checkpoints (``checkpoint``) and the random numbers and
distributions they sample with (``sampling``)."""
