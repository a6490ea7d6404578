# Across the checked-in Baxall world (sitl_mock/worlds/baxall, 160 m square),
# from home at world (10, 10) m to the far corner. Positions are metres north
# and east of home; the fence keeps the vehicle over the mapped site.
name: baxall-crossing
altitude_m: 25.0
cruise_m_s: 3.0
planner: hierarchical
cost_profile: baxall
goal: {north_m: 135.0, east_m: 135.0}
goal_tolerance_m: 3.0
geofence:
  polygon: [[-8, -8], [-8, 145], [145, 145], [145, -8]]
  max_altitude_m: 60.0
# A no-fly square across the straight line, to show it is planned around.
no_fly:
  - [[62, 62], [62, 76], [76, 76], [76, 62]]
end_action: land
