"""Rendering a frame: options and results, the session, camera, lights, film, output files.

(Named ``rendering`` rather than ``render`` so that it cannot shadow ``usdhair.render()``.)
"""
