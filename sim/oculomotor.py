"""Binocular oculomotor dynamics of the simulated participant, on simulated time.

The state is gaze in space as Fick angles (azimuth about world z, positive towards
+x; elevation, positive up; 0/0 looks along -y): the *version* (mean of the two
eyes' angles) and the *vergence* (left minus right; positive horizontal vergence
converges). Head rotation is compensated by the vestibulo-ocular reflex with gain
1, so the controllers below act on gaze in space.

What drives the state each step (``Oculomotor.step``), with the sources in
``OculomotorParams``:

- smooth pursuit: eye velocity follows the target's angular velocity as it was
  ``pursuit_latency_s`` ago, times ``pursuit_gain`` (< 1), through a short low-pass;
- saccades: when the position error exceeds ``saccade_threshold_deg`` a saccade is
  programmed and starts one latency later; its amplitude is taken at onset and
  aims where the target will be at the end (catch-up saccades of pursuit); its
  duration follows the main sequence and its velocity a minimum-jerk profile;
  both eyes move together (one version saccade: yoked timing);
- corrective saccades after a saccade that left more than
  ``corrective_threshold_deg`` of error, with a shorter latency;
- fixational drift (a random walk) and microsaccades (Poisson, refractory, mostly
  corrective) while the eyes are not pursuing;
- vergence: a delayed first-order controller on the target's vergence angle with a
  velocity feed-forward, plus its own small noise.

Random parts (drift, microsaccades, latency jitter, saccade endpoint error,
vergence noise) scale with ``noise_scale``; at 0 the dynamics are deterministic
and saccades land exactly.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np

SaccadeKind = Literal["primary", "corrective", "micro"]


@dataclass(frozen=True, slots=True)
class OculomotorParams:
    """Eye-movement parameters of one participant (units in the names)."""

    # Smooth pursuit gain for 5-30 deg/s targets is about 0.9 (Meyer, Lasker & Robinson
    # 1985, Vision Res 25:561); sampled per participant in ParticipantParams.sample.
    pursuit_gain: float = 0.9
    # Pursuit latency about 100 ms in humans (Carl & Gellman 1987, J Neurophysiol 57:1446;
    # Lisberger, Morris & Tychsen 1987, Annu Rev Neurosci 10:97).
    pursuit_latency_s: float = 0.100
    # Short low-pass on the pursuit velocity command (pursuit acceleration is finite);
    # modelling choice, adds ~20 ms to the effective lag.
    pursuit_time_constant_s: float = 0.020
    # Pursuit saturates near 30-40 deg/s at gain ~0.9 (Meyer et al. 1985).
    pursuit_max_velocity_deg_s: float = 40.0
    # Delayed target angular speed above this counts as a jump: saccades handle it.
    target_jump_velocity_deg_s: float = 80.0
    # Catch-up saccades start once the position error passes ~1-2 deg (de Brouwer,
    # Yuksel, Blohm, Missal & Lefevre 2002, J Neurophysiol 87:1646).
    saccade_threshold_deg: float = 1.0
    # Visually guided saccade latency about 200 ms, range 150-250 ms (Carpenter 1988,
    # Movements of the Eyes, 2nd ed., ch. 4; Saslow 1967, JOSA 57:1024).
    saccade_latency_mean_s: float = 0.200
    saccade_latency_sd_s: float = 0.030
    saccade_latency_min_s: float = 0.120
    saccade_latency_max_s: float = 0.350
    # Corrective saccades follow a hypometric primary saccade after 100-150 ms
    # (Becker & Fuchs 1969, Vision Res 9:1247; Becker 1989, Rev Oculomot Res 3:13).
    corrective_threshold_deg: float = 0.5
    corrective_latency_s: float = 0.130
    corrective_window_s: float = 0.400
    # Primary saccades undershoot by ~5-10 % with a few % scatter (Becker 1989).
    saccade_gain_mean: float = 0.95
    saccade_gain_sd: float = 0.04
    # Main sequence: duration = 2.2 ms/deg * amplitude + 21 ms (Carpenter 1988, after
    # Baloh et al. 1975, Neurology 25:1065).
    saccade_duration_per_deg_s: float = 0.0022
    saccade_duration_intercept_s: float = 0.021
    # Microsaccades: 1-2 per second during fixation, amplitude < 1 deg, most corrective
    # (Martinez-Conde, Macknik & Hubel 2004, Nat Rev Neurosci 5:229; Engbert & Kliegl
    # 2004, Psychol Sci 15:431). Suppressed during pursuit.
    microsaccade_rate_per_s: float = 1.5
    microsaccade_max_deg: float = 1.0
    microsaccade_scatter_deg: float = 0.12
    microsaccade_refractory_s: float = 0.200
    microsaccade_max_pursuit_deg_s: float = 1.0
    # Ocular drift as Brownian motion, diffusion constant ~20 arcmin^2/s head-fixed
    # (Kuang, Poletti, Victor & Rucci 2012, Curr Biol 22:510; Rucci & Poletti 2015,
    # Annu Rev Vis Sci 1:499). Per axis variance grows as 2 D t.
    drift_diffusion_arcmin2_s: float = 20.0
    # Disparity vergence latency ~160 ms (Rashbass & Westheimer 1961, J Physiol 159:339);
    # time constant and feed-forward gain are modelling choices giving ~1 s step responses.
    vergence_latency_s: float = 0.160
    vergence_time_constant_s: float = 0.150
    vergence_velocity_gain: float = 0.9
    vergence_jump_velocity_deg_s: float = 20.0
    # Fixation disparity wanders by a few arcmin (assumed diffusion, kept below drift).
    vergence_noise_diffusion_arcmin2_s: float = 5.0

    def __post_init__(self) -> None:
        for name in (
            "pursuit_latency_s",
            "pursuit_time_constant_s",
            "saccade_latency_mean_s",
            "corrective_latency_s",
            "saccade_duration_intercept_s",
            "vergence_latency_s",
            "vergence_time_constant_s",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"OculomotorParams.{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 < self.pursuit_gain <= 1.5:
            raise ValueError(f"OculomotorParams.pursuit_gain must be in (0, 1.5], got {self.pursuit_gain}")


def main_sequence_duration_s(amplitude_deg: float, params: OculomotorParams) -> float:
    """Saccade duration [s] for an amplitude [deg] (linear main sequence)."""
    return params.saccade_duration_per_deg_s * abs(amplitude_deg) + params.saccade_duration_intercept_s


def minimum_jerk_fraction(u: float) -> float:
    """Fraction of the amplitude covered at normalised time u in [0, 1] (peak speed 1.875 A/D)."""
    if u <= 0.0:
        return 0.0
    if u >= 1.0:
        return 1.0
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


@dataclass(frozen=True, slots=True)
class SaccadeRecord:
    """One saccade as generated (ground truth for tests and benchmarks)."""

    onset_s: float
    duration_s: float
    amplitude_deg: float
    kind: SaccadeKind


class RandomStream:
    """Block-buffered standard normal and uniform draws from a seeded Generator.

    Scalar draws from ``numpy.random.Generator`` cost about a microsecond each; the
    participant needs a few dozen per frame, so they are drawn in blocks.
    """

    def __init__(self, rng: np.random.Generator, block: int = 2048) -> None:
        self._rng = rng
        self._block = block
        self._normals: list[float] = []
        self._n_i = 0
        self._uniforms: list[float] = []
        self._u_i = 0

    def normal(self) -> float:
        if self._n_i >= len(self._normals):
            self._normals = self._rng.standard_normal(self._block).tolist()
            self._n_i = 0
        v = self._normals[self._n_i]
        self._n_i += 1
        return v

    def uniform(self) -> float:
        if self._u_i >= len(self._uniforms):
            self._uniforms = self._rng.random(self._block).tolist()
            self._u_i = 0
        v = self._uniforms[self._u_i]
        self._u_i += 1
        return v

    def exponential(self, mean: float) -> float:
        return -mean * math.log(1.0 - self.uniform())


# Desired state: (version az, version el, horizontal vergence, vertical vergence) [deg].
DesiredAngles = tuple[float, float, float, float]


class Oculomotor:
    """Version and vergence controllers; call ``start`` once, then ``step`` with increasing time."""

    def __init__(self, params: OculomotorParams, noise_scale: float, draws: RandomStream) -> None:
        if noise_scale < 0.0:
            raise ValueError(f"noise_scale must be >= 0, got {noise_scale}")
        self.params = params
        p = params
        self._noise = noise_scale
        self._draws = draws
        self.version_az_deg = 0.0
        self.version_el_deg = 0.0
        self.vergence_h_deg = 0.0
        self.vergence_v_deg = 0.0
        self.pursuit_az_deg_s = 0.0
        self.pursuit_el_deg_s = 0.0
        self.saccades: deque[SaccadeRecord] = deque(maxlen=4096)
        self._t_s = math.nan
        self._hist: deque[tuple[float, float, float, float, float]] = deque()
        self._keep_s = max(params.pursuit_latency_s, params.vergence_latency_s) + 0.05
        self._prev_delayed_version: tuple[float, float] | None = None
        self._prev_delayed_vergence: tuple[float, float] | None = None
        self._target_vel_az_deg_s = 0.0
        self._target_vel_el_deg_s = 0.0
        # Saccade in flight.
        self._sacc_active = False
        self._sacc_onset_s = 0.0
        self._sacc_dur_s = 0.0
        self._sacc_amp_az = 0.0
        self._sacc_amp_el = 0.0
        self._sacc_frac = 0.0
        self._sacc_kind: SaccadeKind = "primary"
        self._pending_onset_s: float | None = None
        self._pending_kind: SaccadeKind = "primary"
        self._last_saccade_end_s = -math.inf
        self._last_primary_end_s = -math.inf
        # The rate parameter is the observed rate; the hazard outside the refractory period
        # (plus a typical microsaccade's own duration) must be higher to give it.
        dead_s = p.microsaccade_refractory_s + p.saccade_duration_intercept_s
        if p.microsaccade_rate_per_s * dead_s >= 0.9:
            raise ValueError("microsaccade_rate_per_s is too high for microsaccade_refractory_s")
        self._micro_hazard_per_s = p.microsaccade_rate_per_s / (1.0 - p.microsaccade_rate_per_s * dead_s)

    @property
    def in_saccade(self) -> bool:
        return self._sacc_active

    def start(self, t_s: float, desired: DesiredAngles) -> None:
        """Begin in steady fixation on ``desired`` at ``t_s``."""
        self.version_az_deg, self.version_el_deg, self.vergence_h_deg, self.vergence_v_deg = desired
        self._t_s = t_s
        self._hist.clear()
        self._hist.append((t_s, *desired))

    def counter_rotate(self, delta: DesiredAngles) -> None:
        """The head moved: the angles that keep the target on both foveas changed by ``delta``
        (version and vergence), and the eyes follow at once. The angles are in the world, so a
        head rotation changes nothing here (the rotational VOR, gain 1); what the head's
        translation changes is the translational VOR, modelled as ideal too (gain 1, no latency;
        it is in fact weaker and ~10 ms late, Leigh & Zee 2015, The Neurology of Eye Movements,
        ch. 2 and 7: a head-free participant's head moves slowly enough that fixation corrects
        the rest). The history of desired angles moves with it, so pursuit and vergence do not
        read the head's movement as the target's."""
        if not any(delta):
            return
        self.version_az_deg += delta[0]
        self.version_el_deg += delta[1]
        self.vergence_h_deg += delta[2]
        self.vergence_v_deg += delta[3]
        self._hist = deque((h[0], h[1] + delta[0], h[2] + delta[1], h[3] + delta[2], h[4] + delta[3]) for h in self._hist)
        if self._prev_delayed_version is not None:
            a, e = self._prev_delayed_version
            self._prev_delayed_version = (a + delta[0], e + delta[1])
        if self._prev_delayed_vergence is not None:
            h, v = self._prev_delayed_vergence
            self._prev_delayed_vergence = (h + delta[2], v + delta[3])

    def _delayed(self, t_q: float) -> tuple[float, float, float, float]:
        """Desired angles at time t_q, linearly interpolated in the history."""
        hist = self._hist
        last = hist[-1]
        if t_q >= last[0]:
            return last[1], last[2], last[3], last[4]
        later = last
        for i in range(len(hist) - 2, -1, -1):
            e = hist[i]
            if e[0] <= t_q:
                w = (t_q - e[0]) / (later[0] - e[0])
                return (
                    e[1] + w * (later[1] - e[1]),
                    e[2] + w * (later[2] - e[2]),
                    e[3] + w * (later[3] - e[3]),
                    e[4] + w * (later[4] - e[4]),
                )
            later = e
        first = hist[0]
        return first[1], first[2], first[3], first[4]

    def step(self, t_s: float, desired: DesiredAngles) -> None:
        p = self.params
        dt = t_s - self._t_s
        if not dt > 0.0:
            raise ValueError(f"time must increase: {t_s} after {self._t_s}")
        t_prev = self._t_s
        self._t_s = t_s
        hist = self._hist
        hist.append((t_s, *desired))
        while len(hist) > 2 and hist[1][0] < t_s - self._keep_s:
            hist.popleft()
        noise = self._noise
        draws = self._draws
        d_az, d_el = desired[0], desired[1]

        # --- smooth pursuit on the delayed target velocity ---
        pa, pe, _, _ = self._delayed(t_s - p.pursuit_latency_s)
        prev = self._prev_delayed_version
        self._prev_delayed_version = (pa, pe)
        vt_az = vt_el = 0.0
        if prev is not None:
            vt_az = (pa - prev[0]) / dt
            vt_el = (pe - prev[1]) / dt
            cos_el = math.cos(math.radians(pe))
            speed = math.hypot(vt_az * cos_el, vt_el)
            if speed > p.target_jump_velocity_deg_s:
                vt_az = vt_el = 0.0
            elif speed > p.pursuit_max_velocity_deg_s:
                k = p.pursuit_max_velocity_deg_s / speed
                vt_az *= k
                vt_el *= k
        self._target_vel_az_deg_s = vt_az
        self._target_vel_el_deg_s = vt_el
        alpha = 1.0 - math.exp(-dt / p.pursuit_time_constant_s)
        self.pursuit_az_deg_s += (p.pursuit_gain * vt_az - self.pursuit_az_deg_s) * alpha
        self.pursuit_el_deg_s += (p.pursuit_gain * vt_el - self.pursuit_el_deg_s) * alpha
        az = self.version_az_deg + self.pursuit_az_deg_s * dt
        el = self.version_el_deg + self.pursuit_el_deg_s * dt
        cos_el = math.cos(math.radians(el))

        # --- fixational drift (Brownian) ---
        if noise > 0.0 and p.drift_diffusion_arcmin2_s > 0.0:
            sd_deg = noise * math.sqrt(2.0 * p.drift_diffusion_arcmin2_s * dt) / 60.0
            az += sd_deg * draws.normal() / max(cos_el, 0.1)
            el += sd_deg * draws.normal()

        # --- saccade in flight ---
        if self._sacc_active:
            frac = minimum_jerk_fraction((t_s - self._sacc_onset_s) / self._sacc_dur_s)
            az += self._sacc_amp_az * (frac - self._sacc_frac)
            el += self._sacc_amp_el * (frac - self._sacc_frac)
            self._sacc_frac = frac
            if frac >= 1.0:
                self._sacc_active = False
                self._last_saccade_end_s = self._sacc_onset_s + self._sacc_dur_s
                if self._sacc_kind != "micro":
                    self._last_primary_end_s = self._last_saccade_end_s
        else:
            err_az = d_az - az
            err_el = d_el - el
            err_deg = math.hypot(err_az * cos_el, err_el)
            if self._pending_onset_s is None:
                corrective = (t_s - self._last_primary_end_s) < p.corrective_window_s
                threshold = p.corrective_threshold_deg if corrective else p.saccade_threshold_deg
                if err_deg > threshold:
                    if corrective:
                        latency = p.corrective_latency_s
                        self._pending_kind = "corrective"
                    else:
                        latency = p.saccade_latency_mean_s
                        if noise > 0.0:
                            latency += noise * p.saccade_latency_sd_s * draws.normal()
                        latency = min(max(latency, p.saccade_latency_min_s), p.saccade_latency_max_s)
                        self._pending_kind = "primary"
                    self._pending_onset_s = t_s + latency
            if self._pending_onset_s is not None and t_s >= self._pending_onset_s:
                onset = max(self._pending_onset_s, t_prev)
                kind = self._pending_kind
                self._pending_onset_s = None
                # Aim where the target will be at the saccade's end (de Brouwer et al. 2002).
                rel_az = self._target_vel_az_deg_s - self.pursuit_az_deg_s
                rel_el = self._target_vel_el_deg_s - self.pursuit_el_deg_s
                dur = main_sequence_duration_s(err_deg, p)
                for _ in range(2):
                    amp_az = err_az + rel_az * dur
                    amp_el = err_el + rel_el * dur
                    dur = main_sequence_duration_s(math.hypot(amp_az * cos_el, amp_el), p)
                gain = 1.0
                if noise > 0.0 and kind == "primary":
                    gain += noise * ((p.saccade_gain_mean - 1.0) + p.saccade_gain_sd * draws.normal())
                az, el = self._begin_saccade(onset, t_s, amp_az * gain, amp_el * gain, kind, az, el, cos_el)
            elif (
                self._pending_onset_s is None
                and noise > 0.0
                and p.microsaccade_rate_per_s > 0.0
                and t_s - self._last_saccade_end_s > p.microsaccade_refractory_s
                and math.hypot(self.pursuit_az_deg_s * cos_el, self.pursuit_el_deg_s)
                < p.microsaccade_max_pursuit_deg_s
                and draws.uniform() < 1.0 - math.exp(-noise * self._micro_hazard_per_s * dt)
            ):
                # Mostly corrective: towards the target plus scatter, capped (Engbert & Kliegl 2004).
                sc = p.microsaccade_scatter_deg
                m_az = err_az * cos_el + sc * draws.normal()
                m_el = err_el + sc * draws.normal()
                mag = math.hypot(m_az, m_el)
                if mag > p.microsaccade_max_deg:
                    m_az *= p.microsaccade_max_deg / mag
                    m_el *= p.microsaccade_max_deg / mag
                az, el = self._begin_saccade(
                    t_prev, t_s, m_az / max(cos_el, 0.1), m_el, "micro", az, el, cos_el
                )
        self.version_az_deg = az
        self.version_el_deg = el

        # --- vergence: the current desired vergence enters only through the delayed
        # history (disparity is sensed with latency) ---
        vh, vv = self._delayed(t_s - p.vergence_latency_s)[2:]
        prev_v = self._prev_delayed_vergence
        self._prev_delayed_vergence = (vh, vv)
        rate_h = rate_v = 0.0
        if prev_v is not None:
            rate_h = (vh - prev_v[0]) / dt
            rate_v = (vv - prev_v[1]) / dt
            if math.hypot(rate_h, rate_v) > p.vergence_jump_velocity_deg_s:
                rate_h = rate_v = 0.0
        beta = 1.0 - math.exp(-dt / p.vergence_time_constant_s)
        g = p.vergence_velocity_gain * dt
        self.vergence_h_deg += g * rate_h + (vh - self.vergence_h_deg) * beta
        self.vergence_v_deg += g * rate_v + (vv - self.vergence_v_deg) * beta
        if noise > 0.0 and p.vergence_noise_diffusion_arcmin2_s > 0.0:
            sd_v = noise * math.sqrt(2.0 * p.vergence_noise_diffusion_arcmin2_s * dt) / 60.0
            self.vergence_h_deg += sd_v * draws.normal()
            self.vergence_v_deg += sd_v * draws.normal()

    def _begin_saccade(
        self,
        onset_s: float,
        t_s: float,
        amp_az: float,
        amp_el: float,
        kind: SaccadeKind,
        az: float,
        el: float,
        cos_el: float,
    ) -> tuple[float, float]:
        amp_deg = math.hypot(amp_az * cos_el, amp_el)
        if amp_deg < 1e-3:
            return az, el
        dur = main_sequence_duration_s(amp_deg, self.params)
        self._sacc_active = True
        self._sacc_onset_s = onset_s
        self._sacc_dur_s = dur
        self._sacc_amp_az = amp_az
        self._sacc_amp_el = amp_el
        self._sacc_kind = kind
        frac = minimum_jerk_fraction((t_s - onset_s) / dur)
        self._sacc_frac = frac
        self.saccades.append(SaccadeRecord(onset_s, dur, amp_deg, kind))
        az += amp_az * frac
        el += amp_el * frac
        if frac >= 1.0:
            self._sacc_active = False
            self._last_saccade_end_s = onset_s + dur
            if kind != "micro":
                self._last_primary_end_s = self._last_saccade_end_s
        return az, el
