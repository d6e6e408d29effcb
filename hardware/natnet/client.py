"""OptiTrack Motive's NatNet stream as a MarkerSource.

Paper 000, Sec. II-c ("Motion tracking and synchronisation"): the WidowX's serial feedback was
too jittery to time the calibration trajectory (> 300 ms variability), so the gripper's end point
was tracked with OptiTrack and the two streams matched at every time step. Here that matching is
the one host clock: every frame stamped on arrival, the camera clock fitted onto it.

The port layer over ``hardware.natnet.protocol``: a command socket that sends NAT_CONNECT to
Motive's command port (1510 by default) and gets NAT_SERVERINFO back (the NatNet version the
frames are packed in and the high-resolution clock frequency of the camera stamps); frames of
data arrive on the same socket in unicast mode (the client sends NAT_KEEPALIVE so that Motive
keeps sending) or on a socket joined to the multicast group (239.255.42.99:1511 by default).

Each frame is stamped on the host clock on arrival. The frame's own time (its transmit stamp,
ticks / HighResClockFrequency, or the frame timestamp when the server sends no ticks) is paired
with the arrival in a ``ClockAligner``: its offset and drift, and the spread of arrivals above
the envelope, are in ``status().extra``, with Motive's own latency (transmit - camera
mid-exposure). With ``stamp="exposure"`` a sample is stamped at the cameras' mid-exposure on our
clock instead (the fit of the transmit stamp, minus that latency; never after the arrival).

Positions: Motive sends metres in its own frame (y up by default, Motive's streaming settings
"Up Axis"); the sample is ``rotation @ p_m * 100 + offset_cm`` in our world frame
(``backend.types``: z up, y towards the participant). The default rotation takes Motive's y-up
frame to a z-up one (x stays, Motive's y becomes our z, Motive's z becomes our -y); a lab sets
both from its calibration square. An untracked body (params bit 0 clear) or a missing one gives
an invalid sample.

``NatNetStream`` is the client itself; ``NatNetMarker`` here and ``hardware.natnet.head``
(the head pose) are what each makes of a frame.
"""

from __future__ import annotations

import contextlib
import logging
import math
import selectors
import socket
import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Generic, Literal, TypeVar

from pydantic import BaseModel, Field, field_validator

from backend.clock import Clock, MonotonicClock
from backend.errors import DeviceError
from backend.types import DeviceHealth, DeviceStatus, MarkerSample, Vec3
from hardware.clock_sync import ClockAligner
from hardware.natnet import protocol as nn

log = logging.getLogger(__name__)

# Motive y-up -> world z-up: world = (x_m, -z_m, y_m).
_Y_UP_TO_Z_UP = (1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0)


def check_rotation(v: list[float], name: str) -> list[float]:
    """``v`` as a row-major 3x3 orthonormal matrix; ValueError saying what is wrong otherwise."""
    if len(v) != 9 or not all(math.isfinite(x) for x in v):
        raise ValueError(f"{name} needs 9 finite numbers (a 3x3 matrix, row by row)")
    rows = [v[0:3], v[3:6], v[6:9]]
    for i in range(3):
        for j in range(3):
            dot = sum(rows[i][k] * rows[j][k] for k in range(3))
            if abs(dot - (1.0 if i == j else 0.0)) > 1e-3:
                raise ValueError(f"{name} is not orthonormal (its rows must be unit length and perpendicular)")
    return v


class StreamOptions(BaseModel):
    """What every NatNet driver shares: where Motive is, its frame, its timing."""

    server_address: str = Field("127.0.0.1", description="IP address of the computer running Motive.")
    command_port: int = Field(
        1510, ge=1, le=65535, description="Motive's NatNet command port (Streaming pane)."
    )
    local_address: str = Field(
        "0.0.0.0", description="This computer's interface towards Motive (for multicast: its IP address)."
    )
    multicast: bool = Field(
        False, description="Motive streams multicast (Streaming pane: Transmission Type)."
    )
    multicast_group: str = Field("239.255.42.99", description="Motive's multicast group (Streaming pane).")
    data_port: int = Field(1511, ge=1, le=65535, description="Motive's data port (multicast only).")
    nominal_rate_hz: float = Field(120.0, gt=0, description="Motive's camera frame rate [Hz].")
    rotation: list[float] = Field(
        default_factory=lambda: list(_Y_UP_TO_Z_UP),
        description="Motive frame -> world frame rotation, 9 numbers row by row (default: Motive's y up -> our z up).",
    )
    offset_cm: list[float] = Field(
        default_factory=lambda: [0.0, 0.0, 0.0],
        description="Position of Motive's origin in the world frame [cm] (added after the rotation).",
    )
    silence_timeout_s: float = Field(
        0.5, gt=0, description="No frame for this long: the stream is lost and the driver reconnects."
    )
    connect_timeout_s: float = Field(2.0, gt=0, description="How long to wait for Motive's server info.")
    stamp: Literal["arrival", "exposure"] = Field(
        "arrival",
        description="Sample time: its arrival here, or the cameras' mid-exposure mapped onto our clock "
        "(the frame's own ticks through the clock fit; earlier by Motive's processing latency).",
    )

    @field_validator("rotation")
    @classmethod
    def _rotation_ok(cls, v: list[float]) -> list[float]:
        return check_rotation(v, "rotation")

    @field_validator("offset_cm")
    @classmethod
    def _offset_ok(cls, v: list[float]) -> list[float]:
        if len(v) != 3 or not all(math.isfinite(x) for x in v):
            raise ValueError("offset_cm needs 3 finite numbers")
        return v


class Options(StreamOptions):
    rigid_body_id: int | None = Field(
        1, description="Streaming ID of the rigid body on the arm's end point (leave empty to use a marker)."
    )
    labeled_marker_id: int | None = Field(
        None,
        description="ID of a labelled marker to use instead of a rigid body (model id << 16 | marker id).",
    )


def to_world_cm(
    p_m: tuple[float, float, float], rotation: Sequence[float], offset_cm: Sequence[float]
) -> Vec3:
    """Motive metres -> world centimetres through ``rotation`` (row-major 3x3) and ``offset_cm``."""
    r = rotation
    x, y, z = p_m
    return Vec3(
        100.0 * (r[0] * x + r[1] * y + r[2] * z) + offset_cm[0],
        100.0 * (r[3] * x + r[4] * y + r[5] * z) + offset_cm[1],
        100.0 * (r[6] * x + r[7] * y + r[8] * z) + offset_cm[2],
    )


S = TypeVar("S")
Opt = TypeVar("Opt", bound=StreamOptions)


class NatNetStream(Generic[Opt, S]):
    """A NatNet client: the command socket and handshake, the reader thread, frame numbering,
    the clock fit and the stream's health. A subclass turns each frame into its sample
    (``_sample``) and says what it tracks (``_target``). Not opened by the constructor; ``open``
    raises DeviceError."""

    kind = "OptiTrack NatNet"
    # Said when frames come but the tracked thing is not in them.
    untracked_hint = "is it in view of the cameras?"

    def __init__(self, options: Opt, clock: Clock | None = None, name: str = "natnet-optitrack") -> None:
        self.name = name
        self.options = options
        self.nominal_rate_hz = options.nominal_rate_hz
        self._clock = clock or MonotonicClock()
        self._lock = threading.Lock()
        self._buf: deque[S] = deque(maxlen=max(64, int(options.nominal_rate_hz * 10)))
        self._arrivals: deque[float] = deque(maxlen=max(16, int(options.nominal_rate_hz * 2)))
        self._aligner = ClockAligner(window=2000, min_pairs=20, refit_every=50)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cmd: socket.socket | None = None
        self._data: socket.socket | None = None
        self._server: nn.ServerInfo | None = None
        self._open = False
        self._lost = False
        self._fault = ""
        self._last_frame_s: float | None = None
        self._last_t = -math.inf
        self._frames = 0
        self._bad_packets = 0
        self._untracked = 0
        self._reconnects = 0
        self._last_error = ""
        self._latency_s = math.nan
        self._last_frame_number: int | None = None
        self._dropped_frames = 0
        self._last_untracked_s: float | None = None
        self._last_device_s = math.nan

    # -- lifecycle ---------------------------------------------------------------------------
    def open(self) -> None:
        if self._open:
            return
        o = self.options
        self._cmd = self._make_command_socket()
        if o.multicast:
            self._data = self._make_multicast_socket()
        try:
            info = self._handshake(o.connect_timeout_s)
        except DeviceError:
            self._close_sockets()
            raise
        self._server = info
        self._aligner.reset()
        self._last_frame_s = self._clock.now()  # the silence clock starts at the handshake
        self._lost = False
        self._fault = ""
        self._stop.clear()
        self._open = True
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-rx", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._thread = None
        self._close_sockets()
        self._open = False
        with self._lock:
            self._buf.clear()

    def poll(self) -> list[S]:
        with self._lock:
            out = list(self._buf)
            self._buf.clear()
        return out

    def _target(self) -> str:
        raise NotImplementedError

    def _sample(self, frame: nn.FrameOfData, t: float) -> tuple[S, bool]:
        """The sample of ``frame`` stamped ``t``, and whether what is tracked was in it (an
        invalid sample is still delivered, and counted as untracked)."""
        raise NotImplementedError

    def status(self) -> DeviceStatus:
        o = self.options
        target = self._target()
        extra: dict[str, float] = {
            "frames": float(self._frames),
            "bad_packets": float(self._bad_packets),
            "untracked": float(self._untracked),
            "dropped_frames": float(self._dropped_frames),
            "reconnects": float(self._reconnects),
        }
        fit = self._aligner.fit
        if fit is not None and math.isfinite(self._last_device_s):
            # host - device clock at the newest frame (ClockFit's offset_s is at device time 0).
            extra.update(
                clock_offset_s=fit.to_host(self._last_device_s) - self._last_device_s,
                clock_drift_ppm=fit.drift_ppm,
                clock_jitter_s=fit.jitter_s,
            )
        if math.isfinite(self._latency_s):
            extra["software_latency_s"] = self._latency_s
        if not self._open:
            return DeviceStatus(self.name, self.kind, DeviceHealth.DISCONNECTED, 0.0, "closed", extra)
        server = self._server
        where = f"{o.server_address}:{o.command_port}"
        if self._fault:
            return DeviceStatus(self.name, self.kind, DeviceHealth.FAULT, self._rate(), self._fault, extra)
        if self._lost:
            detail = (
                f"no frames from Motive at {where} for over {o.silence_timeout_s:.1f} s; reconnecting. "
                "Check that Motive is running with streaming on and that the network cable is in."
            )
            return DeviceStatus(self.name, self.kind, DeviceHealth.DEGRADED, self._rate(), detail, extra)
        version = ".".join(str(v) for v in server.natnet_version) if server else "?"
        detail = f"{server.app_name if server else 'Motive'} at {where}, NatNet {version}, {target}"
        if self._untracked and self._recent_untracked():
            detail += f" (not tracked: {self.untracked_hint})"
        return DeviceStatus(self.name, self.kind, DeviceHealth.OK, self._rate(), detail, extra)

    # -- sockets -----------------------------------------------------------------------------
    def _make_command_socket(self) -> socket.socket:
        o = self.options
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        try:
            s.bind((o.local_address, 0))
        except OSError as exc:
            s.close()
            raise DeviceError(
                f"natnet: cannot bind a UDP socket on {o.local_address!r} ({exc}); check the local address"
            ) from exc
        with contextlib.suppress(OSError):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.setblocking(False)
        return s

    def _make_multicast_socket(self) -> socket.socket:
        o = self.options
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("", o.data_port))
            iface = "0.0.0.0" if o.local_address in ("", "0.0.0.0") else o.local_address
            mreq = socket.inet_aton(o.multicast_group) + socket.inet_aton(iface)
            s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        except OSError as exc:
            s.close()
            raise DeviceError(
                f"natnet: cannot join multicast group {o.multicast_group}:{o.data_port} ({exc}); check the "
                "local address (this computer's IP on Motive's network) or switch Motive to unicast"
            ) from exc
        s.setblocking(False)
        return s

    def _close_sockets(self) -> None:
        for s in (self._cmd, self._data):
            if s is not None:
                with contextlib.suppress(OSError):
                    s.close()
        self._cmd = self._data = None

    def _send(self, data: bytes) -> None:
        s = self._cmd
        if s is None:
            return
        try:
            s.sendto(data, (self.options.server_address, self.options.command_port))
        except OSError as exc:  # unreachable host, no route: we keep trying while reconnecting
            self._last_error = str(exc)

    def _handshake(self, timeout_s: float) -> nn.ServerInfo:
        assert self._cmd is not None
        o = self.options
        deadline = time.monotonic() + timeout_s
        next_send = 0.0
        while True:
            now = time.monotonic()
            if now >= deadline:
                raise DeviceError(
                    f"natnet: no answer from Motive at {o.server_address}:{o.command_port} within {timeout_s:.1f} s. "
                    "Check that Motive runs there with streaming on (Streaming pane: Enable), that the address "
                    "and command port match its Streaming pane, and that no firewall blocks UDP."
                )
            if now >= next_send:
                self._send(nn.encode_connect())
                next_send = now + 0.25
            sel = selectors.DefaultSelector()
            sel.register(self._cmd, selectors.EVENT_READ)
            ready = sel.select(min(0.05, max(0.0, deadline - now)))
            sel.close()
            if not ready:
                continue
            try:
                data = self._cmd.recv(65536)
            except OSError as exc:  # ICMP port unreachable on loopback: nobody listens yet
                self._last_error = str(exc)
                continue
            try:
                pkt = nn.decode_packet(data)
                if pkt.message_id == nn.NAT_SERVERINFO:
                    info = nn.decode_server_info(pkt.payload)
                    if info.natnet_version[0] < 3:
                        raise DeviceError(
                            f"natnet: Motive streams NatNet {'.'.join(map(str, info.natnet_version))}; this "
                            "driver needs 3.0 or later (Motive 2.0+)"
                        )
                    return info
            except nn.NatNetError as exc:
                self._bad_packets += 1
                self._last_error = str(exc)

    # -- reader thread -----------------------------------------------------------------------
    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        for s in (self._cmd, self._data):
            if s is not None:
                sel.register(s, selectors.EVENT_READ)
        next_keepalive = 0.0
        next_connect = 0.0
        try:
            while not self._stop.is_set():
                for key, _ in sel.select(0.02):
                    sock: socket.socket = key.fileobj  # type: ignore[assignment]
                    while True:
                        try:
                            data = sock.recv(65536)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError as exc:  # e.g. ICMP unreachable while Motive is down
                            self._last_error = str(exc)
                            break
                        self._on_datagram(data, self._clock.now())
                now = time.monotonic()
                t_host = self._clock.now()
                last = self._last_frame_s
                if last is not None and t_host - last > self.options.silence_timeout_s:
                    if not self._lost:
                        self._lost = True
                        log.warning("%s: no frames for %.1f s; reconnecting", self.name, t_host - last)
                    if now >= next_connect:  # Motive may have restarted: ask again
                        self._send(nn.encode_connect())
                        next_connect = now + 0.25
                if not self.options.multicast and now >= next_keepalive:
                    self._send(nn.encode_keepalive())
                    next_keepalive = now + 1.0
        except Exception as exc:  # never die silently: say so in status
            log.exception("%s: reader failed", self.name)
            self._fault = f"the NatNet reader stopped ({exc}); close and reopen the device"
        finally:
            sel.close()

    def _on_datagram(self, data: bytes, t: float) -> None:
        try:
            pkt = nn.decode_packet(data)
            if pkt.message_id == nn.NAT_SERVERINFO:
                self._server = nn.decode_server_info(pkt.payload)
                return
            if pkt.message_id != nn.NAT_FRAMEOFDATA:
                return
            server = self._server
            version = server.natnet_version if server else (4, 1, 0, 0)
            frame = nn.decode_frame(pkt.payload, version)
        except nn.NatNetError as exc:
            self._bad_packets += 1
            self._last_error = str(exc)
            log.debug("%s: bad packet: %s", self.name, exc)
            return
        self._on_frame(frame, t)

    def _on_frame(self, frame: nn.FrameOfData, t: float) -> None:
        o = self.options
        if self._lost:
            self._lost = False
            self._reconnects += 1
            self._aligner.reset()  # Motive may have restarted its clock
            self._last_frame_number = None
            log.info("%s: frames are back", self.name)
        if self._last_frame_number is not None:
            gap = frame.frame_number - self._last_frame_number
            if gap > 1:
                self._dropped_frames += gap - 1
            elif gap <= 0:  # a late duplicate, or Motive restarted its frame count
                if gap == 0:
                    return
                self._aligner.reset()
        self._last_frame_number = frame.frame_number
        self._last_frame_s = t
        self._frames += 1
        # The transmit stamp is the server-clock time closest to our arrival (only the network
        # delay in between), so it is what the aligner fits; the exposure is that many ticks before.
        freq = self._server.high_res_clock_hz if self._server else 0
        exposure_before_s = 0.0
        if freq > 0 and frame.stamp_transmit > 0:
            device_s = frame.stamp_transmit / freq
            if 0 < frame.stamp_mid_exposure <= frame.stamp_transmit:
                exposure_before_s = (frame.stamp_transmit - frame.stamp_mid_exposure) / freq
                self._latency_s = exposure_before_s
        else:
            device_s = frame.timestamp_s
        self._aligner.observe(device_s, t)
        self._last_device_s = device_s
        arrival = t
        if o.stamp == "exposure" and self._aligner.fit is not None:
            t = min(self._aligner.to_host(device_s) - exposure_before_s, arrival)
        if t <= self._last_t:
            t = self._last_t + 1e-9
        self._last_t = t
        sample, valid = self._sample(frame, t)
        if not valid:
            self._untracked += 1
            self._last_untracked_s = arrival
        with self._lock:
            self._buf.append(sample)
            self._arrivals.append(arrival)

    def _recent_untracked(self) -> bool:
        last = self._last_untracked_s
        return last is not None and self._clock.now() - last < 1.0

    def _rate(self) -> float:
        with self._lock:
            a = list(self._arrivals)
        if len(a) < 2:
            return 0.0
        now = self._clock.now()
        if now - a[-1] > self.options.silence_timeout_s:
            return 0.0
        return (len(a) - 1) / (a[-1] - a[0]) if a[-1] > a[0] else 0.0


class NatNetMarker(NatNetStream[Options, MarkerSample]):
    """MarkerSource over NatNet: a rigid body's position or a labelled marker's."""

    kind = "marker (OptiTrack NatNet)"
    untracked_hint = "is the marker in view of the cameras?"

    def __init__(self, options: Options, clock: Clock | None = None, name: str = "natnet-optitrack") -> None:
        if options.rigid_body_id is None and options.labeled_marker_id is None:
            raise DeviceError(
                "natnet: choose the calibration marker: a rigid body id or a labelled marker id"
            )
        super().__init__(options, clock, name)

    def _target(self) -> str:
        o = self.options
        return f"rigid body {o.rigid_body_id}" if o.rigid_body_id is not None else f"marker {o.labeled_marker_id}"

    def _sample(self, frame: nn.FrameOfData, t: float) -> tuple[MarkerSample, bool]:
        o = self.options
        valid = False
        p: tuple[float, float, float] | None = None
        if o.rigid_body_id is not None:
            rb = frame.rigid_body(o.rigid_body_id)
            if rb is not None and rb.tracking_valid:
                valid, p = True, rb.position_m
        else:
            assert o.labeled_marker_id is not None
            m = frame.labeled_marker(o.labeled_marker_id)
            if m is not None and not m.occluded:
                valid, p = True, m.position_m
        if valid and p is not None and all(math.isfinite(v) for v in p):
            return MarkerSample(t, to_world_cm(p, o.rotation, o.offset_cm), True), True
        return MarkerSample(t, Vec3(math.nan, math.nan, math.nan), False), False


def create(options: Options, clock: Clock) -> NatNetMarker:
    return NatNetMarker(options, clock)


def probe() -> str | None:
    return None
