"""Planning facts that several modules price with: one definition of each.

Where two defaults differ on purpose, each name says which it is:

* :data:`SEMANTIC_K` (20) is the planner's semantic weight k, a metre over
  ground of cost c costing 1 + k c: the global planner's search
  (``GlobalConfig.cost_weight``), the local planner's lookahead
  (``DwaConfig.lookahead_k``) and the exposure critic's price (k x cruise speed,
  :mod:`companion.planning.critics`). The lower bound's k (10,
  :data:`companion.planning.bound.BOUND_K`) is another number on purpose: the
  issue's definition of the bound, a scoring rule, not a planner setting.
* :data:`PLANNER_CRUISE_M_S` (4.0 m/s) is the local planner's top speed where no
  mission sets one (``DwaConfig.max_speed_m_s``): ``companion plan``, the planner
  sweep and the README's planner table were measured at it. A mission flies at
  its own ``cruise_m_s`` (:mod:`mission.model`, default 3.0 m/s where the
  document names none), which the runtime puts in place of this one.
"""

from __future__ import annotations

SEMANTIC_K = 20.0
"""The planner's semantic weight k (dimensionless): a metre costs 1 + k x cost."""

PLANNER_CRUISE_M_S = 4.0
"""The local planner's top speed, m/s, where no mission sets a cruise speed."""
