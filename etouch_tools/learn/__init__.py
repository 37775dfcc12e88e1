"""Learning the SNN: datasets of labelled sessions, augmentation, training, few-shot adaptation,
evaluation, metrics, the touch-feature references' features and the training recipes.

The model itself (preprocessing, encoding, LIF, network, card, inference) is `etouch_tools.snn`;
this package sits above it and is what `train`, `adapt`, `evaluate` and `study` use.
"""
