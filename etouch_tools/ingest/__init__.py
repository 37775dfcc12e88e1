"""Importing foreign tactile datasets (npz/csv captures + manifest.csv) as session files.

    from etouch_tools.ingest import import_dataset, read_manifest
    report = import_dataset("real-dev/", "out/", label_map=None)   # out/sessions/*.mcap, out/manifest.csv
"""

from etouch_tools.ingest.captures import Capture, parse_grid, read_capture
from etouch_tools.ingest.importer import ImportOptions, ImportReport, capture_frames, import_dataset
from etouch_tools.ingest.labels import LabelMap
from etouch_tools.dataset_dir import read_manifest, write_manifest

__all__ = [
    "Capture",
    "ImportOptions",
    "ImportReport",
    "LabelMap",
    "capture_frames",
    "import_dataset",
    "parse_grid",
    "read_capture",
    "read_manifest",
    "write_manifest",
]
