"""The spiking classifier: preprocessing, rate coding, the LIF network, model files.

    from etouch_tools.snn import load_model
    model = load_model(None)                 # the default model shipped in the package
    prep = model.preprocessor(layout)        # prep.notes says what was resampled or is absent
    features, step_end_ns = prep.features(block)
    out = model.infer(windows, rng=np.random.default_rng(seed))
"""

from etouch_tools.snn.decision import Decision, fit_decision
from etouch_tools.snn.features import Normalisation, Preprocessor, windows_from_steps
from etouch_tools.snn.lif import SEMANTICS as LIF_SEMANTICS
from etouch_tools.snn.model import InferenceResult, SNNModel, default_model_dir, load_model, save_model

__all__ = [
    "Decision",
    "LIF_SEMANTICS",
    "InferenceResult",
    "Normalisation",
    "Preprocessor",
    "SNNModel",
    "default_model_dir",
    "fit_decision",
    "load_model",
    "save_model",
    "windows_from_steps",
]
