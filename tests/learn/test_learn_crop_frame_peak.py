"""A training crop is scaled as `import` scales the same touch recorded as a raw capture: by the
peak of its frames (held 50 ms), not by the peak of the model's steps, which average the frames."""

from __future__ import annotations

import numpy as np

from etouch_tools.ingest import import_dataset
from etouch_tools.ingest.importer import ImportOptions
from etouch_tools.learn.capturelike import TouchCropper, as_uncalibrated, capture_like
from etouch_tools.learn.dataset import load_dataset
from etouch_tools.session.model import recording_peak, step_held_peaks
from etouch_tools.session.reader import SessionReader
from etouch_tools.snn.features import PRESSURE, Preprocessor, windows_from_steps

STEP_NS = 125_000_000  # the shipped model's step: 25 frames of 200 Hz


def _punch() -> np.ndarray:
    """(200, 12, 12) kPa at 200 Hz: a 75-ms punch inside one 125-ms step (its frames hold 60 kPa for
    longer than 50 ms; the step's mean is 36 kPa)."""
    kpa = np.zeros((200, 12, 12), np.float32)
    kpa[55:70, 4:6, 4:6] = 60.0
    return kpa


def test_step_held_peaks_give_the_recorded_peak_of_any_cut() -> None:
    peaks = _punch().reshape(200, -1).max(axis=1)
    times = np.arange(200, dtype=np.int64) * 5_000_000
    per_step = step_held_peaks(peaks, times, origin_ns=0, step_ns=STEP_NS, n_steps=8, rate_hz=200.0)
    assert np.isclose(per_step.max(), recording_peak(peaks, rate_hz=200.0))  # the whole recording: import's peak
    assert per_step[0] == 0 and per_step[2] == 60.0  # the punch lies in step 2 (frames 55-69)


def test_a_crop_of_a_kpa_session_is_scaled_as_its_raw_capture_is_imported(tmp_path) -> None:
    kpa = _punch()
    src = tmp_path / "src"
    src.mkdir()
    np.savez(src / "a.npz", pressure=kpa * 7.0, time_s=np.arange(200) / 200.0)  # raw counts, 7 per kPa
    (src / "manifest.csv").write_text("file,label,subject\na.npz,stress,s1\n")
    assert not import_dataset(src, tmp_path / "raw").problems
    with SessionReader(tmp_path / "raw" / "sessions" / "a.mcap") as reader:
        layout, frames = reader.layout(), reader.read_frames()
    imported, _ = Preprocessor(layout, STEP_NS, 25, None, uncalibrated_peak_kpa=30.0).raw_features(frames)

    kpa_dir = tmp_path / "kpa"
    kpa_dir.mkdir()
    np.savez(kpa_dir / "a.npz", pressure=kpa, time_s=np.arange(200) / 200.0)
    (kpa_dir / "manifest.csv").write_text("file,label,subject\na.npz,stress,s1\n")
    assert not import_dataset(kpa_dir, tmp_path / "kpa-imp", options=ImportOptions(pressure_unit="kPa")).problems
    item = load_dataset(tmp_path / "kpa-imp", step_ns=STEP_NS, sub_steps=25).items[0]
    cropper = TouchCropper([item.raw], 40, floor_kpa=0.0, step_s=0.125, step_peaks_by_session=[item.step_peaks_kpa])
    window, peak = cropper.crop(0, np.random.default_rng(0))
    assert np.isclose(peak, layout.pressure_peak / 7.0, rtol=1e-5)  # the peak import recorded, in kPa
    crop = as_uncalibrated(window, 30.0, peak=peak, step_s=0.125)
    assert np.isclose(crop[:, PRESSURE].max(), imported[:, PRESSURE].max(), rtol=1e-4)  # the level the real capture reaches
    assert np.isclose(crop[:, PRESSURE].max(), 30.0 * 36.0 / 60.0, rtol=1e-3)  # below the reference: the step averages the frames
    batch = windows_from_steps(item.raw.astype(np.float32), 40)
    capture_like(batch, np.array([0]), np.random.default_rng(0), cropper=cropper, crop_prob=1.0, uncalibrated_prob=1.0,
                 reference_kpa=30.0)
    assert np.isclose(batch[0, :, PRESSURE].max(), crop[:, PRESSURE].max(), rtol=1e-5)  # training crops get that gain


def test_without_frame_peaks_a_crop_takes_its_steps_peak() -> None:
    raw = np.zeros((40, 192), np.float32)
    raw[5:9, 10:14] = 20.0
    window, peak = TouchCropper([raw], 40, floor_kpa=0.0, step_s=0.125).crop(0, np.random.default_rng(1))
    assert np.isclose(peak, 20.0)
