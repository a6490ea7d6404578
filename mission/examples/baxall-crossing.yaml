name: baxall-crossing
altitude_m: 25.0
cruise_m_s: 3.0
planner: semantic-dwa
cost_profile: default
goal: {north_m: 150.0, east_m: 150.0}
goal_tolerance_m: 3.0
geofence:
  polygon: [[0, 0], [0, 200], [200, 200], [200, 0]]
  max_altitude_m: 60.0
