"""What a classified file says about how it was made: the provenance metadata and the model card.

Written here only, for `classify` and `record --classify` alike (same keys, same attachment name),
so re-classifying any classified file replaces both.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from etouch_tools import __version__
from etouch_tools import wellknown as wk
from etouch_tools.classify.rewrite import MODEL_CARD_ATTACHMENT

MetadataFn = Callable[[str, dict[str, str]], None]  # (name, values)
AttachmentFn = Callable[[str, str, bytes, int], None]  # (name, media type, data, log time ns)


def identity(model, plan, options, *, behaviour_table: dict, source: Path | None = None) -> dict[str, Any]:
    """The provenance values that decide what `classify` writes for an input: the model, the
    options (window, hop, seed, backend, behaviour with its resolved class map), the session format
    and the input's size and mtime. An output whose provenance holds all of them is up to date
    (`--skip-existing`): one of an older format is not."""
    values: dict[str, Any] = {
        "model_id": model.model_id,
        "model_sha256": model.weights_sha256,
        "encoder_seed": plan.seed,
        "window_s": plan.window_ns / 1e9,
        "hop_s": plan.hop_ns / 1e9,
        "window_steps": plan.window_steps,
        "hop_steps": plan.hop_steps,
        "step_ns": plan.step_ns,
        "inference_backend": options.backend,
        "behaviour": {**asdict(options.behaviour), "map": behaviour_table},
        "format_version": wk.FORMAT_VERSION,
    }
    if source is not None:
        st = source.stat()
        values.update(input_size_bytes=st.st_size, input_mtime_ns=st.st_mtime_ns)
    return values


def provenance(model, plan, options, stream, *, tool: str, source: Path | None = None) -> dict[str, str]:
    key = identity(model, plan, options, behaviour_table=stream.behaviour.table_json(), source=source)
    run = {
        "windows": len(stream.class_ids),
        "frames": stream.frames,
        "tool": tool,
        "tool_version": __version__,
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "preprocessing_notes": list(stream.prep.notes),
        "responses": {k: g.name for k, g in stream.behaviour.table.items()},
    }
    order = ("model_id", "model_sha256", "encoder_seed", "window_s", "hop_s", "window_steps", "hop_steps", "step_ns",
             "inference_backend", "windows", "frames", "tool", "tool_version", "created_utc", "preprocessing_notes",
             "behaviour", "responses", "format_version")  # the record's key order (format 1: "gestures", no version)
    values = {k: key[k] if k in key else run[k] for k in order}
    if source is not None:  # what `classify --skip-existing` compares against the input
        values.update(source_file=source.name, input_size_bytes=key["input_size_bytes"], input_mtime_ns=key["input_mtime_ns"])
    return encode(values)


def encode(values: dict[str, Any]) -> dict[str, str]:
    """Metadata values as MCAP stores them: strings as they are, everything else as JSON."""
    return {k: v if isinstance(v, str) else json.dumps(v) for k, v in values.items()}


def write_provenance(add_metadata: MetadataFn, add_attachment: AttachmentFn, model, plan, options, stream, *,
                     tool: str, source: Path | None = None, log_time_ns: int | None = None) -> None:
    """The provenance record and the model card attachment, through the caller's writer."""
    add_metadata(wk.METADATA_PROVENANCE, provenance(model, plan, options, stream, tool=tool, source=source))
    add_attachment(MODEL_CARD_ATTACHMENT, "application/json", bytes(model.card_bytes),
                   time.time_ns() if log_time_ns is None else log_time_ns)
