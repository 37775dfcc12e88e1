"""`etouch-tools export-model`: the SNN as a NIR graph for neuromorphic toolchains."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from etouch_tools.cli._app import app, console, guarded, warn
from etouch_tools.cli._options import from_config
from etouch_tools.export.nir import NirExportConfig  # its fields are the options: defaults and help live there once


@app.command("export-model")
@guarded
def export_model(
    model_dir: Annotated[Path | None, typer.Argument(help="Model directory (model.safetensors + model.json); default: the shipped model.",
                                                     show_default=False)] = None,
    *,
    nir_path: Annotated[Path, typer.Option("--nir", help="NIR file to write (HDF5, read with nir.read).")],
    target: str = from_config(NirExportConfig, "target", "--for"),
    dt_s: float | None = from_config(NirExportConfig, "dt_s", "--dt-s"),
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing output file.")] = False,
) -> None:
    """Write the SNN as a NIR graph (neuromorphic interchange); spikes verified in snnTorch's, SpikingJelly's and Norse's importers.

    input -> Affine -> LIF -> Affine -> LIF -> output, with the LIF parameters mapped so that a forward-Euler consumer at step dt decays, integrates and fires as this project does (docs/neuromorphic.md: which tool chain gives the same spikes).

    The rate coding and preprocessing stay in the model card; the file's metadata names the card (model id, weights and card sha256).

    Exit code 1 on a bad model or an existing output (without --overwrite).
    """
    from etouch_tools.export.nir import export_nir, target_named
    from etouch_tools.snn import load_model

    target_named(target)  # a wrong name is one line before the model is read
    model = load_model(model_dir)
    s = export_nir(model, nir_path, target=target, dt_s=dt_s, overwrite=overwrite)
    if not s.beta_exact:
        warn(f"beta {model.beta} has no float32 tau at dt {s.dt_s} s that a float32 Euler consumer turns back into beta exactly")
    shape = " -> ".join([str(s.layers[0][0])] + [f"{n} LIF" for _, n in s.layers])
    console.print(f"wrote {s.path} ({s.size_bytes} bytes): {model.model_id}, {shape}, for {s.target}, dt {s.dt_s:g} s", highlight=False, soft_wrap=True)
