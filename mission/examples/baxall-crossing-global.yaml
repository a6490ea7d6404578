# baxall-crossing.yaml in the global frame: the same goal, fence and no-fly
# square as WGS-84 latitude/longitude ([lat, lon] degrees), for a vehicle whose
# home is at world (10, 10) m of sitl_mock/worlds/baxall (origin 51.5705 N,
# 0.141 W at the world's south-west corner; what `companion demo` flies from).
# The companion places it about the vehicle's EKF origin before it builds its
# map (GLOBAL_POSITION_INT minus LOCAL_POSITION_NED at the same time).
name: baxall-crossing-global
id: baxall-crossing-global
frame: global
altitude_m: 25.0        # take-off and cruise, metres above home
cruise_m_s: 3.0
planner: hierarchical
cost_profile: baxall
goal: [51.5718026, -0.1389043]
goal_tolerance_m: 3.0
geofence:
  polygon:
    - [51.5705180, -0.1409711]
    - [51.5705180, -0.1387598]
    - [51.5718924, -0.1387598]
    - [51.5718924, -0.1409711]
  max_altitude_m: 60.0
no_fly:
  - - {lat_deg: 51.5711468, lon_deg: -0.1399594}
    - {lat_deg: 51.5711468, lon_deg: -0.1397571}
    - {lat_deg: 51.5712726, lon_deg: -0.1397571}
    - {lat_deg: 51.5712726, lon_deg: -0.1399594}
end_action: land
