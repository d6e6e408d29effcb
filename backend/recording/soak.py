"""Real-time producers for soak tests and the ingest benchmark, and a CLI to run them.

``python -m backend.recording.soak DIR [--seconds S]`` records 1 kHz binocular gaze and
2 kHz x 3-channel EMG (blocks of 20 every 10 ms, as a USB amplifier delivers them) in
real time into DIR until it is killed or S seconds have passed. Every value is a
deterministic function of the sample's index (``gaze_row``, ``emg_block``), so a reader
can check the content of what survived; ``t_s`` is ``time.monotonic()`` minus the origin
the CLI prints as its first line (JSON), so a parent process can relate samples to the
moment it killed the child (CLOCK_MONOTONIC is system-wide).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from array import array
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.recording.writer import Recording, StreamWriter

EMG_CHANNELS = ("biceps", "triceps", "deltoid")


def gaze_row(i: int, t_s: float) -> tuple[Any, ...]:
    """The soak's gaze sample ``i`` (values exact in float64)."""
    return (
        t_s,
        float(i),
        i * 0.5,
        (i % 97) * 0.25,
        i % 11 != 0,
        (i % 5) * 0.25,
        -float(i),
        i * 0.25,
        (i % 89) * 0.5,
        i % 13 != 0,
        (i % 3) * 0.5,
    )


def gaze_columns(n: int) -> dict[str, NDArray[Any]]:
    """The expected gaze columns (all but t_s) for samples 0..n-1, for checking a read-back."""
    i = np.arange(n, dtype=np.int64)
    return {
        "left_x_px": i.astype(np.float64),
        "left_y_px": i * 0.5,
        "left_diameter_px": (i % 97) * 0.25,
        "left_valid": i % 11 != 0,
        "left_confidence": (i % 5) * 0.25,
        "right_x_px": -i.astype(np.float64),
        "right_y_px": i * 0.25,
        "right_diameter_px": (i % 89) * 0.5,
        "right_valid": i % 13 != 0,
        "right_confidence": (i % 3) * 0.5,
    }


def emg_values(start: int, n: int, channel: int) -> NDArray[np.float32]:
    """EMG samples start..start+n-1 of ``channel``: multiples of 1/64 below 128 (exact in float32)."""
    j = np.arange(start, start + n, dtype=np.int64)
    return (((j * (channel + 1) + channel) % 8192) / 64.0).astype(np.float32)


def emg_block(start: int, n: int, t0_s: float, rate_hz: float, channels: Sequence[str]) -> dict[str, Any]:
    block: dict[str, Any] = {"t_s": t0_s + np.arange(start, start + n, dtype=np.float64) / rate_hz}
    for c, name in enumerate(channels):
        block[name] = emg_values(start, n, c)
    return block


class Producer(threading.Thread):
    """Delivers ``units`` (samples or blocks) at ``rate_hz`` in real time; records lateness and append latency."""

    def __init__(self, name: str, rate_hz: float, origin_s: float, duration_s: float | None) -> None:
        super().__init__(name=name, daemon=True)
        self.rate_hz = rate_hz
        self.origin_s = origin_s
        self.duration_s = duration_s
        self.stop_event = threading.Event()
        self.sent = 0  # units
        self.max_lateness_s = 0.0
        self.append_ns = array("q")
        self.error: BaseException | None = None
        self.due_shift = 0  # unit k is due at (k + due_shift) / rate_hz

    def make(self, k: int, t_s: float) -> Any:
        """Unit ``k`` as the device hands it over (not timed)."""
        raise NotImplementedError

    def deliver(self, payload: Any) -> None:
        """Append it (timed: what a device loop pays per unit)."""
        raise NotImplementedError

    def run(self) -> None:
        period = 1.0 / self.rate_hz
        units = None if self.duration_s is None else round(self.duration_s * self.rate_hz)
        k = 0
        try:
            while not self.stop_event.is_set():
                if units is not None and k >= units:
                    break
                due = (k + self.due_shift) * period
                now = time.monotonic() - self.origin_s
                if now < due:
                    time.sleep(due - now)  # no spinning: it would starve the other threads of the GIL
                    continue
                self.max_lateness_s = max(self.max_lateness_s, now - due)
                payload = self.make(k, now)
                t0 = time.perf_counter_ns()
                self.deliver(payload)
                self.append_ns.append(time.perf_counter_ns() - t0)
                k += 1
                self.sent = k
        except BaseException as exc:  # reported by the caller
            self.error = exc


class GazeProducer(Producer):
    def __init__(
        self, writer: StreamWriter, rate_hz: float, origin_s: float, duration_s: float | None = None
    ) -> None:
        super().__init__("soak-gaze", rate_hz, origin_s, duration_s)
        self.writer = writer

    def make(self, k: int, t_s: float) -> tuple[Any, ...]:
        return gaze_row(k, t_s)

    def deliver(self, payload: tuple[Any, ...]) -> None:
        self.writer.append(payload)

    @property
    def samples(self) -> int:
        return self.sent


class EmgProducer(Producer):
    """Blocks of ``block`` samples every ``block / rate_hz`` s, stamped on the amplifier's own clock."""

    def __init__(
        self,
        writer: StreamWriter,
        rate_hz: float,
        block: int,
        channels: Sequence[str],
        origin_s: float,
        duration_s: float | None = None,
    ) -> None:
        super().__init__("soak-emg", rate_hz / block, origin_s, duration_s)
        self.writer = writer
        self.sample_rate_hz = rate_hz
        self.block = block
        self.channels = tuple(channels)
        self.due_shift = 1  # a block is delivered once its last sample was acquired

    def make(self, k: int, t_s: float) -> dict[str, Any]:
        # Block k holds samples k*block .. (k+1)*block-1; it is due when its last sample is.
        return emg_block(k * self.block, self.block, 0.0, self.sample_rate_hz, self.channels)

    def deliver(self, payload: dict[str, Any]) -> None:
        self.writer.append_columns(payload)

    @property
    def samples(self) -> int:
        return self.sent * self.block


def open_soak_streams(
    recording: Recording, gaze_hz: float, emg_hz: float, channels: Sequence[str]
) -> tuple[StreamWriter, StreamWriter]:
    gaze = recording.open_stream("gaze_binocular", rate_hz=gaze_hz, device="soak: synthetic binocular gaze")
    emg = recording.open_stream(
        "emg", rate_hz=emg_hz, channels=list(channels), unit="mV", device="soak: synthetic EMG"
    )
    return gaze, emg


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m backend.recording.soak", description=__doc__.split("\n\n")[0])
    p.add_argument("directory", type=Path)
    p.add_argument("--seconds", type=float, default=None, help="stop after this long (default: until killed)")
    p.add_argument("--gaze-hz", type=float, default=1000.0)
    p.add_argument("--emg-hz", type=float, default=2000.0)
    p.add_argument("--emg-block", type=int, default=20)
    args = p.parse_args(argv)
    origin = time.monotonic()
    with Recording(args.directory, t0_unix_s=time.time()) as rec:
        gaze_w, emg_w = open_soak_streams(rec, args.gaze_hz, args.emg_hz, EMG_CHANNELS)
        gaze = GazeProducer(gaze_w, args.gaze_hz, origin, args.seconds)
        emg = EmgProducer(emg_w, args.emg_hz, args.emg_block, EMG_CHANNELS, origin, args.seconds)
        sys.stdout.write(json.dumps({"origin_monotonic_s": origin, "pid_ready": True}) + "\n")
        sys.stdout.flush()
        gaze.start()
        emg.start()
        gaze.join()
        emg.join()
    sys.stdout.write(json.dumps({"gaze": gaze.samples, "emg": emg.samples, "dropped": rec.dropped}) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
