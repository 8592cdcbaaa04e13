"""Pipeline rendering: frame ranges, output-name tokens, render products, wedges, farms.

- ``frames``: frame-range specs (``1-24``, ``1:24x2``, ``1,5,10``, husk's start/count/increment)
  and the time rendered when none is given (the stage's ``startTimeCode``).
- ``tokens``: ``$F``, ``$F2``..``$F9`` and ``####`` in output names.
- ``products``: the RenderSettings prim chosen, its RenderProducts and their RenderVars.
- ``sequence``: the frames × products plan of one command and the loop that renders it
  through one ``RenderSession``.
- ``tiles``: image tiles rendered separately and merged (bit for bit the untiled image).
- ``wedge``: attribute/variant wedges through a session layer, and the contact sheet.
- ``farm``: the same jobs as ``dask.distributed`` tasks.
- ``command``: ``usdhair render`` and ``usdhair wedge`` on top of these.
"""
