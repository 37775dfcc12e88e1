"""The synthetic e-skin: renders contacts to pressure, temperature and proximity frames.

Physics, kept simple and vectorised (numpy over frames x taxels):
- pressure: each footprint is a Hertz-like dome sqrt(1 - rho^2) on an ellipse whose size
  grows with force (contact radius ~ F^(1/3)); the elastic cover spreads a load over at least
  about one taxel pitch;
- temperature: each thermal pad relaxes towards the touching hand's temperature at a rate
  set by how much of its area is in contact, and back to the skin's resting temperature;
- electrostatic proximity: a hand is sensed before it touches (rising over the approach
  time) and after it lifts (falling over the retreat time), over an area wider than its
  footprint;
- sensor: per-taxel offset, slow baseline drift, crosstalk between neighbouring taxels,
  signal-dependent noise, a few dead (0) or stuck taxels, ADC quantisation and clipping.
Time, frame sequence, temperatures, drift and contacts still in progress carry over from
one `generate` call to the next; everything random comes from the seed.
"""

from __future__ import annotations

import numpy as np

from etouch_tools import wellknown as wk
from etouch_tools.errors import InvalidDataError
from etouch_tools.session.model import FrameBlock, SkinLayout, TouchLabel
from etouch_tools.synth.gestures import Contact, Patch, sample_interaction
from etouch_tools.synth.subject import Subject

GENERATOR_NAME = "etouch-synth"
GENERATOR_VERSION = "2.0"

DEFAULT_FULL_SCALE_KPA = 200.0
PRESSURE_ADC_BITS = 12
TEMPERATURE_STEP_C = 1.0 / 64.0  # typical digital skin-temperature sensor resolution
ELECTROSTATIC_ADC_BITS = 10
HEAT_RATE_PER_S = 1.2  # 1/s, relaxation towards the hand's temperature under full contact
COOL_RATE_PER_S = 0.06  # 1/s, relaxation back to the resting skin temperature
CONTACT_KPA = 1.0  # pressure at which a taxel counts as ~63 % in thermal contact
CHUNK_FRAMES = 64  # frames per footprint evaluation (one bounding box per chunk)
SENSOR_CHUNK_FRAMES = 128  # frames per sensor-model pass (temporaries stay in cache)


class SkinSimulator:
    """A seeded synthetic skin touched by one subject; `generate` makes the next segment."""

    def __init__(
        self,
        *,
        seed: int,
        subject: Subject | None = None,
        layout: SkinLayout | None = None,
        start_time_ns: int = 0,
    ) -> None:
        self.seed = int(seed)
        self.layout = layout or SkinLayout.canonical()
        if self.layout.rows < 1 or self.layout.cols < 1 or self.layout.sample_rate_hz <= 0:
            raise InvalidDataError("the layout needs at least one taxel and a positive sample rate")
        self.subject = subject or Subject.from_seed(self.seed)
        self.start_time_ns = int(start_time_ns)
        sensor_ss, gesture_ss, noise_ss = np.random.SeedSequence([self.seed, 0xE5C1]).spawn(3)
        self._gesture_rng = np.random.default_rng(gesture_ss)
        self._noise_rng = np.random.default_rng(noise_ss)
        self._init_geometry()
        self._init_sensor(np.random.default_rng(sensor_ss))
        self.frame_index = 0
        self._contacts: list[Contact] = []
        self._temperature = self._rest_temperature(np.zeros(1))[0].astype(np.float64)

    # -- set-up --------------------------------------------------------------------------------

    def _init_geometry(self) -> None:
        lay = self.layout
        n = lay.taxel_count
        if len(lay.taxel_x_mm) == n and len(lay.taxel_y_mm) == n:
            x = np.asarray(lay.taxel_x_mm, np.float64)
            y = np.asarray(lay.taxel_y_mm, np.float64)
            pitch = float(lay.taxel_pitch_mm) or _median_spacing(x, y)
        else:
            pitch = float(lay.taxel_pitch_mm) or 4.0
            yy, xx = np.mgrid[0 : lay.rows, 0 : lay.cols]
            x = (xx.ravel() + 0.5) * pitch
            y = (yy.ravel() + 0.5) * pitch
        self.pitch_mm = pitch
        self.taxel_x_mm, self.taxel_y_mm = x, y
        self._taxel_x32, self._taxel_y32 = x.astype(np.float32), y.astype(np.float32)
        self.patch = Patch(float(x.max() + pitch / 2), float(y.max() + pitch / 2))
        self._temp_groups = _groups(n, lay.temperature_count)
        self._elec_groups = _groups(n, lay.electrostatic_count)
        self.electrode_x_mm, self.electrode_y_mm = x @ self._elec_groups, y @ self._elec_groups

    def _init_sensor(self, rng: np.random.Generator) -> None:
        lay, n = self.layout, self.layout.taxel_count
        self.full_scale_kpa = float(lay.pressure_full_scale) or DEFAULT_FULL_SCALE_KPA
        self.pressure_step_kpa = self.full_scale_kpa / (2**PRESSURE_ADC_BITS - 1)
        self.noise_kpa = float(rng.uniform(0.25, 0.6)) * rng.uniform(0.8, 1.25, n).astype(np.float32)
        self.offset_kpa = rng.uniform(0.3, 2.0, n).astype(np.float32)
        self.crosstalk = float(rng.uniform(0.03, 0.08))
        self._drift_gain = rng.uniform(0.5, 1.5, n).astype(np.float32)
        self._drift = np.column_stack([rng.uniform(0.2, 0.8, 2), 1.0 / rng.uniform(20, 120, 2), rng.uniform(0, 2 * np.pi, 2)])
        bad = rng.permutation(n)
        n_dead, n_stuck = int(rng.binomial(n, 0.006)), int(rng.binomial(n, 0.002))
        self.dead_taxels = np.sort(bad[:n_dead])
        self.stuck_taxels = np.sort(bad[n_dead : n_dead + n_stuck])
        self.stuck_kpa = rng.uniform(3.0, 0.12 * self.full_scale_kpa, n_stuck).astype(np.float32)
        k, m = lay.temperature_count, lay.electrostatic_count
        self.rest_temperature_c = float(rng.uniform(30.5, 31.5))
        self._temp_offset_c = rng.normal(0.0, 0.15, k)
        self._temp_drift = np.array([rng.uniform(0.05, 0.2), 1.0 / rng.uniform(120, 400), rng.uniform(0, 2 * np.pi)])
        self.temperature_noise_c = float(rng.uniform(0.01, 0.03))
        self._elec_base = rng.uniform(0.01, 0.04, m)
        self.electrostatic_noise = float(rng.uniform(0.004, 0.01))

    def _rest_temperature(self, t_s: np.ndarray) -> np.ndarray:
        amp, freq, ph = self._temp_drift
        slow = amp * np.sin(2 * np.pi * freq * t_s + ph)
        return self.rest_temperature_c + slow[:, None] + self._temp_offset_c[None, :]

    # -- generation ----------------------------------------------------------------------------

    def time_ns(self, frame_index: np.ndarray | int) -> np.ndarray:
        """Acquisition time (ns) of frame numbers."""
        idx = np.asarray(frame_index, np.float64)
        return self.start_time_ns + np.round(idx * (1e9 / self.layout.sample_rate_hz)).astype(np.int64)

    def generate(self, class_name: str, duration_s: float = 5.0) -> tuple[FrameBlock, TouchLabel]:
        """The next `duration_s` of touch of one class, and its ground-truth label."""
        if class_name not in wk.EMOTIONS:
            raise InvalidDataError(f"unknown class {class_name!r}; expected one of {', '.join(wk.EMOTIONS)}")
        if not duration_s > 0:
            raise InvalidDataError(f"segment duration must be positive, got {duration_s}")
        rate = self.layout.sample_rate_hz
        n = max(1, int(round(duration_s * rate)))
        i0 = self.frame_index
        gesture, contacts = sample_interaction(
            class_name, t0_s=i0 / rate, duration_s=n / rate, subject=self.subject, patch=self.patch,
            rng=self._gesture_rng,
        )
        self._contacts += contacts
        block = self.render(n)
        label = TouchLabel(
            class_name=class_name,
            start_time_ns=int(self.time_ns(i0)),
            end_time_ns=int(self.time_ns(i0 + n)),
            source=wk.LABEL_SOURCE_SYNTHETIC,
            gesture=gesture,
        )
        return block, label

    def render(self, n_frames: int) -> FrameBlock:
        """The next n_frames with the contacts scheduled so far (none: an untouched skin)."""
        i0 = self.frame_index
        t_s = (i0 + np.arange(n_frames)) / self.layout.sample_rate_hz
        lay = self.layout
        pressure = np.zeros((n_frames, lay.taxel_count), np.float32)
        cover = np.zeros((n_frames, lay.temperature_count))
        cover_temp = np.zeros_like(cover)
        far = np.ones((n_frames, lay.electrostatic_count))
        for c in self._contacts:
            self._press(c, t_s, pressure, cover, cover_temp)
            self._sense(c, t_s, far)
        t_end = t_s[-1] if n_frames else i0 / lay.sample_rate_hz
        self._contacts = [c for c in self._contacts if c.t_end_s + c.hover_s + 3 * c.retreat_s > t_end]  # still sensed
        block = FrameBlock(
            log_time_ns=self.time_ns(i0 + np.arange(n_frames)),
            sequence=(i0 + np.arange(n_frames)).astype(np.uint64),
            pressure_kpa=self._pressure_sensor(pressure, t_s).reshape(n_frames, lay.rows, lay.cols),
            temperature_c=self._temperature_sensor(cover, cover_temp, t_s),
            electrostatic=self._electrostatic_sensor(far),
        )
        self.frame_index += n_frames
        return block

    # -- physics -------------------------------------------------------------------------------

    def _press(self, c: Contact, t_s: np.ndarray, pressure: np.ndarray, cover: np.ndarray, cover_temp: np.ndarray) -> None:
        """Add a contact's pressure (and its thermal contact per pad) to the frames."""
        lo, hi = np.searchsorted(t_s, [c.t_on_s, c.t_end_s])
        if hi <= lo:
            return
        cos, sin = np.cos(c.angle_rad), np.sin(c.angle_rad)
        # the elastic cover spreads a load over at least about one taxel: widen small footprints
        spread = (self.pitch_mm * 0.5) ** 2
        a = np.sqrt(c.blob_a_mm**2 + spread)
        b = np.sqrt(c.blob_b_mm**2 + spread)
        weight = c.blob_weight * (c.blob_a_mm * c.blob_b_mm) / (a * b)  # keep each footprint's load
        ox = c.blob_dx_mm * cos - c.blob_dy_mm * sin
        oy = c.blob_dx_mm * sin + c.blob_dy_mm * cos
        reach = np.maximum(a, b)
        for f0 in range(lo, hi, CHUNK_FRAMES):
            f1 = min(f0 + CHUNK_FRAMES, hi)
            t = t_s[f0:f1]
            env = c.envelope(t)
            force = c.peak_kpa * env * c.modulation(t)
            size = 0.55 + 0.45 * np.cbrt(env)  # Hertz: contact radius ~ force^(1/3)
            cx, cy = c.centre(t)
            bx = cx[:, None] + ox[None, :]
            by = cy[:, None] + oy[None, :]
            r = size[:, None] * reach[None, :]
            idx = np.flatnonzero(
                (self.taxel_x_mm >= (bx - r).min()) & (self.taxel_x_mm <= (bx + r).max())
                & (self.taxel_y_mm >= (by - r).min()) & (self.taxel_y_mm <= (by + r).max())
            )
            if not len(idx):
                continue
            # float32 from here: the big (frames x taxels) arrays
            tx, ty = self._taxel_x32[idx][None, :], self._taxel_y32[idx][None, :]
            bx, by, inv = bx.astype(np.float32), by.astype(np.float32), (1.0 / size[:, None]).astype(np.float32)
            dome = np.zeros((f1 - f0, len(idx)), np.float32)
            for j in range(len(a)):
                ex, ey = tx - bx[:, j : j + 1], ty - by[:, j : j + 1]
                u = (ex * np.float32(cos / a[j]) + ey * np.float32(sin / a[j])) * inv
                v = (ey * np.float32(cos / b[j]) - ex * np.float32(sin / b[j])) * inv
                q = np.float32(1.0) - u * u - v * v
                np.maximum(q, np.float32(0.0), out=q)
                dome += np.float32(weight[j]) * np.sqrt(q)
            local = force.astype(np.float32)[:, None] * dome
            pressure[f0:f1, idx] += local
            if cover.shape[1]:
                touched = (1.0 - np.exp(-local / CONTACT_KPA)) @ self._temp_groups[idx]
                cover[f0:f1] += touched
                cover_temp[f0:f1] += touched * c.temperature_c

    def _sense(self, c: Contact, t_s: np.ndarray, far: np.ndarray) -> None:
        """Multiply in the chance each electrode does not see this hand (1 - proximity)."""
        if not far.shape[1]:
            return
        ta, tr = max(c.approach_s, 0.02) / 2.5, max(c.retreat_s, 0.02) / 2.5
        lo, hi = np.searchsorted(t_s, [c.t_on_s - c.hover_s - 6 * ta, c.t_end_s + c.hover_s + 6 * tr])
        if hi <= lo:
            return
        t = t_s[lo:hi]
        # before: the approach ramp, on top of a plateau while the hand lingers; after: the same, mirrored
        before = np.maximum(np.exp(-(c.t_on_s - t) / ta),
                            c.hover_level * np.exp(-np.maximum(c.t_on_s - c.hover_s - t, 0.0) / ta))
        after = np.maximum(np.exp(-(t - c.t_end_s) / tr),
                           c.hover_level * np.exp(-np.maximum(t - c.t_end_s - c.hover_s, 0.0) / tr))
        near = np.where(t < c.t_on_s, before, np.where(t > c.t_end_s, after, 1.0))
        cx, cy = c.centre(np.clip(t, c.t_on_s, c.t_end_s))
        sigma = 0.6 * c.reach_mm + 8.0  # mm: the field reaches past the footprint
        d2 = (self.electrode_x_mm[None, :] - cx[:, None]) ** 2 + (self.electrode_y_mm[None, :] - cy[:, None]) ** 2
        far[lo:hi] *= 1.0 - 0.95 * near[:, None] * np.exp(-d2 / (2 * sigma**2))

    # -- sensor --------------------------------------------------------------------------------

    def _pressure_sensor(self, pressure: np.ndarray, t_s: np.ndarray) -> np.ndarray:
        """True pressure (n, taxels) -> what the ADC reports, in cache-sized runs of frames."""
        for f0 in range(0, len(t_s), SENSOR_CHUNK_FRAMES):  # in place: the true pressure is not needed after
            f1 = min(f0 + SENSOR_CHUNK_FRAMES, len(t_s))
            pressure[f0:f1] = self._pressure_chunk(pressure[f0:f1], t_s[f0:f1])
        return pressure

    def _pressure_chunk(self, pressure: np.ndarray, t_s: np.ndarray) -> np.ndarray:
        lay = self.layout
        grid = pressure.reshape(-1, lay.rows, lay.cols)
        out: np.ndarray = grid.copy()
        ct = np.float32(self.crosstalk)
        out[:, 1:, :] += ct * grid[:, :-1, :]
        out[:, :-1, :] += ct * grid[:, 1:, :]
        out[:, :, 1:] += ct * grid[:, :, :-1]
        out[:, :, :-1] += ct * grid[:, :, 1:]
        out = out.reshape(len(t_s), -1)
        amp, freq, ph = self._drift[:, 0], self._drift[:, 1], self._drift[:, 2]
        drift = (amp[None, :] * np.sin(2 * np.pi * freq[None, :] * t_s[:, None] + ph[None, :])).sum(axis=1)
        out += self.offset_kpa[None, :] + drift.astype(np.float32)[:, None] * self._drift_gain[None, :]
        noise = self._noise_rng.standard_normal(out.shape, dtype=np.float32)
        noise *= self.noise_kpa[None, :] + np.float32(0.02) * out  # signal-dependent part
        out += noise
        out[:, self.dead_taxels] = 0.0
        out[:, self.stuck_taxels] = self.stuck_kpa[None, :]
        step = np.float32(self.pressure_step_kpa)
        out *= np.float32(1.0) / step
        np.round(out, out=out)
        out *= step
        return np.clip(out, 0.0, np.float32(self.full_scale_kpa), out=out)

    def _temperature_sensor(self, cover: np.ndarray, cover_temp: np.ndarray, t_s: np.ndarray) -> np.ndarray:
        n, k = cover.shape
        if not k:
            return np.zeros((n, 0), np.float32)
        frac = np.minimum(cover, 1.0)
        source = np.where(cover > 1e-9, cover_temp / np.maximum(cover, 1e-9), 0.0)
        heat = HEAT_RATE_PER_S * frac
        rate = heat + COOL_RATE_PER_S
        target = (heat * source + COOL_RATE_PER_S * self._rest_temperature(t_s)) / rate
        decay = np.exp(-rate / self.layout.sample_rate_hz)
        temp = np.empty((n, k))
        state = self._temperature
        for i in range(n):  # first-order lag, exact per step; k channels at a time
            state = target[i] + (state - target[i]) * decay[i]
            temp[i] = state
        self._temperature = state
        temp += self._noise_rng.standard_normal((n, k)) * self.temperature_noise_c
        return (np.round(temp / TEMPERATURE_STEP_C) * TEMPERATURE_STEP_C).astype(np.float32)

    def _electrostatic_sensor(self, far: np.ndarray) -> np.ndarray:
        n, m = far.shape
        if not m:
            return np.zeros((n, 0), np.float32)
        value = 1.0 - far + self._elec_base[None, :]
        value += self._noise_rng.standard_normal((n, m)) * self.electrostatic_noise
        step = 1.0 / (2**ELECTROSTATIC_ADC_BITS - 1)
        return np.clip(np.round(value / step) * step, 0.0, 1.0).astype(np.float32)


def _groups(n_taxels: int, n_channels: int) -> np.ndarray:
    """(taxels, channels) averaging weights: each channel covers a run of row-major taxels."""
    weights = np.zeros((n_taxels, n_channels))
    for ch in range(n_channels):
        lo = (ch * n_taxels) // n_channels
        hi = max(((ch + 1) * n_taxels) // n_channels, lo + 1)
        weights[lo:hi, ch] = 1.0 / (hi - lo)
    return weights


def _median_spacing(x: np.ndarray, y: np.ndarray) -> float:
    if len(x) < 2:
        return 4.0
    d = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
    np.fill_diagonal(d, np.inf)
    return float(np.median(d.min(axis=1)))
