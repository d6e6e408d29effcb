"""GT3D binocular eye cameras (paper 000, section II.b) as a ``backend.devices.GazeSource``.

"The eye-tracker is built from two commercial Playstation 3 cameras yielding a resolution of
320 x 240 pixels at a maximum frame-rate of 120Hz", with IR LEDs and the cameras' IR-blocking
filters removed; the pupil detector (``backend.gaze.pupil``) runs on every frame. Here each
camera is a ``hardware.camera_capture.CameraCapture`` (any OpenCV source: a camera index, a
device path, or a pair of video files for tests and offline runs) whose thread stamps each
frame on arrival; one worker thread runs the detector on both eyes' frames in arrival order
(one, not one per camera: two compute threads in one interpreter take turns at its lock and
each waits for the other, which measured 7-12 ms per frame instead of 2), skipping the oldest
frames when it falls behind (counted in ``status().extra``). ``FramePairer`` pairs the two
eyes' observations by arrival time into ``BinocularSample``s, buffered (bounded) until
``poll()``.

"Further zoom and threshold settings are accessible during the eye-tracker setup": the
detector's parameters (threshold, region of interest, shape filter) are tuned live per eye with
``set_params(eye, params)`` / ``params(eye)`` (thread-safe; the next frame uses them), and
``debug_view(eye)`` gives the newest frame with the fitted ellipse, its edge points and the ROI
drawn, for the console's tuning page.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, Field, field_validator

from backend.clock import Clock, MonotonicClock
from backend.errors import DeviceError
from backend.gaze.pupil import PupilFit, PupilParams, check_roi, detect_pupil, draw_fit
from backend.types import BinocularSample, DeviceHealth, DeviceStatus, PupilObs
from hardware.camera_capture import CameraCapture, CapturedFrame, CaptureState
from hardware.gt3d.pairing import EYES, Eye, FramePairer

log = logging.getLogger(__name__)

MAX_QUEUED_FRAMES = 8  # both eyes; more waiting means the detector cannot keep up: skip the oldest

Roi = tuple[int, int, int, int]


class Options(BaseModel):
    left_source: str = Field(
        "0", description="Left eye camera: index (0, 1, ...), device path (/dev/video0), or a video file."
    )
    right_source: str = Field("1", description="Right eye camera: index, device path, or a video file.")
    width: int = Field(
        320, ge=16, le=4096, description="Frame width to ask both cameras for [px] (PS3 Eye: 320)."
    )
    height: int = Field(
        240, ge=16, le=4096, description="Frame height to ask both cameras for [px] (PS3 Eye: 240)."
    )
    fps: float = Field(
        120.0, gt=0, le=1000, description="Frame rate to ask for (PS3 Eye: up to 120 at 320 x 240)."
    )
    fourcc: str | None = Field(
        None, description="Pixel format to ask for (e.g. MJPG); empty: the camera's default."
    )
    left_threshold: int | None = Field(
        None, ge=0, le=255, description="Left pupil threshold (grey level 0-255); empty: automatic per frame."
    )
    right_threshold: int | None = Field(
        None,
        ge=0,
        le=255,
        description="Right pupil threshold (grey level 0-255); empty: automatic per frame.",
    )
    left_roi: tuple[int, int, int, int] | None = Field(
        None, description="Left search rectangle x, y, width, height [px]; empty: the whole image."
    )
    right_roi: tuple[int, int, int, int] | None = Field(
        None, description="Right search rectangle x, y, width, height [px]; empty: the whole image."
    )
    min_pupil_diameter: float = Field(
        0.035, gt=0, le=1, description="Smallest pupil, as a fraction of the image's shorter side."
    )
    max_pupil_diameter: float = Field(
        0.6, gt=0, le=1, description="Largest pupil, as a fraction of the image's shorter side."
    )
    pair_tolerance_ms: float | None = Field(
        None,
        gt=0,
        description="Largest arrival gap between a left and a right frame of one sample [ms]; "
        "empty: 0.9 of a frame period.",
    )
    loop_files: bool = Field(False, description="Play video files again from the start when they end.")
    buffer_samples: int = Field(2048, ge=16, le=100_000, description="Samples kept between polls (newest).")

    @field_validator("left_roi", "right_roi")
    @classmethod
    def _roi(cls, v: tuple[int, int, int, int] | None) -> tuple[int, int, int, int] | None:
        return None if v is None else check_roi(v)

    def pupil_params(self, eye: Eye) -> PupilParams:
        return PupilParams(
            threshold=self.left_threshold if eye == "left" else self.right_threshold,
            roi=self.left_roi if eye == "left" else self.right_roi,
            min_diameter_frac=self.min_pupil_diameter,
            max_diameter_frac=self.max_pupil_diameter,
        )


@dataclass
class _EyeState:
    params: PupilParams
    capture: CameraCapture | None = None
    last_frame: CapturedFrame | None = None
    last_fit: PupilFit | None = None
    found: deque[bool] | None = None
    detect_s: float = 0.0  # running mean detection time
    error: str = ""


class Gt3dCameras:
    """Two eye cameras and the pupil detector: ``backend.devices.GazeSource``."""

    kind = "gaze (GT3D eye cameras)"

    def __init__(self, options: Options, clock: Clock | None = None) -> None:
        self.options = options
        self.name = "GT3D eye cameras"
        self.nominal_rate_hz = float(options.fps)
        self._clock = clock or MonotonicClock()
        period = 1.0 / options.fps
        # 0.9 of a frame period: pairing takes the oldest waiting frames first, so a frame still has
        # one partner at most, and a frame stamped late (the other camera's thread held the
        # interpreter while it ran the detector) still pairs
        tol = options.pair_tolerance_ms / 1000.0 if options.pair_tolerance_ms else 0.9 * period
        self._pairer = FramePairer(tol, timeout_s=max(4 * tol, 0.1))
        self._lock = threading.Lock()  # pairing, the sample buffer and the per-eye state
        self._samples: deque[BinocularSample] = deque(maxlen=options.buffer_samples)
        self._eyes: dict[Eye, _EyeState] = {
            eye: _EyeState(options.pupil_params(eye), found=deque(maxlen=240)) for eye in EYES
        }
        self._open = False
        self._stamps: deque[float] = deque(maxlen=120)
        self._dropped = 0
        # frames waiting for the detector's worker (capture threads append, the worker pops)
        self._work: deque[tuple[Eye, CapturedFrame]] = deque()
        self._work_cv = threading.Condition()
        self._skipped: dict[Eye, int] = {"left": 0, "right": 0}
        self._stop_worker = False
        self._worker_thread: threading.Thread | None = None

    # -- lifecycle ---------------------------------------------------------------------------
    def open(self) -> None:
        if self._open:
            return
        o = self.options
        with self._work_cv:
            self._work.clear()
            self._stop_worker = False
        self._worker_thread = threading.Thread(target=self._worker, name="GT3D-detector", daemon=True)
        self._worker_thread.start()
        origin = time.monotonic()  # two video files play in step from now; cameras ignore it
        captures: list[CameraCapture] = []
        try:
            sources: tuple[tuple[Eye, str], ...] = (("left", o.left_source), ("right", o.right_source))
            for eye, source in sources:
                cap = CameraCapture(
                    source,
                    width=o.width,
                    height=o.height,
                    fps=o.fps,
                    fourcc=o.fourcc,
                    clock=self._clock,
                    name=f"GT3D {eye} camera",
                    buffer_frames=2,
                    on_frame=self._frame_handler(eye),
                    loop_files=o.loop_files,
                    schedule_origin_s=origin,
                )
                cap.open()
                captures.append(cap)
                self._eyes[eye].capture = cap
        except DeviceError:
            for cap in captures:
                cap.close()
            for st in self._eyes.values():
                st.capture = None
            self._stop_worker_thread()
            raise
        # streaming: both cameras have delivered a frame (a camera that opens but sends nothing
        # is as good as absent)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and any(c.frames_captured == 0 for c in captures):
            time.sleep(0.002)
        silent = [eye for eye, c in zip(EYES, captures, strict=True) if c.frames_captured == 0]
        if silent:
            for cap in captures:
                cap.close()
            for st in self._eyes.values():
                st.capture = None
            self._stop_worker_thread()
            which = " and ".join(silent)
            raise DeviceError(
                f"{self.name}: the {which} camera opened but sent no frame within 2 s. Check its cable, "
                f"and try a lower rate than {o.fps:g} fps or the MJPG pixel format."
            )
        self._open = True

    def close(self) -> None:
        self._open = False
        for st in self._eyes.values():
            cap, st.capture = st.capture, None
            if cap is not None:
                cap.close()
        self._stop_worker_thread()
        with self._lock:
            self._samples.clear()
            self._pairer.reset()

    def _stop_worker_thread(self) -> None:
        with self._work_cv:
            self._stop_worker = True
            self._work.clear()
            self._work_cv.notify_all()
        t, self._worker_thread = self._worker_thread, None
        if t is not None and t is not threading.current_thread():
            t.join(timeout=2.0)

    # -- the GazeSource ----------------------------------------------------------------------
    def poll(self) -> list[BinocularSample]:
        if not self._open:
            return []
        with self._lock:
            self._pairer.flush(self._clock.now())
            out = list(self._samples)
            self._samples.clear()
        return out

    def status(self) -> DeviceStatus:
        if not self._open:
            return DeviceStatus(self.name, self.kind, DeviceHealth.DISCONNECTED, 0.0, "closed")
        with self._lock:
            stamps = list(self._stamps)
            found = {eye: list(st.found or ()) for eye, st in self._eyes.items()}
            detect_ms = {eye: 1000.0 * st.detect_s for eye, st in self._eyes.items()}
            unpaired = dict(self._pairer.unpaired)
            skipped = dict(self._skipped)
            skew_ms = 1000.0 * self._pairer.skew_s
            errors = {eye: st.error for eye, st in self._eyes.items()}
        now = self._clock.now()
        rate = 0.0
        if len(stamps) >= 2 and now - stamps[-1] < 1.0 and stamps[-1] > stamps[0]:
            rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
        extra: dict[str, float] = {"pair_skew_ms": skew_ms, "dropped_samples": float(self._dropped)}
        problems: list[str] = []
        lost = False
        parts: list[str] = []
        for eye in EYES:
            cap = self._eyes[eye].capture
            fps = cap.measured_fps() if cap is not None else 0.0
            share = sum(found[eye]) / len(found[eye]) if found[eye] else 0.0
            extra[f"{eye}_fps"] = fps
            extra[f"{eye}_found_share"] = share
            extra[f"{eye}_detect_ms"] = detect_ms[eye]
            extra[f"{eye}_unpaired_frames"] = float(unpaired[eye])
            extra[f"{eye}_skipped_frames"] = float(skipped[eye])
            if cap is None or cap.state is not CaptureState.CONNECTED:
                lost = True
                why = cap.last_error if cap is not None else "not open"
                problems.append(
                    f"the {eye} camera gives no frames ({why}); reconnecting: check its USB cable"
                )
                continue
            parts.append(f"{eye} {fps:.0f} fps, pupil in {100 * share:.0f} %")
            if errors[eye]:
                problems.append(f"{eye} detector: {errors[eye]}")
            elif len(found[eye]) >= 30 and share < 0.5:
                problems.append(
                    f"the {eye} pupil is found in only {100 * share:.0f} % of frames: check that the eye is in view "
                    f"and lit, then adjust the {eye} threshold or region of interest"
                )
        detail = "; ".join(parts + problems)
        health = DeviceHealth.DEGRADED if lost else DeviceHealth.OK
        return DeviceStatus(self.name, self.kind, health, rate, detail, extra)

    # -- live tuning -------------------------------------------------------------------------
    def params(self, eye: Eye) -> PupilParams:
        st = self._eye(eye)
        with self._lock:
            return st.params

    def set_params(self, eye: Eye, params: PupilParams) -> None:
        """Use ``params`` for ``eye`` from its next frame on (thread-safe). Raises ValueError when
        the ROI does not fit the camera's frames."""
        st = self._eye(eye)
        if not isinstance(params, PupilParams):
            raise TypeError(f"set_params: expected PupilParams, got {type(params).__name__}")
        size = st.capture.frame_size if st.capture is not None else None
        if params.roi is not None and size is not None:
            x, y, _, _ = params.roi
            if x >= size[0] or y >= size[1]:
                raise ValueError(
                    f"{eye} roi {params.roi}: starts outside the camera's {size[0]} x {size[1]} frames"
                )
        with self._lock:
            st.params = params
            st.error = ""

    def set_threshold(self, eye: Eye, threshold: int | None) -> None:
        """Convenience for the console's slider: the same params with another threshold."""
        self.set_params(eye, replace(self.params(eye), threshold=threshold))

    def set_roi(self, eye: Eye, roi: Roi | None) -> None:
        self.set_params(eye, replace(self.params(eye), roi=roi))

    def debug_view(self, eye: Eye) -> tuple[NDArray[np.uint8] | None, PupilFit | None]:
        """The newest frame of ``eye`` (BGR) with its fitted ellipse (green), centre (red), edge
        points (yellow) and ROI (blue) drawn, and the fit (None where no pupil was found);
        (None, None) before the first frame."""
        st = self._eye(eye)
        with self._lock:
            frame, fit, roi = st.last_frame, st.last_fit, st.params.roi
        if frame is None:
            return None, None
        return draw_fit(frame.image, fit, roi), fit

    # -- internals ---------------------------------------------------------------------------
    def _eye(self, eye: str) -> _EyeState:
        if eye not in self._eyes:
            raise ValueError(f"eye {eye!r}: use 'left' or 'right'")
        return self._eyes[eye]

    def _frame_handler(self, eye: Eye) -> Callable[[CapturedFrame], None]:
        """The capture thread's callback: queue the stamped frame for the detector's worker."""

        def on_frame(frame: CapturedFrame) -> None:
            with self._work_cv:
                self._work.append((eye, frame))
                if len(self._work) > MAX_QUEUED_FRAMES:  # the detector fell behind: the oldest go
                    old_eye, _ = self._work.popleft()
                    self._skipped[old_eye] += 1
                self._work_cv.notify()

        return on_frame

    def _worker(self) -> None:
        """One thread runs the detector for both eyes, frames in arrival order: two detector
        threads in one interpreter would take turns at its lock and each wait for the other."""
        while True:
            with self._work_cv:
                while not self._work and not self._stop_worker:
                    self._work_cv.wait(0.1)
                if self._stop_worker:
                    return
                eye, frame = self._work.popleft()
            try:
                self._process(eye, frame)
            except Exception:  # the worker must survive a bad frame
                log.exception("%s: processing a %s frame failed", self.name, eye)

    def _process(self, eye: Eye, frame: CapturedFrame) -> None:
        st = self._eyes[eye]
        with self._lock:
            params = st.params
        t0 = time.perf_counter()
        error = ""
        try:
            fit = detect_pupil(frame.image, params)
        except ValueError as exc:  # an ROI that no longer fits the frames
            fit, error = None, str(exc)
        dt = time.perf_counter() - t0
        if fit is None:
            obs = PupilObs.lost()
        else:
            # the glint (the IR LED's corneal reflection) rides along: NaN and 0 where none
            obs = PupilObs(
                fit.x_px,
                fit.y_px,
                True,
                fit.confidence,
                fit.diameter_px,
                fit.cr_x_px,
                fit.cr_y_px,
                fit.cr_confidence,
            )
        with self._lock:
            st.last_frame, st.last_fit, st.error = frame, fit, error
            assert st.found is not None
            st.found.append(fit is not None)
            st.detect_s += (dt - st.detect_s) * 0.05
            samples = self._pairer.push(eye, frame.t_s, obs)
            room = (self._samples.maxlen or 0) - len(self._samples)
            self._dropped += max(0, len(samples) - room)  # the oldest unpolled samples go
            self._samples.extend(samples)
            self._stamps.extend(s.t_s for s in samples)


def create(options: Options, clock: Clock) -> Gt3dCameras:
    return Gt3dCameras(options, clock)


def probe() -> str | None:
    try:
        import cv2  # noqa: F401
    except ImportError:
        return "needs OpenCV: pip install opencv-python-headless"
    return None
