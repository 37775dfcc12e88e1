"""Write docs/foxglove-layout.json: the Foxglove layout of a session (`etouch_tools.view.foxglove`).

    python scripts/make_foxglove_layout.py [OUT]      # needs the [foxglove] extra (foxglove-sdk)
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from etouch_tools.session.atomic import write_text  # noqa: E402
from etouch_tools.view.foxglove import layout_json  # noqa: E402

if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / "docs" / "foxglove-layout.json"
    write_text(out, layout_json(), overwrite=True)
    print(f"wrote {out}")
