"""`mdssb --help`: every option says its default and the environment variable it
overrides, taken from the settings; `--log-level warning` quiets the frameworks too."""

from __future__ import annotations

import argparse
import re

import pytest
from support import kill_all, start_service

from service import cli
from service.live.transport import free_port
from service.settings import Settings


def subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = cli.build_parser()
    (commands,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(commands.choices)


def help_of(command: str, capsys) -> str:
    with pytest.raises(SystemExit) as exit:
        cli.main([command, "--help"])
    assert exit.value.code == 0
    # One option's help is wrapped over several lines: one line per option.
    return re.sub(r"\n {10,}", " ", capsys.readouterr().out)


def test_serve_lists_each_option_with_its_environment_variable_and_default(capsys):
    text = help_of("serve", capsys)
    prefix = Settings.model_config["env_prefix"]
    options = [a for a in subcommands()["serve"]._actions if a.dest != "help"]
    assert {a.dest for a in options} == {*cli._FLAGS, "log_level"}
    for action in options:
        flag = action.option_strings[0]
        line = next(line for line in text.splitlines() if line.lstrip().startswith(flag))
        env = f"{prefix}{action.dest.upper()}"
        assert f"(env {env}" in line, line
        if action.dest in Settings.model_fields:
            field = Settings.model_fields[action.dest]
            assert field.description.rstrip(".") in line, line
            if field.default is not None:
                assert f"default {cli._shown(field.default)})" in line, line
    assert "(env MDSSB_PORT; default 8000)" in text
    assert "(env MDSSB_DATA_DIR; default ./mdssb-data)" in text
    assert "(env MDSSB_LOG_LEVEL; default info)" in text


def test_every_option_of_every_command_says_its_default(capsys):
    for name, parser in subcommands().items():
        for action in parser._actions:
            if action.dest == "help" or not action.option_strings:
                continue
            assert action.help, (name, action.dest)
            assert re.search(r"default|required", action.help), (name, action.dest,
                                                                action.help)


def test_import_help_describes_the_format_and_points_to_the_docs(capsys):
    with pytest.raises(SystemExit):
        cli.main(["import", "--help"])
    text = capsys.readouterr().out
    # Laid out as written, not re-wrapped.
    assert "  qw, qx, qy, qz    the forceps' orientation, a unit quaternion\n" in text
    assert "  successful        true or false" in text
    assert "docs/import.md" in text and "examples/recordings" in text


def test_a_bad_log_level_from_the_environment_is_named(monkeypatch, capsys):
    monkeypatch.setenv("MDSSB_LOG_LEVEL", "loud")
    assert cli.main(["serve"]) == 2
    assert "MDSSB_LOG_LEVEL: 'loud' is not one of" in capsys.readouterr().err


def test_a_quieter_log_level_quiets_the_frameworks_at_start_up(tmp_path):
    # What `make demo` starts: `mdssb serve --log-level warning`. Alembic's plugin and
    # migration lines, uvicorn's and the service's own INFO lines are not printed.
    log = tmp_path / "serve.log"
    with log.open("w") as out:
        process = start_service(tmp_path / "data", free_port(), workers=1,
                                zenoh_port=free_port(), log=out)
        kill_all(process)
    lines = log.read_text().splitlines()
    assert not [line for line in lines if line.startswith("INFO")], lines
    assert any("no MDSSB_TOKENS configured" in line for line in lines), lines
