# Across the checked-in Singapore world (sitl_mock/worlds/singapore, 400 m
# square of city blocks, roads and towers of 88-198 m; water to the east), from
# home at world (10, 10) m (`sitl-mock run --world sitl_mock/worlds/singapore
# --world-home 10,10`; the mock's own default is the world's centre) to the
# grass in the middle of the block at world (200, 200) m. Positions are metres
# north and east of home.
name: singapore-crossing
altitude_m: 30.0        # take-off and cruise, metres above home: below every tower
cruise_m_s: 3.0
planner: hierarchical
cost_profile: singapore # roofs cost 0.9 and cast a GPS shadow
cost_overrides:
  water: 1.0
  pool: 1.0
planner_weights:
  heading: 2.0          # the planner's defaults, written out
  discount_per_s: 0.2
goal: {north_m: 190.0, east_m: 190.0}
goal_tolerance_m: 3.0
# The fence keeps the flight south-west of the towers at world (250, 195) and
# (110, 263); its ceiling is far below their roofs.
geofence:
  polygon: [[-8, -8], [-8, 230], [230, 230], [230, -8]]
  max_altitude_m: 60.0
# The 88 m tower at world north 42-66, east 56-83 stands on the straight line:
# a no-fly zone 5 m around it.
no_fly:
  - [[27, 41], [27, 78], [61, 78], [61, 41]]
failsafe:
  low_battery_pct: 25.0 # a longer flight than the Baxall one: return earlier
  no_admissible_hold_s: 5.0
end_action: land
