"""Evaluation with perception in the loop (``companion eval flights`` / ``eval all``).

:mod:`.lockstep` flies the application's own perception, mapping and planning
functions against the mock's dynamics, camera renderer and drift model in one
thread, step by step (no sockets, no clocks); :mod:`.metrics` scores a flight;
:mod:`.suite` runs sets of flights and writes the tables and figures.
"""
