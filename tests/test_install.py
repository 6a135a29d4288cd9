"""What ``pip install .`` gives: the library on numpy and scipy alone, and an ``mdssb``
command that says which extra to install instead of failing with a traceback."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: What the ``service`` and ``plots`` extras bring, as import names (starlette comes with
#: FastAPI), none of which the library may need.
EXTRA_MODULES = ("fastapi", "starlette", "pydantic", "pydantic_settings", "sqlalchemy",
                 "alembic", "zenoh", "httpx", "msgspec", "uvicorn", "matplotlib")

# Put first on sys.meta_path, so these packages look uninstalled to everything after it.
_BLOCKER = f"""
import sys

class _NotInstalled:
    blocked = frozenset({EXTRA_MODULES!r})

    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in self.blocked:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        return None

sys.meta_path.insert(0, _NotInstalled())
assert not _NotInstalled.blocked & set(sys.modules), "imported before the blocker"
"""


def without_extras(code: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter in which none of `EXTRA_MODULES` imports."""
    return subprocess.run([sys.executable, "-c", _BLOCKER + textwrap.dedent(code)],
                          cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def test_the_base_install_depends_on_numpy_and_scipy_only():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    names = {requirement.split("==")[0].split("[")[0].strip().lower()
             for requirement in project["dependencies"]}
    assert names == {"numpy", "scipy"}
    extras = project["optional-dependencies"]
    assert {"service", "plots", "postgres", "dask", "dev"} <= set(extras)
    assert project["scripts"]["mdssb"] == "service.cli:main"


def test_the_command_checks_for_every_package_of_the_service_extra():
    from importlib.metadata import packages_distributions

    from service.cli import SERVICE_EXTRA

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = {requirement.split("==")[0].split("[")[0].strip().lower()
              for requirement in project["optional-dependencies"]["service"]}
    provided = packages_distributions()
    checked = {dist.lower() for name in SERVICE_EXTRA for dist in provided.get(name, ())}
    assert wanted <= checked, wanted - checked


def test_the_blocker_blocks():
    out = without_extras("import fastapi")
    assert out.returncode == 1 and "ModuleNotFoundError" in out.stderr


def test_the_library_imports_and_fits_without_the_extras():
    out = without_extras("""
        import importlib
        import pkgutil

        import mdssb
        from mdssb import MDSSB, preprocess_many, synthetic

        names = sorted(f"mdssb.{m.name}" for m in pkgutil.iter_modules(mdssb.__path__))
        assert "mdssb.stream" in names and "mdssb.plots" in names, names
        for name in names:
            if name != "mdssb.plots":
                importlib.import_module(name)
        model = MDSSB(m_sim="auto", n_bootstrap=0).fit(
            preprocess_many(synthetic.library(12, seed=3)))
        print(len(names) - 1, "modules;", len(model.primitives_), "primitives")
    """)
    assert out.returncode == 0, out.stderr
    assert "primitives" in out.stdout


@pytest.mark.parametrize("command", ["serve", "worker", "migrate", "demo"])
def test_a_service_command_without_the_service_extra_says_what_to_install(command):
    out = without_extras(f"""
        from service.cli import main

        raise SystemExit(main([{command!r}]))
    """)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert f"mdssb {command}" in lines[0] and "pip install 'mdssb[service]'" in lines[0]
    assert ("clients/python[live]" in lines[0]) == (command == "demo")


def test_the_command_tools_name_the_client_sdk_too():
    out = without_extras("""
        from service.cli import main

        raise SystemExit(main(["import", "/nonexistent"]))
    """)
    assert out.returncode == 2, out.stderr
    assert "mdssb import" in out.stderr and "mdssb[service]" in out.stderr
    assert "pip install -e 'clients/python[live]'" in out.stderr


def test_help_works_without_the_service_extra():
    out = without_extras("""
        from service.cli import main

        main(["--help"])
    """)
    assert out.returncode == 0, out.stderr
    assert "serve" in out.stdout and "demo" in out.stdout
