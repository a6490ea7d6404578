"""The application: tasks under one TaskGroup, latest-wins slots, watchdogs,
the mission runner and the flight log (see ``app.py`` for the walk from a frame
to a setpoint)."""
