# A short mission for `companion demo`: a 20 m square at 15 m.
name: demo-square
altitude_m: 15.0
cruise_m_s: 4.0
planner: semantic-dwa
waypoints:
  - {north_m: 20.0, east_m: 0.0}
  - {north_m: 20.0, east_m: 20.0}
  - {north_m: 0.0, east_m: 20.0}
goal: {north_m: 0.0, east_m: 0.0}
goal_tolerance_m: 1.5
