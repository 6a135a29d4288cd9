from mdssb import demo


def test_demo_tells_the_whole_library_story(tmp_path, capsys):
    assert demo.main(["--extractions", "24", "--seed", "2", "--figures", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for part in ("Expert library: 24", "m_sim chosen", "primitive", "Prevalence", "incisor",
                 "unexplained", "By movement", "twist 1", "Live:", "for researchers):",
                 "Feedback:", "the recommended movement is twisting",
                 "of motion were labelled"):
        assert part in out, part
    table = out.split("primitive  ")[1].split("\n\n")[0].splitlines()[2:]
    assert table and all(row.split()[0] in ("twist", "rock", "rock+twist") for row in table)
    written = sorted(p.name for p in tmp_path.iterdir())
    assert "library.png" in written and "prevalence.png" in written
    assert all((tmp_path / name).stat().st_size > 10_000 for name in written)
