"""The installed package finds its schemas without the source tree, and `python -m` works."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import etouch_tools


def test_schemas_are_found_from_any_directory(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    code = (
        "import etouch_tools; from etouch_tools.session import codec; d = codec.msg_dir(); "
        "print(etouch_tools.__file__); print(d); print(sorted(p.name for p in d.iterdir())); "
        "print(sorted(p.name for p in (d.parent / 'v1').glob('*.msg')))"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, check=True)
    package_file, where, names, v1_names = done.stdout.splitlines()
    assert names == str(sorted(f"{n}.msg" for n in (
        "BehaviourCommand", "ClassEstimate", "SkinLayout", "SpikeRaster", "TactileFrame", "TouchLabel")))
    assert v1_names == str(["BehaviourCommand.msg", "EmotionEstimate.msg"])  # format 1's, still read
    package_dir = Path(package_file).resolve().parent
    if "site-packages" in package_dir.parts:  # a wheel install carries the .msg files inside the package
        assert Path(where).is_relative_to(package_dir / "_schemas")
    else:  # an editable install reads the source tree
        assert Path(where).is_relative_to(package_dir.parent / "schemas")


def test_python_dash_m_runs_the_cli() -> None:
    done = subprocess.run([sys.executable, "-m", "etouch_tools", "--version"], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == f"etouch-tools {etouch_tools.__version__}"
