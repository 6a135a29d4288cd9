"""The built distribution works outside the source tree: `mdssb migrate` included."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

from alembic.script import ScriptDirectory

from service.store import migrate

ROOT = Path(__file__).resolve().parent.parent


def test_the_wheel_carries_the_migrations_and_migrates_a_database(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", str(ROOT),
                    "-w", str(tmp_path / "dist")], check=True, capture_output=True,
                   timeout=300)
    wheel = next((tmp_path / "dist").glob("mdssb-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    revisions = {f"migrations/versions/{p.name}"
                 for p in (ROOT / "migrations" / "versions").glob("0*.py")}
    assert {"migrations/env.py", "migrations/script.py.mako", *revisions} <= names
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                    str(site), str(wheel)], check=True, capture_output=True, timeout=300)
    # Run from elsewhere with the installed copy first on the path, so neither the
    # source tree nor the editable install can supply the migrations.
    code = ("import service, sys; from service.store import migrate; "
            "assert service.__file__.startswith(sys.argv[2]), service.__file__; "
            "migrate.upgrade(sys.argv[1]); print(migrate.current(sys.argv[1]))")
    out = subprocess.run([sys.executable, "-c", code, f"sqlite:///{tmp_path / 'x.db'}",
                          str(site)], cwd=tmp_path, env={"PYTHONPATH": str(site)},
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    head = ScriptDirectory.from_config(migrate.alembic_config("sqlite://")).get_current_head()
    assert out.stdout.strip() == head
