"""A mission's overrides of the planner's weights and the application's failsafes."""

from __future__ import annotations

from pydantic import BaseModel, Field

from companion.core.choices import LinkLostAction, LowBatteryAction
from mission.points import MODEL_CONFIG, Number


class PlannerWeights(BaseModel):
    """Overrides of the local planner's critic weights (``companion.planning.critics``,
    ``progress`` objective); None keeps the planner's own value."""

    model_config = MODEL_CONFIG

    progress: Number | None = Field(default=None, ge=0.0, le=1000.0, description="per cost-metre")
    heading: Number | None = Field(
        default=None, ge=0.0, le=1000.0, description="cost-metres, 0..1 score"
    )
    clearance: Number | None = Field(
        default=None, ge=0.0, le=1000.0, description="cost-metres, 0..1 score"
    )
    speed: Number | None = Field(
        default=None, ge=0.0, le=1000.0, description="cost-metres, 0..1 score"
    )
    view: Number | None = Field(
        default=None,
        ge=0.0,
        le=1000.0,
        description="cost-metres, 0..1 score (unseen route ground out of view)",
    )
    exposure: Number | None = Field(
        default=None,
        ge=0.0,
        le=10000.0,
        description="cost-metres per cost-second (default k * cruise speed)",
    )
    discount_per_s: Number | None = Field(
        default=None,
        ge=0.0,
        le=10.0,
        description="the 0.2 of e^(-0.2 t) in the exposure critic, 1/s",
    )

    def critic_overrides(self) -> dict[str, float]:
        """The critic weights set (``CriticWeights`` field names), without the discount."""
        return {
            k: v for k, v in self.model_dump().items() if k != "discount_per_s" and v is not None
        }


class MissionFailsafe(BaseModel):
    """Per-mission failsafe settings; each is a ``FailsafeConfig`` field of the same
    name, None keeps the application's: thresholds and timeouts that depend on the
    mission (its length, where it flies) and the actions the runner can command
    (``low_battery_action``, ``link_lost_action``)."""

    model_config = MODEL_CONFIG

    low_battery_pct: Number | None = Field(
        default=None,
        ge=0.0,
        lt=100.0,
        description="at or below this charge, %: the low_battery_action (rtl or land)",
    )
    camera_end_after_s: Number | None = Field(
        default=None, gt=0.0, le=600.0, description="no camera frame this long: the end action, s"
    )
    link_wait_s: Number | None = Field(
        default=None, gt=0.0, le=600.0, description="after a MAVLink loss, wait this long for it, s"
    )
    no_admissible_hold_s: Number | None = Field(
        default=None, gt=0.0, le=600.0, description="no admissible trajectory this long: hold, s"
    )
    low_battery_action: LowBatteryAction | None = Field(
        default=None,
        description="at low_battery_pct: rtl (return to launch) or land (where it is)",
    )
    link_lost_action: LinkLostAction | None = Field(
        default=None,
        description="once MAVLink is back within link_wait_s: hold (mission aborted), rtl or land",
    )

    def overrides(self) -> dict[str, float | str]:
        """The settings given, by ``FailsafeConfig`` field name."""
        return {k: v for k, v in self.model_dump().items() if v is not None}


__all__ = ["MissionFailsafe", "PlannerWeights"]
