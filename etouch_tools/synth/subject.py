"""A simulated person: the hand, force and tempo that make one subject's touch their own."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Subject:
    """Per-person scales applied to every gesture they make.

    Scales are 1.0 for an average person; another seed gives another person, so a model
    tested on subjects of a different dataset seed is tested on unseen people.
    """

    subject_id: str
    seed: int
    hand_scale: float = 1.0  # contact sizes (fingertip, finger, palm) x this; pressure / this^2
    force_scale: float = 1.0  # contact pressures x this
    tempo_scale: float = 1.0  # stroke speeds and pat/tap rates x this
    jitter_scale: float = 1.0  # timing irregularity (coefficient of variation) x this
    finger_temperature_c: float = 32.5  # degC, fingertip skin
    palm_temperature_c: float = 34.0  # degC, palm skin (warmer than the fingertips)
    approach_scale: float = 1.0  # how slowly the hand approaches and leaves, x this

    @classmethod
    def from_seed(cls, seed: int, *, subject_id: str | None = None) -> Subject:
        """A random person; the same seed gives the same person."""
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5B1EC7]))
        finger_c = float(rng.uniform(31.5, 33.5))
        return cls(
            subject_id=subject_id or f"subj-{int(seed) & 0xFFFFFFFF:08x}",
            seed=int(seed),
            hand_scale=float(rng.uniform(0.7, 1.35)),
            force_scale=float(np.exp(rng.normal(0.0, 0.35))),
            tempo_scale=float(np.exp(rng.normal(0.0, 0.15))),
            jitter_scale=float(rng.uniform(0.7, 1.4)),
            finger_temperature_c=finger_c,
            palm_temperature_c=finger_c + float(rng.uniform(1.2, 2.5)),
            approach_scale=float(np.exp(rng.normal(0.0, 0.2))),
        )

    def as_dict(self) -> dict[str, float | str | int]:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in asdict(self).items()}
