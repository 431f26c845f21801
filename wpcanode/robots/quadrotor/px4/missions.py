"""The MAVLink mission protocol on the simulated vehicle, as PX4 serves it: upload (MISSION_COUNT, then
the vehicle asks for each item with MISSION_REQUEST_INT, re-asking after a silence, and ends with
MISSION_ACK), download (MISSION_REQUEST_LIST, MISSION_COUNT, MISSION_ITEM_INT per MISSION_REQUEST_INT
or MISSION_REQUEST), MISSION_CLEAR_ALL and MISSION_SET_CURRENT. Missions hold the items this vehicle
flies (``Waypoint``): NAV_WAYPOINT, NAV_TAKEOFF, NAV_LOITER_TIME, NAV_LAND and NAV_RETURN_TO_LAUNCH in a
global frame (AMSL or above home); an item of another kind or frame, or a point outside the arena, is
refused with its MISSION_ACK result and nothing of the upload kept. Fence and rally point lists are
answered (download: none; clear: accepted) but their upload is refused as unsupported."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import frames
from .mavlink import mavlink

MISSION, FENCE, RALLY = mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE, mavlink.MAV_MISSION_TYPE_RALLY
FLOWN = (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LOITER_TIME,
         mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)  # fmt: skip
AMSL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
RELATIVE_FRAMES = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
RETRY_S, RETRIES = 0.5, 5  # an upload re-asks for an item after this silence, and gives up after this many


@dataclass(frozen=True)
class Waypoint:
    """One mission item as the vehicle flies it: its MAVLink fields, and the point in world ENU (NaN
    where the item leaves a coordinate as it is: a take-off's horizontal position)."""

    item: tuple  # (frame, command, autocontinue, param1..4, x, y, z) as received
    point: np.ndarray  # (3,) ENU, m

    @property
    def command(self) -> int:
        return self.item[1]

    @property
    def hold_s(self) -> float:
        """NAV_WAYPOINT's and NAV_LOITER_TIME's time at the point (param1)."""
        return max(float(self.item[3]), 0.0) if math.isfinite(self.item[3]) else 0.0

    @property
    def radius(self) -> float:
        """NAV_WAYPOINT's acceptance radius (param2; <= 0: the vehicle's NAV_ACC_RAD)."""
        r = self.item[4]
        return float(r) if self.command == mavlink.MAV_CMD_NAV_WAYPOINT and math.isfinite(r) and r > 0 else 0.0


class MissionServer:
    """The vehicle's mission, its transfer state and the protocol. ``to_point(frame, x, y, z)`` maps an
    item's position to world ENU (None: outside the arena); ``send`` a MAVLink message to the ground
    station that is uploading or asked; ``event`` a STATUSTEXT."""

    def __init__(self, mav, send: Callable, event: Callable, to_point: Callable):
        self.mav, self.send, self.event, self.to_point = mav, send, event, to_point
        self.items: list[Waypoint] = []
        self.current = 0  # the item flown next (MISSION_CURRENT)
        self.upload: dict | None = None  # count, received items, the peer, the last request's time, retries

    def handle(self, msg, now: float) -> None:
        kind, mission_type = msg.get_type(), getattr(msg, "mission_type", MISSION)
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "MISSION_COUNT":
            if mission_type != MISSION and msg.count > 0:
                return self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)
            if msg.count == 0:
                return self._replace([], peer, mission_type)
            self.upload = {"count": msg.count, "items": [], "peer": peer, "asked": now, "retries": 0}
            self._ask()
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM") and self.upload and peer == self.upload["peer"]:
            items = self.upload["items"]
            if msg.seq != len(items) or mission_type != MISSION:
                return  # a repeat or another list's: the request stands (and is re-sent after RETRY_S)
            scale = 1e-7 if kind == "MISSION_ITEM_INT" else 1.0
            fields = (msg.frame, msg.command, msg.autocontinue, msg.param1, msg.param2, msg.param3, msg.param4,
                      msg.x * scale, msg.y * scale, msg.z)  # fmt: skip
            result, waypoint = self._waypoint(fields)
            if waypoint is None:
                self.upload = None
                self.event(f"Mission item {msg.seq} refused (result {result})", mavlink.MAV_SEVERITY_WARNING)
                return self._ack(peer, result, MISSION)
            items.append(waypoint)
            if len(items) == self.upload["count"]:
                self.upload = None
                return self._replace(items, peer, MISSION)
            self.upload["asked"], self.upload["retries"] = now, 0
            self._ask()
        elif kind == "MISSION_REQUEST_LIST":
            self.send(self.mav.mission_count_encode(*peer, len(self.items) if mission_type == MISSION else 0,
                                                    mission_type))  # fmt: skip
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST") and mission_type == MISSION:
            if 0 <= msg.seq < len(self.items):
                self.send(self._item_message(peer, msg.seq))
        elif kind == "MISSION_CLEAR_ALL":
            if mission_type == MISSION:
                self.items, self.current = [], 0
            self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mission_type)
        elif kind == "MISSION_SET_CURRENT" and 0 <= msg.seq < len(self.items):
            self.current = msg.seq
            self.send(self.current_message())

    def tick(self, now: float) -> None:
        """An upload's next request after a silence, and its end after RETRIES of them."""
        if self.upload and now - self.upload["asked"] > RETRY_S:
            if self.upload["retries"] >= RETRIES:
                peer, self.upload = self.upload["peer"], None
                self._ack(peer, mavlink.MAV_MISSION_OPERATION_CANCELLED, MISSION)
            else:
                self.upload["asked"], self.upload["retries"] = now, self.upload["retries"] + 1
                self._ask()

    def current_message(self):
        if not self.items:
            state = mavlink.MISSION_STATE_NO_MISSION
        else:
            done = self.current >= len(self.items)
            state = mavlink.MISSION_STATE_COMPLETE if done else mavlink.MISSION_STATE_ACTIVE
        return self.mav.mission_current_encode(min(self.current, max(len(self.items) - 1, 0)), len(self.items), state)

    def _waypoint(self, fields) -> tuple[int, Waypoint | None]:
        frame, command, x, y, z = fields[0], fields[1], fields[7], fields[8], fields[9]
        if command in (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND) and (x, y) == (0, 0):
            x = y = math.nan  # no position given: take off or land where the vehicle is
            fields = (*fields[:7], x, y, z)
        if command not in FLOWN:
            return mavlink.MAV_MISSION_UNSUPPORTED, None
        if command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return mavlink.MAV_MISSION_ACCEPTED, Waypoint(fields, np.full(3, math.nan))
        if frame not in AMSL_FRAMES + RELATIVE_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME, None
        if not all(math.isfinite(v) for v in (x, y, z)) and command != mavlink.MAV_CMD_NAV_TAKEOFF:
            return mavlink.MAV_MISSION_INVALID_PARAM5_X, None
        point = self.to_point(frame in RELATIVE_FRAMES, x, y, z)
        if point is None:
            return mavlink.MAV_MISSION_DENIED, None  # outside the arena (PX4: the geofence check)
        return mavlink.MAV_MISSION_ACCEPTED, Waypoint(fields, point)

    def _replace(self, items: list[Waypoint], peer, mission_type: int) -> None:
        if mission_type == MISSION:
            self.items, self.current = items, 0
        self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mission_type)

    def _ask(self) -> None:
        u = self.upload
        self.send(self.mav.mission_request_int_encode(*u["peer"], len(u["items"]), MISSION))

    def _ack(self, peer, result: int, mission_type: int) -> None:
        self.send(self.mav.mission_ack_encode(*peer, result, mission_type))

    def _item_message(self, peer, seq: int):
        frame, command, auto, p1, p2, p3, p4, x, y, z = self.items[seq].item
        scale = 1e7 if frame in AMSL_FRAMES + RELATIVE_FRAMES else 1.0
        xi, yi = (int(round(v * scale)) if math.isfinite(v) else 0 for v in (x, y))
        return self.mav.mission_item_int_encode(*peer, seq, frame, command, int(seq == self.current), auto, p1, p2,
                                                p3, p4, xi, yi, z, MISSION)  # fmt: skip


def enu_point(origin, position_limit: float, ground: float, relative: bool, lat: float, lon: float, alt: float,
              pad_amsl: float) -> np.ndarray | None:  # fmt: skip
    """An item's position in world ENU (NaN lat / lon kept as NaN: the item's horizontal position is where
    the vehicle is), or None outside the arena or below the pad."""
    amsl = alt + pad_amsl if relative else alt
    if math.isfinite(lat) and math.isfinite(lon):
        if not (abs(lat) <= 90 and abs(lon) <= 180):
            return None
        point = frames.world_vector_ned_to_enu(frames.geodetic_to_ned(origin, lat, lon, amsl))
    else:
        point = np.array([math.nan, math.nan, frames.world_vector_ned_to_enu([0, 0, origin[2] - amsl])[2]])
    finite = point[np.isfinite(point)]
    if not np.isfinite(point[2]) or np.linalg.norm(finite) >= position_limit or point[2] < ground:
        return None
    return point
