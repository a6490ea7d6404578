"""The map, between perception and planning: perception's classes in, the planners' map out.

Modules, in the order data passes them:

* :mod:`~companion.mapping.costs` – class -> cost tables (cost profiles);
* :mod:`~companion.mapping.config` – how the map is made (:class:`CostMapConfig`);
* :mod:`~companion.mapping.static` – obstacles known before flight (geofence,
  no-fly zones, tall structures);
* :mod:`~companion.mapping.fusion` – segmented keyframes projected and fused into
  decaying per-cell evidence (:class:`CostMap`), the rolling window;
* :mod:`~companion.mapping.pipeline` – one frame's step: gate, segment, fuse;
* :mod:`~companion.mapping.keyframe_label` – the gate's training label, defined on
  the map;
* :mod:`~companion.mapping.inflation` – evidence or a labelled site map to a
  :class:`PlanningMap`: prior, obstacle inflation, distance fields, GPS shadow;
* :mod:`~companion.mapping.planning_map` – the immutable map the planners read,
  and its read accessors (the only module of this package the planners import).
"""
