"""One flight in lockstep: the application's perception, mapping and planning against the
mock's dynamics, camera renderer and drift model, in one thread, faster than real time.

Per physics tick (``physics_hz``): the mock's kinematics
(:func:`sitl_mock.dynamics.step`) move the truth and the mock's drift model
(:class:`sitl_mock.drift.VisualDrift`, the one ``sitl-mock run --world`` uses) moves
the estimate. Every camera period the mock's renderer draws the view from the
TRUE pose (with its effects and JPEG round trip), and the application's own
perception step (:func:`companion.runtime.steps.perception_step`: gate,
segmentation, fusion, the planning map) places it on the map with the ESTIMATED
pose. Every planner period the app's own step
(:func:`companion.runtime.steps.fly_cycle`: the estimate as the planner's state,
:func:`companion.planning.planner.step` configured by the app's
``planner_config`` for a mission built here, the inadmissible -> zero rule and
the altitude hold on the estimated altitude) acts on the estimated pose; its
command moves the vehicle as the app's setpoint would (body velocity along the
true heading).

The idealisations, on purpose: perception and planning take no simulated time
(a keyframe's map is in the next planner cycle), no frame is dropped, and the
planner's compute-budget controller is off (its sample count is fixed, as in
:func:`simtools.simulate.fly`), so that a flight repeats exactly for its seed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from companion.core.camera_model import CameraModel, Pose, ground_intersections
from companion.core.sitemap import World
from companion.mapping.config import CostMapConfig
from companion.mapping.costs import CostProfile, get_profile
from companion.mapping.fusion import empty_costmap
from companion.mapping.inflation import planning_map_from_cost, to_planning_map
from companion.mapping.pipeline import PerceptionConfig, PerceptionState
from companion.mapping.planning_map import PlanningMap
from companion.mapping.site_map import SiteMap
from companion.mapping.site_prior import PRIOR_WEIGHT
from companion.mapping.static import height_obstacles
from companion.perception.gate import GateWeights
from companion.planning.bound import BOUND_K, LowerBound, lower_bound
from companion.planning.defaults import PLANNER_CRUISE_M_S
from companion.planning.planner import PlannerConfig, PlannerState
from companion.runtime.config import AppConfig
from companion.runtime.log_payloads import planner_payload
from companion.runtime.mission_setup import (
    mission_grid,
    mission_static_obstacles,
    planner_config,
)
from companion.runtime.steps import fly_cycle, perception_step
from mission.model import Mission, validate_mission
from simtools.evaluation.choices import GATES, PRIORS, SEGMENTATIONS
from simtools.evaluation.flight_maps import final_map, start_map
from simtools.evaluation.metrics import TrackScore, corridor_mask, map_error, score_track
from simtools.simulate import estimated_pose, motion_command
from sitl_mock.drift import Placement, VisualDrift
from sitl_mock.dynamics import KinematicLimits, MotionCommand, VehicleState
from sitl_mock.dynamics import step as dynamics_step
from sitl_mock.estimation import EstimationErrorModel
from sitl_mock.render import CameraEffects, render

Array = npt.NDArray[np.float64]
Segment = Callable[[npt.NDArray[np.uint8]], npt.NDArray[np.uint8]]

EVAL_ALTITUDE_M = 25.0
"""The evaluation's altitude, metres: above a mission's default
(``mission.model.MISSION_ALTITUDE_M``, 20 m) on purpose, as the evaluation's recorded
tables were flown; changing it moves every one of them."""
MAP_ERROR_RADIUS_M = 15.0
"""The map is scored over cells within this many metres of the true track (the ground
the camera saw from 25 m: its footprint is about 35 x 26 m)."""
REACHED_TRUE_MARGIN_M = 0.0
"""Metres added to the goal tolerance when judging ``reached_true``: none (the flight's
last point is where the planner declared the goal, so without drift it lies within the
tolerance itself)."""


@dataclass(frozen=True)
class GatePolicy:
    """Which frames are segmented. ``kind``: ``learned`` (the app's gate, its weights),
    ``always`` (every frame), ``every-k`` (every ``every_k``-th frame), ``overlap``
    (when more than ``moved_share`` of the camera footprint lies outside the last
    keyframe's footprint, both placed with the estimated pose)."""

    kind: str = "learned"
    every_k: int = 25
    moved_share: float = 0.5

    def __post_init__(self) -> None:
        if self.kind not in GATES:
            raise ValueError(f"GatePolicy.kind: {self.kind!r}, must be one of {', '.join(GATES)}")
        if self.every_k < 1:
            raise ValueError(f"GatePolicy.every_k: must be >= 1, got {self.every_k}")
        if not 0.0 < self.moved_share <= 1.0:
            raise ValueError(f"GatePolicy.moved_share: must be in (0, 1], got {self.moved_share}")

    @property
    def label(self) -> str:
        if self.kind == "every-k":
            return f"every-{self.every_k}"
        if self.kind == "overlap":
            return f"overlap-{self.moved_share:g}"
        return self.kind


@dataclass(frozen=True)
class FlightSetup:
    """One flight. Positions are world metres (north, east from the world's SW corner);
    home (the companion's NED origin) is the start. ``prior``: ``none`` (unseen ground at
    the cost map's prior) or ``site`` (the world's labels as the prior, as ``--world``
    does in the app), worth ``prior_weight`` observations (the app's: 1), or ``saved`` (a
    saved map's evidence, as ``--site-map`` does: :func:`fly`'s ``prior_map``).
    ``saved_weight``: the most observations the saved map is worth per cell (the app's
    ``PRIOR_WEIGHT``). ``heights``: the site map's building heights are known (structures within the
    margin of the altitude are obstacles, as in the app with a site map that has
    heights); False: none known. ``profile``: the
    cost profile's name (None: the world's preset's when it has one, else ``default``).
    ``discount_per_s`` None keeps the planner's. ``objective``: the local planner's
    (``progress`` or ``paper``). ``start_altitude_m``: where the flight starts, metres
    above home (None: at ``altitude_m``, the altitude it holds). ``record_planner``: keep
    every cycle's ``/planner`` record, as the app logs it
    (:func:`companion.runtime.log_payloads.planner_payload`), in the result."""

    start_ne_m: tuple[float, float]
    goal_ne_m: tuple[float, float]
    planner: str = "hierarchical"
    seed: int = 0
    segmentation: str = "learned"
    gate: GatePolicy = field(default_factory=GatePolicy)
    prior: str = "none"
    prior_weight: float = 1.0
    profile: str | None = None
    objective: str = "progress"
    discount_per_s: float | None = None
    altitude_m: float = EVAL_ALTITUDE_M
    cruise_m_s: float = PLANNER_CRUISE_M_S
    goal_tolerance_m: float = 3.0
    camera_hz: float = 10.0
    planner_hz: float = 10.0
    physics_hz: float = 50.0
    max_time_s: float = 300.0
    start_altitude_m: float | None = None
    heights: bool = True
    saved_weight: float = PRIOR_WEIGHT
    record_planner: bool = False

    def __post_init__(self) -> None:
        if self.segmentation not in SEGMENTATIONS:
            raise ValueError(f"FlightSetup.segmentation: {self.segmentation!r}, learned|oracle")
        if self.prior not in PRIORS:
            raise ValueError(f"FlightSetup.prior: {self.prior!r}, {'|'.join(PRIORS)}")
        for name in ("camera_hz", "planner_hz", "physics_hz", "max_time_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"FlightSetup.{name}: must be > 0")
        if self.physics_hz % self.camera_hz or self.physics_hz % self.planner_hz:
            raise ValueError(
                "FlightSetup.physics_hz: must be a multiple of camera_hz and planner_hz"
            )


@dataclass(frozen=True)
class Models:
    """What the companion loads once: the segmentation callable and the gate's weights."""

    segment: Segment
    gate: GateWeights
    camera: CameraModel


@dataclass(frozen=True)
class FlightResult:
    """A flown trajectory and its scores.

    ``times_s`` (N,), ``true_ne_m``/``est_ne_m`` (N, 2) world metres, recorded every
    planner period; ``reached``: the planner declared the goal reached (on its
    estimate, as the app does); ``goal_error_m``: true distance to the goal at the
    end, metres (see :attr:`reached_true`). ``frames``/``keyframes``: camera frames
    and those segmented;
    ``segment_ms``: per segmented frame (wall time); ``cycle_ms``: the planner's
    local cycle per planner period (wall time); ``map_error``: mean absolute cost
    error of the final map against the truth within ``MAP_ERROR_RADIUS_M`` of the
    track; ``wall_s``: the flight's wall time. ``true_altitude_m`` (N,): the true
    altitude above home, metres, every planner period. ``final_map``: what the camera
    added to the map (the prior taken out), as a saved map would hold it. ``planner_log``:
    the ``/planner`` records when the setup asked for them (``record_planner``), else empty.
    """

    setup: FlightSetup
    score: TrackScore
    times_s: Array
    true_ne_m: Array
    est_ne_m: Array
    unreliable: npt.NDArray[np.bool_]
    reached: bool
    goal_error_m: float
    frames: int
    keyframes: int
    segment_ms: tuple[float, ...]
    cycle_ms: tuple[float, ...]
    map_error: float
    recoveries: int
    wall_s: float
    true_altitude_m: Array = field(default_factory=lambda: np.zeros(0))
    final_map: SiteMap | None = None
    planner_log: tuple[dict[str, Any], ...] = ()

    @property
    def keyframe_share(self) -> float:
        return self.keyframes / self.frames if self.frames else 0.0

    @property
    def reached_true(self) -> bool:
        """The flight ended within the goal tolerance of the TRUE goal (true distance
        ``goal_error_m`` <= ``goal_tolerance_m`` + ``REACHED_TRUE_MARGIN_M``): the
        planner's ``reached`` judged against the truth instead of its estimate."""
        return self.goal_error_m <= self.setup.goal_tolerance_m + REACHED_TRUE_MARGIN_M


def site_profile(world: World, name: str | None) -> CostProfile:
    """The named profile, or the world's preset's (``baxall``, ``singapore``), else default."""
    if name is not None:
        return get_profile(name)
    try:
        return get_profile(world.preset)
    except Exception:
        return get_profile("default")


def mission_for(world: World, setup: FlightSetup, profile: str) -> Mission:
    """The mission the companion flies: home at the start, the goal, a fence 2 m inside
    the world's edges (its mapped area), the setup's planner, speed and altitude."""
    home_n, home_e = setup.start_ne_m
    m = 2.0
    corners = [
        (m, m),
        (m, world.size_east_m - m),
        (world.size_north_m - m, world.size_east_m - m),
        (world.size_north_m - m, m),
    ]
    fence = [[n - home_n, e - home_e] for n, e in corners]
    # Through the mission file's own validation, as a mission YAML would go.
    return validate_mission(
        {
            "name": "eval",
            "goal": {"north_m": setup.goal_ne_m[0] - home_n, "east_m": setup.goal_ne_m[1] - home_e},
            "altitude_m": setup.altitude_m,
            "cruise_m_s": setup.cruise_m_s,
            "planner": setup.planner,
            "cost_profile": profile,
            "geofence": {"polygon": fence, "max_altitude_m": 120.0},
            "goal_tolerance_m": setup.goal_tolerance_m,
        }
    )


def eval_planner_config(
    mission: Mission, setup: FlightSetup, camera: CameraModel | None = None
) -> PlannerConfig:
    """The app's planner configuration for the mission (and ``camera``, as the app's),
    with the ablation's objective and discount, and the compute-budget controller off
    (repeatable flights)."""
    cfg = planner_config(mission, camera)
    dwa = replace(cfg.dwa, objective=setup.objective)
    if setup.discount_per_s is not None:
        dwa = replace(dwa, discount_per_s=setup.discount_per_s)
        cfg = replace(cfg, field_discount_per_s=setup.discount_per_s)
    return replace(cfg, dwa=dwa, adapt_budget=False)


def true_cost_map(
    world: World, pmap: PlanningMap, home_ne_m: tuple[float, float], profile: CostProfile
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
    """The planning map's cost as perfect perception would make it (the world's labels at
    each cell centre, the profile's costs, its GPS shadows spread by the same function),
    and which cells lie on the world."""
    g = pmap.grid
    labels, inside = world.labels_at_cells(g, home_ne_m)
    cost = profile.costs[labels].astype(np.float32)
    shadow = np.isin(labels, sorted(profile.shadow_classes)) & inside
    true = planning_map_from_cost(g, cost, np.zeros_like(inside), shadow, profile, CostMapConfig())
    return true.cost, np.asarray(inside, bool)


def footprint_moved_share(
    camera: CameraModel, pose: Pose, last: Pose | None, cols: int = 8, rows: int = 6
) -> float:
    """Share (0..1) of the camera's ground footprint at ``pose`` (a ``cols`` x ``rows``
    grid of pixel rays) that falls outside the footprint at ``last`` (1 when None)."""
    if last is None:
        return 1.0
    u = (np.arange(cols) + 0.5) * camera.width_px / cols
    v = (np.arange(rows) + 0.5) * camera.height_px / rows
    uu, vv = np.meshgrid(u, v)
    ne, ok = ground_intersections(uu.ravel(), vv.ravel(), pose, camera)
    corners_u = np.array([0.0, camera.width_px, camera.width_px, 0.0])
    corners_v = np.array([0.0, 0.0, camera.height_px, camera.height_px])
    poly, ok_last = ground_intersections(corners_u, corners_v, last, camera)
    if not ok_last.all() or not ok.any():
        return 1.0
    pts = ne[ok]
    # Convex quadrilateral: a point is inside when it lies on the same side of every edge.
    edges = np.roll(poly, -1, axis=0) - poly
    rel = pts[:, None, :] - poly[None, :, :]
    cross = edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]
    inside = (cross >= 0).all(axis=1) | (cross <= 0).all(axis=1)
    return float(1.0 - inside.mean())


DriftFactory = Callable[
    [Placement, CameraModel, FlightSetup, KinematicLimits], EstimationErrorModel
]
"""Makes a flight's estimate error model (the mock's drift model by default; tests pass
stubs): from the world placement, the camera, the setup (its seed) and the vehicle limits."""


def mock_drift(
    placement: Placement, camera: CameraModel, setup: FlightSetup, limits: KinematicLimits
) -> EstimationErrorModel:
    """The mock's drift model (:class:`sitl_mock.drift.VisualDrift`, as ``sitl-mock run
    --world`` uses), seeded with the setup's seed."""
    return VisualDrift(placement, camera, seed=setup.seed, drag_per_s=limits.drag_per_s)


def fly(
    world: World,
    setup: FlightSetup,
    models: Models,
    drift_model: DriftFactory = mock_drift,
    prior_map: SiteMap | None = None,
) -> FlightResult:
    """Fly ``setup`` over ``world``; stop at the goal (as the planner judges it on the
    estimate) or after ``max_time_s`` of simulated time. ``drift_model`` makes the
    estimate's error (its horizontal offset, metres, moves the estimate the planner and
    the map see). ``prior_map``: the saved map of prior ``saved``."""
    wall0 = time.perf_counter()
    profile = site_profile(world, setup.profile)
    mission = mission_for(world, setup, profile.name)
    app = AppConfig()
    cm_config = CostMapConfig()
    grid = mission_grid(mission, app.map_resolution_m, app.map_margin_m)
    home = setup.start_ne_m
    start = start_map(
        empty_costmap(grid, mission_static_obstacles(mission, grid)),
        world,
        home,
        profile,
        cm_config,
        setup.altitude_m,
        setup.prior,
        setup.prior_weight,
        prior_map,
        setup.saved_weight,
        setup.heights,
    )
    cmap = start.cmap
    first_keyframe_s: float | None = None
    camera = models.camera
    pconfig = PerceptionConfig(camera, profile, cm_config)
    pstate = PerceptionState(cmap)
    pmap = to_planning_map(cmap, profile, cm_config)
    cfg = eval_planner_config(mission, setup, camera)
    goal_local = (mission.goal.north_m, mission.goal.east_m)

    limits = KinematicLimits()
    placement = Placement(world, home[0], home[1])
    drift = drift_model(placement, camera, setup, limits)
    effects = CameraEffects()
    yaw0 = math.atan2(goal_local[1], goal_local[0])
    start_altitude_m = (
        setup.altitude_m if setup.start_altitude_m is None else setup.start_altitude_m
    )
    truth = VehicleState(
        position_ned_m=np.array([0.0, 0.0, -start_altitude_m]), yaw_rad=yaw0, on_ground=False
    )
    offset = np.zeros(2)
    dt = 1.0 / setup.physics_hz
    camera_every = round(setup.physics_hz / setup.camera_hz)
    planner_every = round(setup.physics_hz / setup.planner_hz)
    max_ticks = round(setup.max_time_s * setup.physics_hz)

    state = PlannerState()
    cmd = MotionCommand()
    frame_index = 0
    last_keyframe_pose: Pose | None = None
    truth_oracle: list[npt.NDArray[np.uint8]] = []

    def oracle(_: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        return truth_oracle[-1]

    segment = oracle if setup.segmentation == "oracle" else models.segment
    gate_weights = models.gate if setup.gate.kind == "learned" else None
    segment_ms: list[float] = []
    cycle_ms: list[float] = []
    times: list[float] = []
    true_pts: list[tuple[float, float]] = []
    est_pts: list[tuple[float, float]] = []
    altitudes: list[float] = []
    reached = False
    planner_log: list[dict[str, Any]] = []

    for tick in range(max_ticks + 1):
        t = tick * dt
        p = truth.position_ned_m
        est_local = (float(p[0] + offset[0]), float(p[1] + offset[1]))
        if tick % camera_every == 0:
            world_pose = placement.world_pose(truth, limits.drag_per_s)
            v = truth.velocity_ned_m_s
            frame = render(
                world,
                world_pose,
                camera,
                effects,
                (float(v[0]), float(v[1])),
                setup.seed,
                frame_index,
            )
            truth_oracle[:] = [frame.labels]
            bgr = np.asarray(cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR), np.uint8)
            est_pose = Pose(
                est_local[0],
                est_local[1],
                float(p[2]),
                world_pose.roll_rad,
                world_pose.pitch_rad,
                world_pose.yaw_rad,
            )
            take = True
            if setup.gate.kind == "every-k":
                take = frame_index % setup.gate.every_k == 0
            elif setup.gate.kind == "overlap":
                moved = footprint_moved_share(camera, est_pose, last_keyframe_pose)
                take = moved > setup.gate.moved_share
            if take:
                pstate, result, fresh = perception_step(
                    pstate, bgr, est_pose, t, gate_weights, segment, pconfig
                )
                if fresh is not None:
                    assert result.segment_ms is not None
                    segment_ms.append(result.segment_ms)
                    last_keyframe_pose = est_pose
                    first_keyframe_s = t if first_keyframe_s is None else first_keyframe_s
                    pmap = fresh
            else:
                pstate = replace(pstate, frames=pstate.frames + 1)
            frame_index += 1
        if tick % planner_every == 0:
            times.append(t)
            true_pts.append((float(p[0]) + home[0], float(p[1]) + home[1]))
            est_pts.append((est_local[0] + home[0], est_local[1] + home[1]))
            altitudes.append(-float(p[2]))
            # The app's own step: the estimate as the planner's state, the planner, the
            # inadmissible -> zero rule and the altitude hold (on the estimated altitude).
            pose = estimated_pose(truth, est_local, t)
            cycle = fly_cycle(state, pose, pmap, goal_local, cfg, setup.altitude_m, app)
            out = cycle.output
            if setup.record_planner:
                planner_log.append(planner_payload(t, cfg.kind, out))
            state = out.state
            cycle_ms.append(out.cycle_s * 1000.0)
            if out.at_goal:
                reached = True
                break
            cmd = motion_command(truth.yaw_rad, cycle.motion, cycle.down_m_s)
        truth = dynamics_step(truth, cmd, dt, limits)
        offset = drift.step(truth, dt).position_offset_ned_m[:2]

    true_ne = np.array(true_pts, np.float64)
    est_ne = np.array(est_pts, np.float64)
    unreliable = on_unreliable(world, true_ne)
    score = score_track(np.array(times), true_ne, est_ne, unreliable)
    true_cost, on_world = true_cost_map(world, pmap, home, profile)
    near = corridor_mask(pmap.grid, true_ne - np.array(home), MAP_ERROR_RADIUS_M)
    err = map_error(pmap.cost, true_cost, near & on_world & ~pstate.cmap.static_obstacles)
    goal_error = float(np.hypot(*(true_ne[-1] - np.array(setup.goal_ne_m))))
    return FlightResult(
        setup,
        score,
        np.array(times),
        true_ne,
        est_ne,
        unreliable,
        reached,
        goal_error,
        pstate.frames,
        pstate.keyframes,
        tuple(segment_ms),
        tuple(cycle_ms),
        err,
        state.recoveries,
        time.perf_counter() - wall0,
        np.array(altitudes, np.float64),
        final_map(pstate.cmap, start, first_keyframe_s, cm_config, world.name),
        tuple(planner_log),
    )


def on_unreliable(world: World, ne_m: Array) -> npt.NDArray[np.bool_]:
    """Whether each world point (N, 2 metres) lies on the world's unreliable ground (its
    classes and GPS shadow); off the world counts as reliable (unknown)."""
    row, col, inside = world.pixel_of(ne_m[:, 0], ne_m[:, 1])
    bad = np.zeros(len(ne_m), bool)
    bad[inside] = world.unreliable_mask()[row[inside], col[inside]]
    return bad


def flight_bound(
    world: World,
    start_ne_m: tuple[float, float],
    goal_ne_m: tuple[float, float],
    altitude_m: float = EVAL_ALTITUDE_M,
) -> LowerBound:
    """The lower bound (k = 10) over the world's true unreliable ground, start to goal,
    on the world's own grid. Obstacles: the structures within the margin of
    ``altitude_m`` (the flights know the site's heights, :attr:`FlightSetup.heights`);
    no obstacle classes (the profiles name none on these worlds)."""
    from companion.core.grid import from_north_up

    unreliable = np.asarray(from_north_up(world.unreliable_mask()), bool)
    tall = height_obstacles(from_north_up(world.heights_m), altitude_m, CostMapConfig())
    return lower_bound(world.grid, unreliable, tall, start_ne_m, goal_ne_m, BOUND_K)
