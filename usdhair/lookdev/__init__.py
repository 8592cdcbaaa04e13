"""Live look-dev: ``usdhair lookdev`` (a local web app over a ``RenderSession``) and
``usdhair turntable``. See docs/lookdev.md."""
