from mdssb import demo


def test_demo_tells_the_whole_library_story(tmp_path, capsys):
    assert demo.main(["--extractions", "24", "--seed", "2", "--figures", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for part in ("Expert library: 24", "m_sim chosen", "primitive", "Prevalence", "incisor",
                 "Live:", "windows:", "Feedback:", "The experts"):
        assert part in out
    written = sorted(p.name for p in tmp_path.iterdir())
    assert "library.png" in written and "prevalence.png" in written
    assert all((tmp_path / name).stat().st_size > 10_000 for name in written)
