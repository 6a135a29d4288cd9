"""`plots.sweep_scores` over the representation axis of a sweep: a row per representation."""

from __future__ import annotations

import pytest

pytest.importorskip("matplotlib")

from mdssb import plots  # noqa: E402


def rows_of(representations=None, qs=(0.3, 0.5)):
    """Sweep rows over l_seg x m_sim x q (x representation), each with its own scores."""
    out = []
    for l_seg in (50, 100):
        for m_sim in ("auto", 1e-3):
            for q in qs:
                for rep in representations or (None,):
                    row = {"l_seg": l_seg, "m_sim": m_sim, "q": q, "compactness": 0.4,
                           "explained": round(0.01 * len(out), 2), "stability": None,
                           "n_primitives": len(out)}
                    if rep is not None:
                        row["representation"] = rep
                    out.append(row)
    return out


def panels(fig):
    """Per row of panels, its y label and the values the first panel writes in its cells."""
    first = fig.axes[::len(plots._SWEEP_SCORES)]
    return [(ax.get_ylabel(), sorted(t.get_text() for t in ax.texts)) for ax in first]


def test_a_sweep_of_the_papers_representation_is_drawn_as_before():
    # Rows made before the axis existed, and rows that name "shape": the same figure.
    for rows in (rows_of(), rows_of(["shape"])):
        fig = plots.sweep_scores(rows)
        assert len(fig.axes) == 2 * len(plots._SWEEP_SCORES)
        assert [label for label, _ in panels(fig)] == ["l_seg (samples), q = 0.3",
                                                       "l_seg (samples), q = 0.5"]


def test_each_representation_has_rows_of_its_own_and_no_cell_is_drawn_twice():
    rows = rows_of(["shape", "spectrum"])
    fig = plots.sweep_scores(rows)
    assert len(fig.axes) == 4 * len(plots._SWEEP_SCORES)
    drawn = panels(fig)
    assert [label for label, _ in drawn] == [
        "shape\nl_seg (samples), q = 0.3", "shape\nl_seg (samples), q = 0.5",
        "spectrum\nl_seg (samples), q = 0.3", "spectrum\nl_seg (samples), q = 0.5"]
    # Each panel shows the explained share of its own four points, and of no other.
    for (_, texts), (rep, q) in zip(drawn, [("shape", 0.3), ("shape", 0.5),
                                            ("spectrum", 0.3), ("spectrum", 0.5)], strict=True):
        mine = [r["explained"] for r in rows if r["representation"] == rep and r["q"] == q]
        assert texts == sorted(f"{v:.0%}" for v in mine)


def test_a_sweep_of_one_other_representation_says_which():
    fig = plots.sweep_scores(rows_of(["spectrum+level"], qs=(0.5,)))
    assert [label for label, _ in panels(fig)] == ["spectrum+level\nl_seg (samples), q = 0.5"]


def test_stability_left_unmeasured_is_said_not_left_grey():
    index = [key for key, *_ in plots._SWEEP_SCORES].index("stability")
    unmeasured = plots.sweep_scores(rows_of(qs=(0.5,)))  # one recording: stability None
    texts = [t.get_text() for t in unmeasured.axes[index].texts]
    assert texts == ["not measured:\nneeds 2 or more recordings"]
    measured = plots.sweep_scores([{**r, "stability": 0.8} for r in rows_of(qs=(0.5,))])
    assert "not measured" not in " ".join(t.get_text() for t in measured.axes[index].texts)
