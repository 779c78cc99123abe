"""Pydantic models of the console's REST API (request bodies and documented responses).

Request models are strict: numbers must be JSON numbers (no ``"1.5"`` strings, no booleans),
NaN and ±inf are refused, and unknown keys are an error rather than silently ignored.  Range
checks that depend on the live state (inside the map, not inside an obstacle, ...) are the
runtime's (:mod:`console.live.runtime`); the models only pin down shapes and types.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Annotated, Any, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, create_model

from console.config import DWConfig

# ------------------------------------------------------------------------------ building blocks
Num = Annotated[float, Field(strict=True, allow_inf_nan=False)]
"""A finite JSON number (an integer is accepted and becomes a float)."""
Pair = Annotated[list[Num], Field(min_length=2, max_length=2)]
"""``[x, y]`` in metres (or ``[vx, vy]`` in m/s, ``[w, h]`` in metres)."""
StrictBool = Annotated[bool, Field(strict=True)]

OutNum = Optional[float]
"""Responses: a rounded float, or null where the value is unknown or not finite."""
OutPair = list[OutNum]


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


# ------------------------------------------------------------------------------ requests
class GoalIn(_Request):
    x: Num = Field(description="World x [m] (along the basin)")
    y: Num = Field(description="World y [m] (across the basin)")


class MissionItemIn(_Request):
    kind: Literal["waypoint", "station_keep", "heading", "wait"] = Field(
        description="waypoint: go to xy; station_keep: go to xy and hold there (at heading_rad) "
                    "for duration_s, or until told (POST /api/mission/control proceed); "
                    "heading: turn on the spot to heading_rad and keep it; wait: hold where it "
                    "is for duration_s (or until told)")
    xy: Optional[Pair] = Field(None, description="[x, y] [m] (waypoint, station_keep)")
    speed_mps: Optional[Num] = Field(None, description="Speed on the leg to it [m/s], 0.01..1.0")
    accept_m: Optional[Num] = Field(None, description="Waypoint reached within this [m], "
                                                      "0.05..20 (default: the LOS circle)")
    duration_s: Optional[Num] = Field(None, description="Hold time [s] (null: until told)")
    heading_rad: Optional[Num] = Field(None, description="Heading to hold or turn to [rad]")


class MissionIn(_Request):
    waypoints: Optional[Annotated[list[Pair], Field(min_length=1, max_length=100)]] = Field(
        None, description="1 to 100 waypoints [[x, y], ...] in metres; the last one is the goal")
    speed_mps: Optional[Num] = Field(None, description="Cruise speed v_d [m/s], 0.01..1.0 "
                                                       "(with waypoints)")
    items: Optional[Annotated[list[MissionItemIn], Field(min_length=1, max_length=100)]] = Field(
        None, description="Instead of waypoints: 1 to 100 mission items (docs/missions.md)")


class MissionControlIn(_Request):
    action: Literal["pause", "resume", "skip", "proceed", "abort"] = Field(
        description="pause: hold where it is; resume; skip: go on from item `index`; proceed: "
                    "end a hold that lasts until told; abort: velocity zero, mission ended")
    index: Optional[int] = Field(None, ge=0, le=99, strict=True,
                                 description="The item to go on from (skip only)")


class TeleopIn(_Request):
    velocity: Pair = Field(description="[vx, vy] [m/s]: world x/y, or forward/starboard with "
                                       "frame = body; scaled down to teleop.max_speed_mps")
    rate_dps: Num = Field(0.0, description="Turn rate of the heading reference [deg/s], "
                                           "clamped to teleop.max_rate_dps")
    frame: Literal["world", "body"] = Field("world", description="Frame of `velocity`")


class TeleopOut(BaseModel):
    seq: int
    mode: str = Field(description="The stack's mode after the command (teleop)")
    deadman_s: float = Field(description="Send the next command within this, or the vessel "
                                         "stops (velocity zero, heading held) [s]")


class ObstacleIn(_Request):
    kind: Literal["box", "circle"]
    center: Pair = Field(description="[x, y] [m] at the time the obstacle is added")
    size: Optional[Pair] = Field(None, description="Box [w, h] [m], 0.05..10 (default [0.7, 0.4])")
    radius: Optional[Num] = Field(None, description="Circle radius [m], 0.05..5 (default 0.3)")
    heading_rad: Optional[Num] = Field(None, description="Box rotation [rad], positive as psi")
    velocity: Optional[Pair] = Field(None, description="Constant world velocity [vx, vy] [m/s]")
    virtual: StrictBool = Field(True, description="True: exists only in the map (thesis ch. 7.6)")
    name: Annotated[str, Field(strict=True, max_length=64)] = ""


class ZoneIn(_Request):
    kind: Literal["keep_out", "speed_limit"] = Field(
        description="keep_out: the vessel must not enter it (planner, Dynamic Window and "
                    "safety layer); speed_limit: no faster than speed_mps inside it")
    polygon: Annotated[list[Pair], Field(min_length=3, max_length=256)] = Field(
        description="3 to 256 corners [[x, y], ...] in the map frame [m], closed implicitly "
                    "(even-odd rule)")
    speed_mps: Optional[Num] = Field(None, description="speed_limit only: the cap [m/s], "
                                                       "0.01..1.0")
    name: Annotated[str, Field(strict=True, max_length=64)] = ""


class ZonesIn(_Request):
    zones: Annotated[list[ZoneIn], Field(max_length=64)] = Field(
        description="Every zone (replaces all; [] = none), at most 64 (docs/zones.md)")


class ScenarioIn(_Request):
    name: Annotated[str, Field(strict=True, min_length=1, max_length=128)] = Field(
        description="Name of a built-in scenario (GET /api/scenarios lists them)")


class BackendIn(_Request):
    backend: Literal["sim", "hardware"]


class PauseIn(_Request):
    paused: StrictBool


class SpeedIn(_Request):
    factor: Num = Field(description="Simulated seconds per wall second: 0 (as fast as possible) "
                                    "or 0.1..50")


def _optional_fields_of(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: (Optional[hints[f.name]], Field(None, description=f"DW parameter {f.name}"))
            for f in dataclasses.fields(cls)}


DWPatchIn = create_model(  # type: ignore[call-overload]
    "DWPatchIn",
    __config__=ConfigDict(extra="forbid", strict=True, allow_inf_nan=False),
    __doc__="A partial set of Dynamic Window parameters (thesis table D.1); `preset` first.",
    **_optional_fields_of(DWConfig),
)

DWOut = create_model(  # type: ignore[call-overload]
    "DWOut",
    __doc__="The Dynamic Window parameters in force (thesis table D.1, DESIGN.md §4).",
    **{f.name: (typing.get_type_hints(DWConfig)[f.name], ...) for f in dataclasses.fields(DWConfig)},
)


# ------------------------------------------------------------------------------ responses
class XY(BaseModel):
    x: OutNum
    y: OutNum


class Pose(BaseModel):
    x: OutNum
    y: OutNum
    psi: OutNum


class Velocity(BaseModel):
    vx: OutNum
    vy: OutNum


class LoopMs(BaseModel):
    p50: OutNum
    p99: OutNum


class EventOut(BaseModel):
    t: OutNum
    kind: str
    message: str


class ObstacleOut(BaseModel):
    id: int
    kind: str
    center: OutPair
    velocity: OutPair
    radius: OutNum
    size: OutPair
    heading_rad: OutNum
    polygon: list[OutPair]
    virtual: bool
    in_map: bool
    name: str
    source: str


class TrackOut(BaseModel):
    id: int
    t: OutNum = Field(description="Time of the track's state [s]")
    x: OutNum
    y: OutNum
    vx: OutNum
    vy: OutNum
    radius: OutNum


class StateOut(BaseModel):
    t: OutNum = Field(description="Simulated (or wall) time of the snapshot [s]")
    seq: int = Field(description="Snapshot sequence number; a gap means skipped snapshots")
    applied_seq: int = Field(description="Sequence number of the last operator command the "
                                         "loop has applied or refused (console/runtime/commands.py)")
    scenario: str
    backend: str
    mode: Literal["idle", "waiting", "following", "reached", "no_path", "failsafe", "holding",
                  "paused", "aborted", "blocked"] = Field(
        description="idle: no mission; waiting: mission set, no position yet; following: on "
                    "the planned path; reached: mission done; no_path: A* found no path (holding,"
                    " retrying); failsafe: no position or a device fault, motors off; holding: "
                    "at a station-keep, wait or heading item; paused: mission paused, holding; "
                    "aborted: mission aborted, velocity zero; blocked: no progress along the "
                    "mission and nothing left to try (mission.on_blocked), holding until the "
                    "operator resumes, skips or aborts")
    mission: Optional[MissionProgressOut] = Field(
        None, description="The mission's items, current item and progress")
    paused: bool
    stopped: bool
    speed: OutNum
    pose: Optional[Pose]
    velocity: Velocity
    velocity_cmd: Velocity
    goal: Optional[XY]
    waypoints: list[OutPair]
    path: list[OutPair]
    lookahead: Optional[XY]
    cross_track_m: OutNum
    replans: int
    last_replan: str
    loop_ms: LoopMs
    health: dict[str, Any]
    obstacles: list[ObstacleOut]
    events: list[EventOut]
    message: str
    dw_best: int
    dw: dict[str, Any]
    faults: list[str] = Field(default_factory=list,
                              description="Device faults holding the motors at zero (failsafe)")
    devices: dict[str, Any] = Field(default_factory=dict,
                                    description="Hardware backend: each device's state")
    tracks: list[TrackOut] = Field(default_factory=list,
                                   description="Obstacle tracks from the LIDAR (issue 8)")
    recording: dict[str, Any] = Field(default_factory=dict,
                                      description="The Record toggle: on, name, messages, dropped")


class Ok(BaseModel):
    ok: bool


class Error(BaseModel):
    detail: str


class GoalOut(BaseModel):
    goal: XY
    seq: int = Field(description="The command's sequence number: /api/state's seq reaches it "
                                 "once the loop has applied it")


class MissionOut(BaseModel):
    waypoints: list[OutPair]
    seq: int = Field(0, description="The command's sequence number: the loop has applied it "
                                    "once `applied_seq` in /api/state is >= this")


class MissionItemOut(BaseModel):
    kind: str
    xy: Optional[OutPair] = None
    speed_mps: OutNum = None
    accept_m: OutNum = None
    duration_s: OutNum = None
    heading_rad: OutNum = None


class MissionProgressOut(BaseModel):
    items: list[MissionItemOut]
    index: int = Field(description="The current item (= count once done)")
    count: int
    status: Literal["transit", "holding", "paused", "blocked", "done", "aborted"]
    item_started_s: OutNum
    hold_left_s: OutNum = Field(None, description="Seconds left of the current hold")
    to_go_m: OutNum = Field(None, description="Distance to the current item's position [m]")
    hold_error_m: OutNum = Field(None, description="While holding: distance from the point [m]")
    blocked: str = Field("", description="The last 'no progress' finding on this item, in "
                                         "metres, and what the vessel did about it")


class MissionControlOut(BaseModel):
    seq: int
    mission: Optional[MissionProgressOut]


class ZoneOut(BaseModel):
    kind: Literal["keep_out", "speed_limit"]
    polygon: list[OutPair]
    speed_mps: OutNum = None
    name: str = ""


class ZonesOut(BaseModel):
    zones: list[ZoneOut]
    seq: int = Field(0, description="The command's sequence number (0 for a read): the loop "
                                    "has applied it once `applied_seq` in /api/state is >= this")


class ObstacleId(BaseModel):
    id: int


class ScenarioOut(BaseModel):
    scenario: str


class ScenariosOut(BaseModel):
    current: str
    scenarios: list[str]


class BackendOut(BaseModel):
    backend: str


class StoppedOut(BaseModel):
    stopped: bool


class PausedOut(BaseModel):
    paused: bool


class SpeedOut(BaseModel):
    speed: float


from console.live.survey import NAME_RE as SURVEY_NAME  # noqa: E402 - the runtime's own rule


class SurveyIn(_Request):
    action: Literal["start", "stop", "save"] = Field(
        description="start: restart the run on this console's scenario as a survey (every "
                    "cell unknown, SLAM on); stop: end the exploring, the vessel holds; save: "
                    "write the products as `name`")
    drive: Literal["explore", "teleop"] = Field(
        "explore", description="start: the vessel explores by itself (frontiers), or the "
                               "operator drives it (/teleop)")
    name: Optional[Annotated[str, Field(strict=True, pattern=SURVEY_NAME.pattern)]] = Field(
        None, description="save: the products' name, a-z 0-9 - _ (NAME.yaml/.pgm the SLAM map, "
                          "NAME.mocap.toml the motion-capture -> map transform, NAME.png, NAME.json)")


class SurveyOut(BaseModel):
    active: bool = Field(description="A survey runs (exploring, or driven by the operator)")
    done: bool = Field(description="No reachable frontier is left")
    drive: Optional[str] = None
    exploring: Optional[bool] = None
    elapsed_s: OutNum = Field(None, description="Simulated seconds since the survey started")
    coverage: OutNum = Field(None, description="Share of the basin's water seen, 0..1 (every 2 s)")
    time_to_95_s: OutNum = Field(None, description="When 95 % was reached [s from the start]")
    targets: Optional[int] = Field(None, description="Frontier targets chosen")
    given_up: Optional[int] = Field(None, description="Targets given up (unreachable, unseen)")
    why: Optional[str] = Field(None, description="Why it ended")
    pose_pairs: Optional[int] = Field(None, description="Motion-capture/SLAM pose pairs logged "
                                                        "for the alignment (>= 20 needed)")
    saved: list[str] = Field(default_factory=list, description="Files written so far")
    files: Optional[list[str]] = Field(None, description="save: the files this call wrote")


class RecordIn(_Request):
    on: StrictBool = Field(description="true: start recording (refused while one runs); "
                                       "false: finish the running one")


class RecordingLast(BaseModel):
    name: str
    messages: int
    dropped: int
    bytes: int
    error: Optional[str] = None
    why: str = Field("", description="Why it ended, when not by the toggle (e.g. a reset)")


class RecordingOut(BaseModel):
    on: bool
    name: Optional[str] = Field(None, description="File name of the running recording")
    since_t: Optional[float] = Field(None, description="Loop time it started at [s] (0 in the file)")
    messages: Optional[int] = None
    dropped: Optional[int] = Field(None, description="Ticks the full queue refused")
    bytes: Optional[int] = None
    error: Optional[str] = None
    last: Optional[RecordingLast] = Field(None, description="The recording that ended last")
    folder: str = Field(description="Where the console writes (chosen by the server)")
    recovered_at_start: list[dict[str, Any]] = Field(
        default_factory=list, description="Recordings cut short (the console was killed while "
                                          "writing) that were rebuilt when it started")


class RecordingFile(BaseModel):
    name: str
    bytes: int
    modified_unix_s: float
    active: bool = Field(description="Still being written (download it once it is stopped)")
    status: Literal["recording", "complete", "recovered", "broken"] = Field(
        description="recovered: rebuilt from a file whose writer was killed (at most its last "
                    "second lost); broken: cut short and not rebuilt, never served")
    url: str


class ResetOut(BaseModel):
    reset: bool
    scenario: str


class MapOut(BaseModel):
    shape: list[int] = Field(description="[nx, ny] cells")
    resolution: float
    origin: list[float]


class InfoOut(BaseModel):
    viewer_url: Optional[str]
    speeds: list[float]
    scenario: str
    backend: str


__all__ = [
    "BackendIn", "BackendOut", "DWOut", "DWPatchIn", "Error", "EventOut", "GoalIn", "GoalOut", "InfoOut",
    "LoopMs", "MapOut", "MissionIn", "MissionOut", "ObstacleId", "ObstacleIn", "ObstacleOut", "Ok",
    "PauseIn", "PausedOut", "Pose", "ResetOut", "ScenarioIn", "ScenarioOut", "ScenariosOut",
    "SpeedIn", "SpeedOut", "StateOut", "StoppedOut", "Velocity", "XY",
]
