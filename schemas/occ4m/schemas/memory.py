"""The JSON object history (paper Sections 2.2-2.3, Appendix A) and the memory's configuration."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, Field, model_validator

from occ4m.schemas.types import CONFIG, MESSAGE, Finite, Label, Time, Vec3, Yaw

TrackState = Literal["visible", "missing", "out_of_view"]
EventKind = Literal["track_created", "motion_onset", "motion_end", "containment", "reappearance"]


class MemoryConfig(BaseModel):
    """Every threshold of the memory, with the paper's value as default (Appendix A, "Tracking and control").

    In `coordinates="image"` (paper Section 3.3, fixed camera) positions are normalised image coordinates
    [u / width, v / height, 0] and the distance thresholds below are read in those units.

    `tracking` picks the association rule. `"paper"` is exactly the paper's: per-class Hungarian on planar
    distance to a constant-velocity prediction, velocity from consecutive detections only, every track
    reported from its first detection, containment judged at an object's first miss; the fields marked
    "uncertainty-aware" below are then ignored. `"uncertainty-aware"` (the default) keeps the same gate and
    the same per-class Hungarian but weighs each distance by the prediction's uncertainty, keeps a velocity
    across a missed frame, reports a track only once it is confirmed and judges containment once the
    covers near a vanished object are confirmed (docs/memory.md).
    """

    model_config = CONFIG

    gate_m: float = Field(0.12, gt=0, allow_inf_nan=False, description="association gate, Appendix A: 12 cm")
    motion_onset_m: float = Field(
        0.05,
        gt=0,
        allow_inf_nan=False,
        description="departure from the rest pose that starts a motion event: 5 cm",
    )
    containment_m: float = Field(
        0.11,
        gt=0,
        allow_inf_nan=False,
        description="planar radius of a cover that swallows a vanishing object: 11 cm",
    )
    cover_labels: list[Label] = Field(default_factory=lambda: ["grey cover"], max_length=64)
    coordinates: Literal["world", "image"] = "world"
    labels: list[Label] | None = Field(
        default=None, max_length=1024, description="if set, frames with any other label are rejected"
    )
    rest_m: float = Field(
        0.01, gt=0, allow_inf_nan=False, description="a moving object whose detections stay within this ..."
    )
    rest_frames: int = Field(3, ge=1, description="... for this many consecutive detections has come to rest")
    prediction_horizon_s: float = Field(
        1.0,
        ge=0,
        allow_inf_nan=False,
        description="constant-velocity prediction is extrapolated at most this long",
    )
    tracking: Literal["paper", "uncertainty-aware"] = Field(
        "uncertainty-aware", description="association rule: the paper's exactly, or uncertainty-aware"
    )
    position_sigma_m: float = Field(
        0.01,
        ge=1e-4,
        allow_inf_nan=False,
        description="uncertainty-aware: spread of a detection about the prediction of a track at rest",
    )
    step_sigma: float = Field(
        1.0,
        ge=0,
        allow_inf_nan=False,
        description="uncertainty-aware: the spread grows by this multiple of the prediction's step "
        "(planar speed x time since the last detection); a pair's cost is (distance / spread)^2",
    )
    velocity_max_misses: int = Field(
        1,
        ge=0,
        le=1000,
        description="uncertainty-aware: a velocity is estimated across at most this many missed frames "
        "(the paper: 0, consecutive detections only)",
    )
    confirm_hits: int = Field(
        2,
        ge=1,
        le=1000,
        description="uncertainty-aware: consistent detections (each after the first within confirm_sigmas x "
        "position_sigma_m of the track's prediction) before a track is reported in `objects` (1: from its "
        "first detection), and detections beyond motion_onset_m of its rest pose before a motion onset",
    )
    confirm_sigmas: float = Field(
        4.0,
        gt=0,
        allow_inf_nan=False,
        description="uncertainty-aware: a tentative track's detection within this multiple of position_sigma_m "
        "of its prediction is consistent (the offset of two detections of a resting object spreads by "
        "sqrt(2) x position_sigma_m: 4 keeps about 98 %)",
    )
    confirm_max_misses: int = Field(
        2,
        ge=0,
        le=1000,
        description="uncertainty-aware: a tentative track missed for at most this many frames in a row keeps "
        "its count of consistent detections (0: a miss restarts it)",
    )

    process_noise_m2_per_s: float = Field(
        2.5e-4,
        ge=0,
        allow_inf_nan=False,
        description="uncertainty-aware: a track's planar position variance grows by this much per second "
        "since its last detection, on each axis (a random walk: an unseen object on a table moves only when "
        "something moves it); 2.5e-4 m^2/s, (5 cm)^2 per 10 s, puts an object unseen for a T4 shuffle's "
        "length (about 10 s) within the 5 cm motion onset at one sigma, and one missed frame at 10 Hz adds a "
        "quarter of the detector's own variance (1 cm)^2",
    )

    @model_validator(mode="after")
    def _rest_below_onset(self) -> MemoryConfig:
        if self.rest_m >= self.motion_onset_m:
            raise ValueError("rest_m must be smaller than motion_onset_m")
        return self


class MotionEvent(BaseModel):
    """A motion onset: when the object left its rest pose, where that rest pose was, and where it is now."""

    model_config = MESSAGE

    start: Time
    pre_motion_position: Vec3
    position: Vec3
    end: Time | None = Field(default=None, description="when the object came to rest again, if it has")


#: A planar covariance [[xx, xy], [yx, yy]] in the position's units squared (m^2 in world coordinates).
Covariance2 = Annotated[
    list[Annotated[list[Finite], Field(min_length=2, max_length=2)]],
    Field(min_length=2, max_length=2, description="planar covariance [[xx, xy], [yx, yy]], m^2"),
]
#: Largest disagreement accepted between the two off-diagonal terms, and below a zero eigenvalue, relative
#: to the covariance's scale (the values arrive rounded).
_COV_TOL = 1e-6
#: Most candidate covers a contained object's record lists.
MAX_COVER_CANDIDATES = 64
#: How far the probabilities of a containment may sum from 1 (each arrives rounded to 6 decimals).
_P_SUM_TOL = 1e-4


class CoverProbability(BaseModel):
    """One candidate cover of a contained object and the probability that the object is under it."""

    model_config = MESSAGE

    cover_id: str = Field(min_length=1, max_length=64)
    p: float = Field(gt=0, le=1, allow_inf_nan=False)


class ObjectRecord(BaseModel):
    """One persistent track as the planner reads it."""

    model_config = MESSAGE

    id: str = Field(min_length=1, max_length=64)
    label: Label
    position: Vec3 = Field(description="last independently detected pose; inference never overwrites it")
    state: TrackState
    first_seen: Time
    last_seen: Time
    misses: int = Field(ge=0, description="consecutive frames without a matching detection")
    motion_events: list[MotionEvent] = Field(default_factory=list)
    contained_in: str | None = None
    inferred_position: Vec3 | None = None
    yaw: Yaw | None = Field(
        default=None,
        exclude_if=lambda yaw: yaw is None,
        description="heading (world z, radians) of the last detection that measured one; omitted where none has",
    )
    covariance: Covariance2 | None = Field(
        default=None,
        exclude_if=lambda cov: cov is None,
        description="uncertainty-aware: planar covariance of where the object is now about its reported "
        "place (inferred_position when contained, else position); omitted under the paper's rule",
    )
    containment: list[CoverProbability] | None = Field(
        default=None,
        exclude_if=lambda covers: covers is None,
        max_length=MAX_COVER_CANDIDATES,
        description="uncertainty-aware, contained objects: the candidate covers, most probable first, with "
        "probabilities summing to 1; contained_in is the most probable; omitted otherwise",
    )

    @model_validator(mode="after")
    def _consistent(self) -> ObjectRecord:
        if self.last_seen < self.first_seen:
            raise ValueError("last_seen must not precede first_seen")
        if (self.contained_in is None) != (self.inferred_position is None):
            raise ValueError("contained_in and inferred_position are set together or not at all")
        if self.covariance is not None:
            _check_covariance(self.covariance)
        if self.containment is not None:
            _check_containment(self.containment, self.contained_in)
        return self


def _check_covariance(cov: list[list[float]]) -> None:
    """A covariance is symmetric positive semi-definite (within rounding)."""
    (xx, xy), (yx, yy) = cov
    scale = max(abs(xx), abs(yy), abs(xy), abs(yx), 1e-300)
    if abs(xy - yx) > _COV_TOL * scale:
        raise ValueError(f"covariance must be symmetric: {xy} != {yx}")
    if xx < 0 or yy < 0 or xx * yy - xy * yx < -_COV_TOL * scale * scale:
        raise ValueError(f"covariance must be positive semi-definite: {cov}")


def _check_containment(covers: list[CoverProbability], contained_in: str | None) -> None:
    """Candidate covers: distinct, summing to 1, with contained_in among the most probable."""
    if contained_in is None:
        raise ValueError("containment needs contained_in")
    p = {c.cover_id: c.p for c in covers}
    if len(p) != len(covers):
        raise ValueError("containment lists a cover twice")
    if abs(sum(p.values()) - 1.0) > _P_SUM_TOL:
        raise ValueError(f"containment probabilities must sum to 1, not {sum(p.values())}")
    if p.get(contained_in, -1.0) < max(p.values()) - 1e-9:
        raise ValueError(f"contained_in {contained_in!r} must be the most probable cover of containment")


class MemorySnapshot(BaseModel):
    """The JSON object history: `GET /history`, `occ4m/<robot>/memory/snapshot`, the planner's input."""

    model_config = MESSAGE

    t: Time | None = Field(description="time of the last frame folded in; null before the first")
    frame: int | None = Field(ge=0, description="index of the last frame folded in; null before the first")
    objects: list[ObjectRecord] = Field(default_factory=list)
    tentative: list[ObjectRecord] = Field(
        default_factory=list,
        exclude_if=lambda tracks: not tracks,
        description="tracks not confirmed yet (MemoryConfig.confirm_hits), not objects the planner reads; "
        "omitted when there are none",
    )

    def by_id(self) -> dict[str, ObjectRecord]:
        return {o.id: o for o in self.objects}


class MemoryEvent(BaseModel):
    """A change worth announcing on `occ4m/<robot>/memory/events`."""

    model_config = MESSAGE

    seq: int = Field(ge=0, description="position in the memory's event log, for GET /events?since=")
    kind: EventKind
    t: Time
    frame: int = Field(ge=0)
    track_id: str
    label: Label
    position: Vec3
    cover_id: str | None = None
