"""The project's plant FMUs (LWR4plus, OrganMotion, AbdominalWall): their C sources (``sources/``, package
data) and the one build entry point (``build``: ``ensure_fmus``, ``build_fmus``) for FMI 2.0 and 3.0.
"""
