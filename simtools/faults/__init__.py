"""The fault matrix: scenarios run against the mock and the real ArduCopter SITL,
measured from the vehicle's side and the companion's exit codes and logs
(``companion faults run``, ``docs/faults.md``)."""
