"""The USD side: reading a stage into a ``Scene`` and checking it first.

Modules: ``hair_schema`` (the one table of HairShadingAPI parameters, from the schema),
``params`` (per-curve parameters, packed), ``topology`` (the BasisCurves validity table),
``scene`` (stage extraction), ``textures`` (dome textures), ``guards`` (memory and time
limits for reading untrusted files) and the ``validation`` package (``validate`` is its
compatibility name).
"""
