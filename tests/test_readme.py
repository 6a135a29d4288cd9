"""The README's examples run as pasted: its Python blocks, its commands, its sample data.

The library blocks run in one namespace, in order, as cells of a notebook (on a library
of 12 synthetic extractions instead of 110, to keep the test short); the SDK block runs
alone, against a real `mdssb serve` started as the other end-to-end tests start one.
Shell blocks are not run, but every ``mdssb`` command in them must parse, and every
``make`` target must exist.
"""

from __future__ import annotations

import importlib.util
import re
import shlex
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from mdssb import synthetic

sys.path.insert(0, str(Path(__file__).parent / "service"))
from support import kill_all, start_service  # noqa: E402

from service import cli  # noqa: E402
from service.live.transport import free_port  # noqa: E402
from service.tools import importer  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
BLOCK = re.compile(r"^```(\w+)\n(.*?)^```", re.DOTALL | re.MULTILINE)
PYTHON = [code for lang, code in BLOCK.findall(README) if lang == "python"]
SDK = [code for code in PYTHON if "mdssb_client" in code]
LIBRARY = [code for code in PYTHON if code not in SDK]
SHELL = [code for lang, code in BLOCK.findall(README) if lang == "sh"]
SMALL_LIBRARY = 12


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    """A service starting in the background while the library blocks run; its URL."""
    with ThreadPoolExecutor(1) as pool:
        starting = pool.submit(start_service, tmp_path_factory.mktemp("readme"), free_port(),
                               workers=1, zenoh_port=free_port())
        yield starting
        if starting.exception() is None:
            kill_all(starting.result())


def test_the_readme_has_the_blocks_this_test_runs():
    assert len(LIBRARY) >= 2 and len(SDK) == 1
    assert "127.0.0.1:8000" in SDK[0]


def test_the_library_blocks_run_in_order_as_a_notebook(service, tmp_path, monkeypatch):
    library = synthetic.library
    monkeypatch.setattr(synthetic, "library",
                        lambda n=110, **kw: library(min(n, SMALL_LIBRARY), **kw))
    monkeypatch.chdir(tmp_path)  # the figures it writes
    namespace: dict = {"__name__": "__readme__"}
    for k, code in enumerate(LIBRARY):  # nothing is given: an undefined name fails it
        exec(compile(code, f"README.md python block {k + 1}", "exec"), namespace)
    assert namespace["model"].primitives_
    assert (tmp_path / "library.png").exists() and (tmp_path / "sweep.png").exists()


def test_the_sdk_block_runs_as_pasted_against_a_running_service(service, tmp_path,
                                                                 monkeypatch, capsys):
    process = service.result()
    url = process.args[process.args.index("--port") + 1]
    monkeypatch.chdir(tmp_path)
    code = SDK[0].replace("127.0.0.1:8000", f"127.0.0.1:{url}")
    namespace: dict = {"__name__": "__readme__"}
    exec(compile(code, "README.md SDK block", "exec"), namespace)
    final = namespace["final"]
    assert final.state == "ended" and final.counts.stored == len(namespace["student"].t)
    assert final.feedback["sentences"]
    assert (tmp_path / "prevalence.png").read_bytes()[:4] == b"\x89PNG"
    assert "of your motion matched" in capsys.readouterr().out


def _commands(block: str):
    """Each command line of a shell block, continuation lines joined, comments dropped."""
    for line in block.replace("\\\n", " ").splitlines():
        words = shlex.split(line, comments=True)
        if words:
            yield words


def test_every_command_in_the_readme_exists(capsys):
    makefile = (ROOT / "Makefile").read_text()
    seen = set()
    for block in SHELL:
        for words in _commands(block):
            if words[0] == "make":
                assert re.search(rf"^{re.escape(words[1])}:", makefile, re.MULTILINE), words
            mdssb = [k for k, w in enumerate(words) if w == "mdssb" or w.endswith("/mdssb")]
            if not mdssb:
                continue
            args = words[mdssb[0] + 1:]
            try:
                cli.build_parser().parse_args(args)
            except SystemExit as e:  # --help exits with 0; an unknown option with 2
                assert e.code == 0, f"{' '.join(words)}: {capsys.readouterr().err}"
            seen.add(args[0])
    assert {"serve", "worker", "migrate", "import", "replay", "demo"} <= seen
    # The installed command itself, as the README runs it.
    command = Path(sys.executable).with_name("mdssb")
    out = subprocess.run([str(command), "import", "--help"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert "docs/import.md" in out.stdout and "qw, qx, qy, qz" in out.stdout


def test_the_sample_recordings_are_what_their_script_makes_and_import_cleanly(tmp_path):
    spec = importlib.util.spec_from_file_location("make_recordings",
                                                  ROOT / "examples" / "make_recordings.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    shipped = ROOT / "examples" / "recordings"
    for path in script.write(tmp_path):
        assert path.read_bytes() == (shipped / path.name).read_bytes(), path.name
    planned, problems = importer.plan(shipped)
    assert problems == [] and len(planned) == 3
    assert (ROOT / "docs" / "import.md").exists()
