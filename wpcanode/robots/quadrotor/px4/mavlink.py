"""What the bridge (wpcanode fly) and the simulated vehicle (wpcanode vehicle) share on the wire:
a MAVLink 2 link over pymavlink (one lock for sending, a .tlog from message hooks, optional
signing, fault injection), PX4's mode encoding and the thrust map.

pymavlink has no internal locking: each side receives on one thread and sends under ``Link.lock``.
"""

from __future__ import annotations

import errno
import hashlib
import hmac
import os
import random
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink's mavutil is imported: MAVLink 2 framing
from pymavlink import mavutil  # noqa: E402

from ....core.config import UserError  # noqa: E402

mavlink = mavutil.mavlink

# PX4 custom_mode: main mode in bits 16..23, sub mode in bits 24..31 (px4_custom_mode.h).
PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6, "STABILIZED": 7}
PX4_AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}
MULTICOPTER_TYPES = {
    mavlink.MAV_TYPE_QUADROTOR,
    mavlink.MAV_TYPE_HEXAROTOR,
    mavlink.MAV_TYPE_OCTOROTOR,
    mavlink.MAV_TYPE_TRICOPTER,
}
ONBOARD_COMPONENT = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
ATTITUDE_TARGET_BODY_RATES = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE  # 128: rates + thrust, attitude ignored


class LinkError(UserError):
    """A one-line reason the link or its peer cannot be used."""


def px4_mode(main: str, sub: str | None = None) -> int:
    return (PX4_MAIN[main] << 16) | ((PX4_AUTO_SUB[sub] if sub else 0) << 24)


def px4_mode_name(custom_mode: int) -> str:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = next((k for k, v in PX4_MAIN.items() if v == main), f"main{main}")
    if name == "AUTO":
        name += "." + next((k for k, v in PX4_AUTO_SUB.items() if v == sub), f"sub{sub}")
    return name


def is_offboard(custom_mode: int) -> bool:
    return (custom_mode >> 16) & 0xFF == PX4_MAIN["OFFBOARD"]


@dataclass(frozen=True)
class ThrustMap:
    """Physical total thrust (N) <-> PX4's normalised thrust 0..1, linear through ``max_thrust`` (N,
    the thrust at a normalised 1). For a real vehicle: max_thrust = m g / MPC_THR_HOVER. The bridge
    maps one way, the simulated vehicle the other."""

    max_thrust: float

    def __post_init__(self):
        if not self.max_thrust > 0:
            raise LinkError(f"max_thrust = {self.max_thrust}: expected a positive thrust in N")

    def normalised(self, thrust_n: float) -> float:
        return float(min(max(thrust_n / self.max_thrust, 0.0), 1.0))

    def newtons(self, normalised: float) -> float:
        return float(min(max(normalised, 0.0), 1.0)) * self.max_thrust


class Tlog:
    """A .tlog (what pymavlink's mavlogfile and MAVExplorer read: per message a big-endian uint64
    of microseconds since the epoch, then the raw packet) of everything sent and received. Written
    to NAME.part and renamed on close, so a finished log is never half-written."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.partial = self.path.with_name(self.path.name + ".part")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fh = open(self.partial, "wb")
        self.lock = threading.Lock()
        self.count = 0

    def record(self, msg) -> None:
        if msg.get_type() == "BAD_DATA":
            return
        with self.lock:
            if self.fh.closed:
                return
            self.fh.write(struct.pack(">Q", int(time.time() * 1e6)) + bytes(msg.get_msgbuf()))
            self.count += 1

    def close(self) -> None:
        """Finish the log; a log that recorded nothing is removed, not left as an empty file."""
        with self.lock:
            if not self.fh.closed:
                self.fh.close()
                if self.count:
                    os.replace(self.partial, self.path)
                else:
                    self.partial.unlink(missing_ok=True)


@dataclass(frozen=True)
class Faults:
    """Fault injection on one side of a link: each packet in or out dropped with probability
    ``drop``; outgoing packets delayed by ``latency`` s (the owner calls Link.flush)."""

    drop: float = 0.0
    latency: float = 0.0
    seed: int = 0

    def __post_init__(self):
        if not 0.0 <= self.drop < 1.0:
            raise LinkError(f"drop = {self.drop}: expected a probability in [0, 1)")
        if self.latency < 0:
            raise LinkError(f"latency = {self.latency}: expected seconds >= 0")


def signing_key(text: str | None) -> bytes | None:
    if text is None:
        return None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise LinkError("--signing-key: expected 64 hex digits (a 32-byte MAVLink 2 secret key)")
    return key


def _verified_signature(mav, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
    """MAVLink 2 signature check in the specification's order: the signature first, then the
    stream's timestamp (newer than the last verified one; a new stream at most one minute behind
    our clock), recorded only for a packet that verified. pymavlink 2.4.50's ``check_signature``
    records the timestamp before checking the signature, so one forged packet with a far-future
    timestamp and the real peer's ids makes it reject every later genuine packet (docs/mavlink.md)."""
    s = mav.signing
    digest = hashlib.sha256(s.secret_key + bytes(msgbuf[:-6])).digest()[:6]
    if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
        return False
    low, high = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
    timestamp, stream = low + (high << 32), (msgbuf[-13], src_system, src_component)
    last = s.stream_timestamps.get(stream)
    if (last is not None and timestamp <= last) or (last is None and timestamp + 6_000_000 < s.timestamp):
        return False  # a replay, or a new stream more than a minute old (units of 10 us)
    s.stream_timestamps[stream] = timestamp
    s.timestamp = max(s.timestamp, timestamp)
    return True


def _address(url: str) -> tuple[str, int]:
    host, _, port = url.partition(":")[2].rpartition(":")
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not host or not 1 <= number <= 65535:
        raise LinkError(f"--connect {url!r}: expected HOST:PORT with a port from 1 to 65535")
    return host, number


class Link:
    """One pymavlink connection (``url`` as mavutil takes it: udpin:HOST:PORT binds, udpout:HOST:PORT
    sends first, tcp:HOST:PORT connects) with our system/component ids. On UDP, ``lock_peer`` pins
    the link to the address of the last datagram received: from then on only that address is heard
    and answered (pymavlink alone sends to every address that ever sent a packet)."""

    def __init__(
        self,
        url: str,
        system: int,
        component: int,
        tlog: str | Path | None = None,
        key: bytes | None = None,
        faults: Faults | None = None,
    ):
        if not (
            url.startswith("udpin:") or url.startswith("udpout:") or url.startswith("udp:") or url.startswith("tcp:")
        ):
            raise LinkError(f"--connect {url!r}: expected udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT")
        _address(url)
        try:
            self.conn = mavutil.mavlink_connection(
                url, source_system=system, source_component=component, dialect="common"
            )
        except (OSError, OverflowError) as err:
            raise LinkError(f"--connect {url!r}: {getattr(err, 'strerror', None) or err}") from None
        self.url, self.faults = url, faults or Faults()
        self.peer_address, self.last_address, self.foreign_datagrams = None, None, 0
        if isinstance(self.conn, mavutil.mavudp):
            self.conn.recv = self._udp_recv
        self.lock = threading.Lock()
        self.rng = random.Random(self.faults.seed)
        self._delayed: deque = deque()  # (release time, message); one latency for all, so FIFO order is release order
        self.tlog = Tlog(tlog) if tlog else None
        if self.tlog:  # what was really sent and received: after the fault model's drops and delays
            self.conn.mav.set_send_callback(self.tlog.record)
        if key:
            # Signed outgoing; unsigned incoming refused.
            self.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda *_: False)
            self.conn.mav.check_signature = lambda buf, system, component: _verified_signature(
                self.conn.mav, buf, system, component
            )

    def _udp_recv(self, n=None):
        """mavudp.recv with the peer lock: one datagram, or "" (none waiting, or not from the peer)."""
        conn = self.conn
        try:
            data, address = conn.port.recvfrom(mavutil.UDP_MAX_PACKET_LEN)
        except OSError as err:
            if err.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                return ""
            raise
        if self.peer_address is not None and address != self.peer_address:
            self.foreign_datagrams += 1
            return ""
        self.last_address = address
        if conn.udp_server and self.peer_address is None:
            conn.clients.add(address)
            conn.clients_last_alive[address] = time.time()
        return data

    def lock_peer(self) -> None:
        """Hear and answer only the sender of the last datagram from now on (UDP; TCP is one peer already)."""
        if isinstance(self.conn, mavutil.mavudp) and self.last_address is not None:
            with self.lock:
                self.peer_address = self.last_address
                if self.conn.udp_server:
                    self.conn.clients = {self.peer_address}
                    self.conn.clients_last_alive = {self.peer_address: time.time()}

    @property
    def mav(self):
        return self.conn.mav

    def set_ids(self, system: int, component: int) -> None:
        with self.lock:
            self.conn.mav.srcSystem, self.conn.mav.srcComponent = system, component

    def send(self, msg) -> None:
        """Send an encoded message (``link.mav.NAME_encode(...)``), subject to the fault model."""
        if self.faults.drop and self.rng.random() < self.faults.drop:
            return
        if self.faults.latency:
            with self.lock:
                self._delayed.append((time.monotonic() + self.faults.latency, msg))
            return
        with self.lock:
            self.conn.mav.send(msg)

    def flush(self) -> None:
        """Send the delayed packets that are due."""
        now = time.monotonic()
        with self.lock:
            while self._delayed and self._delayed[0][0] <= now:
                self.conn.mav.send(self._delayed.popleft()[1])

    def recv(self, timeout: float = 0.0):
        """The next valid message (None after ``timeout`` s, or at once for 0), subject to the fault model."""
        deadline = time.monotonic() + timeout
        while True:
            msg = self.conn.recv_match(
                blocking=timeout > 0, timeout=max(deadline - time.monotonic(), 0.0) if timeout > 0 else None
            )
            if msg is None:
                return None
            if msg.get_type() != "BAD_DATA" and not (self.faults.drop and self.rng.random() < self.faults.drop):
                if self.tlog:
                    self.tlog.record(msg)
                return msg

    def close(self) -> None:
        self.flush()
        self.conn.close()
        if self.tlog:
            self.tlog.close()
