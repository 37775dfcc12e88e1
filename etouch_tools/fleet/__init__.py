"""Many files: `classify_many` classifies session files on the local engine (this process or a pool
of worker processes) or on a Ray cluster, skips outputs that are up to date and writes the
decisions as a Parquet dataset.

    from etouch_tools.fleet import classify_many
    reports = classify_many(["sessions/"], model=load_model(None), out_dir=Path("out"), engine="ray", workers=2)

Ray is imported only when the Ray engine runs (extra `[fleet]`); everything else needs no Ray.
"""

from etouch_tools.fleet.run import InterruptedRun, RunStart, classify_many
from etouch_tools.fleet.work import RunKey, check_engine_options, process_file, up_to_date

__all__ = ["InterruptedRun", "RunKey", "RunStart", "check_engine_options", "classify_many", "process_file", "up_to_date"]
