"""The built distribution works outside the source tree: `mdssb migrate` included."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_the_wheel_carries_the_migrations_and_migrates_a_database(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", str(ROOT),
                    "-w", str(tmp_path / "dist")], check=True, capture_output=True,
                   timeout=300)
    wheel = next((tmp_path / "dist").glob("mdssb-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {"migrations/env.py", "migrations/script.py.mako",
            "migrations/versions/0003_live_sessions.py"} <= names
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                    str(site), str(wheel)], check=True, capture_output=True, timeout=300)
    # Run from elsewhere with the installed copy first on the path, so neither the
    # source tree nor the editable install can supply the migrations.
    code = ("import service, sys; from service import migrate; "
            "assert service.__file__.startswith(sys.argv[2]), service.__file__; "
            "migrate.upgrade(sys.argv[1]); print(migrate.current(sys.argv[1]))")
    out = subprocess.run([sys.executable, "-c", code, f"sqlite:///{tmp_path / 'x.db'}",
                          str(site)], cwd=tmp_path, env={"PYTHONPATH": str(site)},
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "0003"
