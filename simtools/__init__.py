"""Tools that fly the companion's code against the simulator.

Everything here needs both sides, so it lives outside the runtime package
``companion`` (which never imports ``sitl_mock``): the end-to-end demo, offline
planner flights (``companion plan``), the keyframe gate's training flights
(``companion train gate`` / ``eval gate``). The ``companion`` command finds
these sub-commands through the ``companion.commands`` entry point.
"""
