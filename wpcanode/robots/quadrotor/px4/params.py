"""PX4's parameter protocol on the simulated vehicle: PARAM_REQUEST_LIST, PARAM_REQUEST_READ (by name
or index) and PARAM_SET answered with PARAM_VALUE (name, value, type, count, index), as PX4 does.

Only parameters that are real settings of this vehicle are served, under PX4's names, and a set
changes the behaviour the name stands for (``Parameter.apply``). Integers travel as PX4 sends them:
MAV_PARAM_TYPE_INT32 with the integer's four bytes in the float field (bytewise encoding, what
MAVSDK and QGroundControl decode for a PX4 autopilot). A set of the wrong type, a non-finite value,
one out of range or of a value the vehicle does not implement is refused as PX4 refuses: the
current value is sent back unchanged, with a STATUSTEXT saying why. Written here rather than with
MAVSDK's param server plugin (a C++ server process beside ours, and a second MAVLink endpoint the
vehicle would have to share its system id with) or pymavlink's helpers (it has client side ones only)."""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

from .mavlink import mavlink

REAL32, INT32 = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32


def encode(value: float | int, kind: int) -> float:
    """The PARAM_VALUE float field for ``value``: a REAL32 as is, an INT32's bytes (bytewise)."""
    return float(value) if kind == REAL32 else struct.unpack("<f", struct.pack("<i", int(value)))[0]


def decode(field: float, kind: int) -> float | int:
    """The value a PARAM_SET float field carries (the inverse of encode)."""
    return field if kind == REAL32 else struct.unpack("<i", struct.pack("<f", field))[0]


@dataclass
class Parameter:
    name: str  # PX4's name (at most 16 characters)
    kind: int  # REAL32 or INT32
    low: float
    high: float
    get: Callable[[], float | int]
    apply: Callable[[float | int], None]  # the vehicle's behaviour set to the value
    allowed: tuple[int, ...] | None = None  # an INT32 enum: the values this vehicle implements

    def refusal(self, value: float | int) -> str | None:
        """Why ``value`` cannot be set (None: it can)."""
        if not (math.isfinite(value) and self.low <= value <= self.high):
            return f"{self.name}: {value:g} outside [{self.low:g}, {self.high:g}]"
        if self.allowed is not None and value not in self.allowed:
            return f"{self.name}: {value} not supported here (one of {', '.join(map(str, self.allowed))})"
        return None


class ParameterServer:
    """The vehicle's parameters in PX4's order (by name) and their protocol; ``send`` a MAVLink
    message out, ``event`` a STATUSTEXT."""

    def __init__(self, parameters: list[Parameter], mav, send: Callable, event: Callable):
        self.parameters = sorted(parameters, key=lambda p: p.name)
        self.by_name = {p.name: p for p in self.parameters}
        self.mav, self.send, self.event = mav, send, event

    def value(self, p: Parameter):
        index = self.parameters.index(p)
        return self.mav.param_value_encode(
            p.name.encode(), encode(p.get(), p.kind), p.kind, len(self.parameters), index
        )

    def handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            for p in self.parameters:
                self.send(self.value(p))
        elif kind == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                p = self.parameters[msg.param_index] if msg.param_index < len(self.parameters) else None
            else:
                p = self.by_name.get(_name(msg.param_id))
            if p is not None:  # PX4 answers an unknown name or index with nothing
                self.send(self.value(p))
        elif kind == "PARAM_SET":
            p = self.by_name.get(_name(msg.param_id))
            if p is None:
                return
            if msg.param_type != p.kind:
                self.event(f"param {p.name}: type {msg.param_type}, expected {p.kind}", mavlink.MAV_SEVERITY_ERROR)
            else:
                value = decode(msg.param_value, p.kind)
                why = p.refusal(value)
                if why is None:
                    p.apply(value)
                else:
                    self.event(f"param {why}", mavlink.MAV_SEVERITY_WARNING)
            self.send(self.value(p))  # the value now in effect: the new one, or the old one refused


def _name(field) -> str:
    """A param_id as pymavlink gives it (str, NUL-padded to 16)."""
    text = field.decode(errors="replace") if isinstance(field, bytes) else str(field)
    return text.split("\x00", 1)[0]
