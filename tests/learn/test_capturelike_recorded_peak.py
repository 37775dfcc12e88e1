"""The capture-like augmentation emulates the scaling real uncalibrated captures get: the gain from
the recording's peak as `import` records it, applied by the preprocessor's one rule."""

from __future__ import annotations

import numpy as np

from etouch_tools.ingest import import_dataset
from etouch_tools.learn.capturelike import TouchCropper, as_uncalibrated, capture_like, session_peak
from etouch_tools.session.model import SkinLayout
from etouch_tools.session.reader import SessionReader
from etouch_tools.snn.features import PRESSURE, Preprocessor

STEP_NS = 5_000_000  # one 200-Hz frame per step: the steps are the frames


def _session(touches: list[tuple[int, int]], *, steps: int = 40, kpa: float = 20.0) -> np.ndarray:
    raw = np.zeros((steps, 192), np.float32)
    for a, b in touches:
        raw[a:b, 10:14] = kpa
    return raw


def test_a_kpa_window_made_uncalibrated_is_what_an_imported_raw_capture_gives(tmp_path) -> None:
    rng = np.random.default_rng(3)
    kpa = np.zeros((300, 12, 12), np.float32)
    kpa[40:200, 3:7, 4:9] = rng.uniform(5.0, 45.0, (160, 4, 5))  # one touch
    kpa[120, 0, 0] = 400.0  # one glitching frame: the recorded peak ignores it
    src = tmp_path / "src"
    src.mkdir()
    np.savez(src / "a.npz", pressure=kpa * 7.0, time_s=np.arange(300) / 200.0)  # counts, 7 per kPa
    (src / "manifest.csv").write_text("file,label,subject\na.npz,comfort,s1\n")
    assert not import_dataset(src, tmp_path / "imp").problems
    with SessionReader(tmp_path / "imp" / "sessions" / "a.mcap") as reader:
        layout, frames = reader.layout(), reader.read_frames()
    imported, _ = Preprocessor(layout, STEP_NS, 1, None, uncalibrated_peak_kpa=30.0).raw_features(frames)
    calibrated = SkinLayout(rows=12, cols=12, sample_rate_hz=200.0, sensor_model="sim")
    frames.pressure_kpa[:] /= 7.0
    steps, _ = Preprocessor(calibrated, STEP_NS, 1, None).raw_features(frames)
    emulated = as_uncalibrated(steps, 30.0, peak=session_peak(steps, step_s=STEP_NS / 1e9), step_s=STEP_NS / 1e9)
    np.testing.assert_allclose(emulated[:, PRESSURE], imported[:, PRESSURE], rtol=1e-4, atol=1e-5)
    assert 35.0 * 7 < layout.pressure_peak < 45.0 * 7  # the touch's held peak, not the glitch's 400 kPa


def test_a_window_of_a_session_takes_the_sessions_gain_a_crop_its_own() -> None:
    sessions = [_session([(3, 6), (20, 30)], kpa=40.0)]
    sessions[0][24:28, 30] = 80.0  # the session's peak lies in its second touch
    cropper = TouchCropper(sessions, 40, floor_kpa=0.0, step_s=0.125)
    window = sessions[0][:12].copy()[None]  # only the first touch (40 kPa) is in this window
    capture_like(window, np.array([0]), np.random.default_rng(0), cropper=cropper, crop_prob=0.0, uncalibrated_prob=1.0,
                 reference_kpa=30.0)
    assert np.isclose(window[0, :, PRESSURE].max(), 15.0)  # 40 * 30 / 80: the gain of the whole session
    crop = as_uncalibrated(sessions[0][:12], 30.0, step_s=0.125)
    assert np.isclose(crop[:, PRESSURE].max(), 30.0)  # a crop is a capture: its own peak
