"""A Motive (OptiTrack) NatNet server for tests, on loopback UDP (unicast).

It answers NAT_CONNECT with NAT_SERVERINFO (NatNet SDK ``sSender_Server``) and streams
NAT_FRAMEOFDATA at a steady rate to every client that connected or sent a keep-alive, as Motive
does in unicast mode. Its camera clock runs with a known offset and drift from ours.
"""

from __future__ import annotations

import selectors
import socket
import threading
import time

from hardware.natnet import protocol as nn

MULTICAST_GROUP = "239.255.42.99"


class MotiveEmulator:
    """Motive's NatNet server in unicast mode, on 127.0.0.1 at an ephemeral command port."""

    def __init__(
        self,
        rate_hz: float = 120.0,
        version: tuple[int, int, int, int] = (4, 1, 0, 0),
        clock_hz: int = 10_000_000,
        device_offset_s: float = -5000.0,  # host = device * (1 + drift) + offset
        drift: float = 20e-6,
        multicast_port: int | None = None,  # stream to 239.255.42.99:port (Motive's multicast mode)
    ) -> None:
        self.rate_hz = rate_hz
        self.multicast_port = multicast_port
        self.version = version
        self.clock_hz = clock_hz
        self.offset_s = device_offset_s
        self.drift = drift
        self.position_m = (0.1, 0.2, 0.3)
        self.orientation_xyzw = (0.0, 0.0, 0.0, 1.0)  # the rigid body's, as NatNet sends it
        self.tracked = True
        self.body_id = 1
        self.sending = True
        self.frames_sent = 0
        self.sent_log: list[tuple[int, float]] = []  # (frame number, host send time)
        self._frame_number = 0
        self._clients: set[tuple[str, int]] = set()
        self._lock = threading.Lock()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.setblocking(False)
        self._sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        self.port = self._sock.getsockname()[1]
        self._stop = threading.Event()
        self._inject: list[bytes] = []
        self._thread = threading.Thread(target=self._run, name="motive-emulator", daemon=True)
        self._thread.start()

    def device_s(self, host_s: float) -> float:
        return (host_s - self.offset_s) / (1.0 + self.drift)

    def restart(self) -> None:
        """Motive restarted: it forgets its clients and counts frames from 0 again."""
        with self._lock:
            self._clients.clear()
            self._frame_number = 0

    def inject(self, data: bytes) -> None:
        with self._lock:
            self._inject.append(data)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sock.close()

    def _frame(self, now: float) -> bytes:
        ticks = int(self.device_s(now) * self.clock_hz)
        rb = nn.RigidBody(self.body_id, self.position_m, self.orientation_xyzw, 0.0003, self.tracked)
        lm = nn.LabeledMarker((1 << 16) | 2, self.position_m, 0.014, 0x00 if self.tracked else 0x01, 0.0)
        frame = nn.FrameOfData(
            self._frame_number, (), (), (rb,), (), (lm,), 0, 0, self.device_s(now),
            ticks - int(0.004 * self.clock_hz), ticks - int(0.002 * self.clock_hz), ticks,
        )  # fmt: skip
        return nn.encode_frame(frame, self.version)

    def _send(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            self._sock.sendto(data, addr)
        except OSError:  # a client that went away
            with self._lock:
                self._clients.discard(addr)

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._sock, selectors.EVENT_READ)
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        info = nn.encode_server_info(
            nn.ServerInfo(
                "Motive",
                (3, 1, 0, 0),
                self.version,
                self.clock_hz,
                self.multicast_port or 1511,
                self.multicast_port is not None,
                "239.255.42.99" if self.multicast_port else "",
            )  # fmt: skip
        )
        while not self._stop.is_set():
            for _ in sel.select(max(0.0, next_t - time.monotonic())):
                while True:
                    try:
                        data, addr = self._sock.recvfrom(65536)
                    except (BlockingIOError, OSError):
                        break
                    try:
                        pkt = nn.decode_packet(data)
                    except nn.NatNetError:
                        continue
                    if pkt.message_id == nn.NAT_CONNECT:
                        with self._lock:
                            self._clients.add(addr)
                        self._send(info, addr)
                    elif pkt.message_id == nn.NAT_KEEPALIVE:
                        pass  # Motive keeps streaming to known clients; unknown ones must connect
            now = time.monotonic()
            if now < next_t:
                continue
            next_t += period
            if now - next_t > 0.1:  # fell far behind (machine busy): skip, do not burst
                next_t = now + period
            with self._lock:
                clients = list(self._clients)
                inject, self._inject = self._inject, []
            for data in inject:
                for c in clients:
                    self._send(data, c)
            if self.multicast_port is not None:
                clients = [(MULTICAST_GROUP, self.multicast_port)]
            if not self.sending or not clients:
                continue
            self._frame_number += 1
            frame = self._frame(now)
            for c in clients:
                self._send(frame, c)
            self.frames_sent += 1
            self.sent_log.append((self._frame_number, now))
        sel.close()


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port: int = s.getsockname()[1]
    s.close()
    return port


def _loopback_multicast_works() -> bool:
    port = _free_udp_port()
    r = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    w = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        r.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        r.bind(("", port))
        mreq = socket.inet_aton(MULTICAST_GROUP) + socket.inet_aton("127.0.0.1")
        r.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        r.settimeout(0.5)
        w.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        w.sendto(b"probe", (MULTICAST_GROUP, port))
        return r.recv(16) == b"probe"
    except OSError:
        return False
    finally:
        r.close()
        w.close()
