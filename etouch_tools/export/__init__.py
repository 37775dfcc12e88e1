"""The trained model out to other tool chains: `nir` writes it as a NIR graph (export-model).

A layer above `snn/` (the model): it reads a model and writes a file, nothing below imports it.
"""
