"""docker-compose.yml: valid to Compose itself, and the topology docs/operations.md describes.

No container engine runs here; `docker-compose config` (Debian's docker-compose
package, which .ci/run installs) checks the file against the Compose schema, resolves
the YAML anchors and the ${...} variables, and prints the configuration Compose would
run, which the topology tests read.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
COMPOSE_FILE = ROOT / "docker-compose.yml"
MDSSB_SERVICES = ("migrate", "service", "worker")
# Variables the file reads; cleared so that the defaults in the file are what is tested.
_FILE_VARIABLES = ("MDSSB_TOKENS", "POSTGRES_PASSWORD", "MDSSB_PUBLISHED_PORT",
                   "MDSSB_PUBLISHED_ZENOH_PORT", "MDSSB_WORKER_SLOTS", "DASK_DASHBOARD_PORT",
                   "MDSSB_DASK_JOBS", "COMPOSE_FILE", "COMPOSE_PROFILES",
                   "COMPOSE_PROJECT_NAME")


@pytest.fixture(scope="module")
def compose() -> str:
    tool = shutil.which("docker-compose")
    if tool is None:
        pytest.fail("docker-compose is not installed, and it validates docker-compose.yml: "
                    "apt-get install --no-install-recommends docker-compose (Debian's "
                    "package; needs no container engine; .ci/run installs it)")
    return tool


def run_config(compose: str, path: Path = COMPOSE_FILE, **env: str):
    environment = {k: v for k, v in os.environ.items() if k not in _FILE_VARIABLES}
    environment.update(env)
    return subprocess.run(
        # With the dask profile on, Compose v2 lists its services too (v1 always does).
        [compose, "--file", str(path), "--project-directory", str(ROOT), "--profile", "dask",
         "config"],
        capture_output=True, text=True, env=environment, timeout=120)


@pytest.fixture(scope="module")
def config(compose) -> dict:
    result = run_config(compose, MDSSB_TOKENS="admin:a,researcher:r,student:s")
    assert result.returncode == 0, result.stderr
    return yaml.safe_load(result.stdout)


@pytest.fixture(scope="module")
def services(config) -> dict:
    return config["services"]


def environment(service: dict) -> dict:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.partition("=")[::2] for item in env)
    return {k: str(v) for k, v in env.items()}


def command(service: dict) -> list[str]:
    value = service.get("command") or []
    return value.split() if isinstance(value, str) else [str(v) for v in value]


def healthcheck(service: dict) -> str:
    test = service.get("healthcheck", {}).get("test")
    assert test, f"no health check: {service}"
    return " ".join(test) if isinstance(test, list) else test


def test_the_file_is_valid_compose(config):
    assert set(config["services"]) >= {"postgres", *MDSSB_SERVICES}


def test_the_validator_rejects_a_broken_file(compose, tmp_path):
    # A misspelt condition parses as YAML; only Compose's own schema catches it.
    broken = tmp_path / "docker-compose.yml"
    broken.write_text(COMPOSE_FILE.read_text().replace(
        "service_completed_successfully", "service_completed", 1))
    result = run_config(compose, broken, MDSSB_TOKENS="admin:a")
    assert result.returncode != 0
    assert "service_completed" in result.stderr


def test_the_service_refuses_to_start_without_tokens(compose):
    # Published beyond loopback, the API must not run unauthenticated.
    result = run_config(compose)
    assert result.returncode != 0
    assert "MDSSB_TOKENS" in result.stderr


DASK_SERVICES = ("dask-dispatcher", "dask-scheduler", "dask-worker")


def test_the_services_and_the_dask_profile(services):
    assert set(services) == {"postgres", "migrate", "service", "worker", *DASK_SERVICES}
    for name in ("postgres", *MDSSB_SERVICES):
        assert not services[name].get("profiles"), name
    for name in DASK_SERVICES:
        assert services[name]["profiles"] == ["dask"]
    assert command(services["dask-scheduler"])[:2] == ["dask", "scheduler"]
    worker = command(services["dask-worker"])
    assert worker[:2] == ["dask", "worker"] and "tcp://dask-scheduler:8786" in worker
    assert worker[worker.index("--preload") + 1] == "service.jobs.dask_executor"
    assert services["dask-worker"]["deploy"]["replicas"] == 2


def test_only_the_dask_dispatcher_sends_jobs_to_the_cluster(services):
    dispatcher = services["dask-dispatcher"]
    assert command(dispatcher)[:2] == ["mdssb", "worker"]
    env = environment(dispatcher)
    assert env["MDSSB_EXECUTOR"] == "tcp://dask-scheduler:8786"
    assert int(env["MDSSB_WORKERS"]) >= 1
    assert env["MDSSB_DATABASE_URL"] == environment(services["service"])["MDSSB_DATABASE_URL"]
    depends = dispatcher["depends_on"]
    assert depends["migrate"]["condition"] == "service_completed_successfully"
    assert "dask-scheduler" in depends
    for name, service in services.items():
        if name != "dask-dispatcher":
            assert "MDSSB_EXECUTOR" not in environment(service), name


def test_migrations_run_once_before_the_service_and_the_workers(services):
    runs_migrate = [name for name, s in services.items()
                    if command(s)[:2] == ["mdssb", "migrate"]]
    assert runs_migrate == ["migrate"]
    assert services["migrate"].get("restart", "no") == "no"
    assert "deploy" not in services["migrate"]
    assert services["migrate"]["depends_on"]["postgres"]["condition"] == "service_healthy"
    for name in ("service", "worker"):
        depends = services[name]["depends_on"]
        assert depends["migrate"]["condition"] == "service_completed_successfully", name
        assert depends["postgres"]["condition"] == "service_healthy", name


def test_the_api_runs_no_jobs_and_the_workers_run_them(services):
    serve = command(services["service"])
    assert serve[:2] == ["mdssb", "serve"]
    assert serve[serve.index("--workers") + 1] == "0"
    assert command(services["worker"])[:2] == ["mdssb", "worker"]
    assert services["worker"]["deploy"]["replicas"] == 2
    assert int(environment(services["worker"])["MDSSB_WORKERS"]) >= 1


def test_every_mdssb_process_uses_the_one_postgresql_database(services):
    urls = {name: environment(services[name]).get("MDSSB_DATABASE_URL")
            for name in MDSSB_SERVICES}
    assert len(set(urls.values())) == 1, urls
    url = urls["service"]
    postgres = environment(services["postgres"])
    assert url == (f"postgresql+psycopg://{postgres['POSTGRES_USER']}:"
                   f"{postgres['POSTGRES_PASSWORD']}@postgres:5432/{postgres['POSTGRES_DB']}")
    images = {services[name]["image"] for name in MDSSB_SERVICES}
    assert len(images) == 1, images


def test_health_checks(services):
    assert "pg_isready" in healthcheck(services["postgres"])
    assert "/readyz" in healthcheck(services["service"])


def test_ports_and_listen_addresses(services):
    service = services["service"]
    published = {int(p["target"]): int(p["published"]) for p in service["ports"]}
    assert published == {8000: 8000, 7447: 7447, 7448: 7448}
    # The labelling process the service starts listens on its port + 1 (published above).
    assert service["environment"]["MDSSB_LIVE_PROCESSES"] == "2"
    serve = command(service)
    assert serve[serve.index("--host") + 1] == "0.0.0.0"
    assert serve[serve.index("--zenoh-listen") + 1] == "tcp/0.0.0.0:7447"
    assert environment(service)["MDSSB_TOKENS"] == "admin:a,researcher:r,student:s"
    for name in ("postgres", "worker", "migrate"):
        assert not services[name].get("ports"), name


def test_data_lives_in_named_volumes(config, services):
    assert {"pg-data", "mdssb-data"} <= set(config["volumes"])

    def mounts(service):
        out = {}
        for v in service.get("volumes", []):
            if isinstance(v, str):
                source, target = v.split(":")[:2]
            else:
                source, target = v["source"], v["target"]
            out[target] = source
        return out

    assert mounts(services["postgres"])["/var/lib/postgresql/data"] == "pg-data"
    for name in MDSSB_SERVICES:
        assert mounts(services[name])["/data"] == "mdssb-data", name
        assert environment(services[name])["MDSSB_DATA_DIR"] == "/data", name


def test_every_mdssb_image_is_built_from_the_project(services):
    dockerfile = (ROOT / "Dockerfile").read_text().splitlines()
    assert "FROM python:3.11-slim" in dockerfile
    for name in (*MDSSB_SERVICES, *DASK_SERVICES):
        build = services[name]["build"]
        assert Path(build["context"]).resolve() == ROOT, name
    assert "dask" in services["dask-scheduler"]["build"]["args"]["EXTRAS"].split(",")
