"""The core both sides share: geometry and frames, the camera model, flat-earth
conversion, the class taxonomy, the site-map format and grid conventions, and
what counts as unreliable ground.

It imports numpy, OpenCV and PyYAML only, never the rest of ``companion``: the
simulator (``sitl_mock``) may import this package and nothing else of the
application (checked by import-linter, see ``pyproject.toml``).
"""
