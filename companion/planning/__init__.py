"""Planning: cost profiles, the world-frame cost map, A*, the semantic DWA, the planner step."""
