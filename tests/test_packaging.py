"""The built distribution works outside the source tree: `mdssb migrate` included, the
web view and its vendored assets with their licences, and its metadata asks for numpy
and scipy alone unless an extra is named."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from email.parser import Parser
from pathlib import Path

import pytest
from alembic.script import ScriptDirectory

from service.store import migrate

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    dist = tmp_path_factory.mktemp("dist")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", str(ROOT),
                    "-w", str(dist)], check=True, capture_output=True, timeout=300)
    return next(dist.glob("mdssb-*.whl"))


def test_the_wheel_requires_numpy_and_scipy_and_the_rest_by_extra(wheel):
    with zipfile.ZipFile(wheel) as archive:
        name = next(n for n in archive.namelist() if n.endswith(".dist-info/METADATA"))
        metadata = Parser().parsestr(archive.read(name).decode())
    always, by_extra = set(), {}
    for requirement in metadata.get_all("Requires-Dist"):
        spec, _, marker = requirement.partition(";")
        project = spec.split("==")[0].split("[")[0].strip().lower()
        if marker:
            extra = marker.split("extra ==")[1].strip().strip("'\"")
            by_extra.setdefault(extra, set()).add(project)
        else:
            always.add(project)
    assert always == {"numpy", "scipy"}
    assert {"fastapi", "sqlalchemy", "eclipse-zenoh", "matplotlib"} <= by_extra["service"]
    assert by_extra["plots"] == {"matplotlib"}
    assert {"service", "plots", "postgres", "dask", "dev"} <= set(metadata.get_all(
        "Provides-Extra"))


def test_the_wheel_carries_the_migrations_and_migrates_a_database(wheel, tmp_path):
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


def test_the_wheel_carries_the_web_view_and_its_vendored_assets(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    static = ROOT / "service" / "web" / "static"
    shipped = {f"service/web/static/{p.relative_to(static).as_posix()}"
               for p in static.rglob("*") if p.is_file()}
    assert {"service/web/static/index.html", "service/web/static/style.css",
            "service/web/static/js/core.js", "service/web/static/js/app.js",
            "service/web/static/vendor/swagger-ui-dist/swagger-ui-bundle.js",
            "service/web/static/vendor/swagger-ui-dist/swagger-ui.css",
            "service/web/static/vendor/swagger-ui-dist/LICENSE",
            "service/web/static/vendor/redoc/bundles/redoc.standalone.js",
            "service/web/static/vendor/redoc/LICENSE"} <= shipped
    assert shipped <= names, sorted(shipped - names)
