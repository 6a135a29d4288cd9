"""Parameter sweeps: every grid point fitted and scored the same way."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from mdssb import MDSSB, sweep


@pytest.fixture(scope="module")
def rows(fitted, expert_features):
    m = fitted.m_sim_
    return sweep(expert_features, l_seg=[50, 100], m_sim=[m / 4, m, 4 * m], q=[0.5],
                 n_bootstrap=2)


def test_every_point_of_the_grid_in_order_with_its_scores(rows, fitted):
    m = fitted.m_sim_
    assert [(r["l_seg"], r["m_sim"]) for r in rows] == [
        (l_seg, s) for l_seg in (50, 100) for s in (m / 4, m, 4 * m)]
    for r in rows:
        assert 0.0 <= r["explained"] <= 1.0
        assert r["compactness"] is None or 0.0 <= r["compactness"] < 1.0  # below m_sim
        assert -1.0 <= r["stability"] <= 1.0
        assert r["n_primitives"] == len(r["kinds"])


def test_a_looser_threshold_gives_fewer_clusters(rows):
    for l_seg in (50, 100):
        clusters = [r["n_clusters"] for r in rows if r["l_seg"] == l_seg]
        assert clusters[0] > clusters[-1]  # m_sim / 4 against 4 m_sim


def test_a_point_scores_the_fit_it_describes(rows, fitted, expert_features):
    row = next(r for r in rows if r["l_seg"] == 100 and r["m_sim"] == fitted.m_sim_)
    model = MDSSB(m_sim=fitted.m_sim_, n_bootstrap=0).fit(expert_features)
    explained = sum(int((s >= 0).sum()) for s in model.sample_labels_) / sum(model.n_samples_)
    assert row["explained"] == pytest.approx(explained)
    assert row["n_clusters"] == len(model.clusters_)
    assert row["kinds"] == [p.kind for p in model.primitives_]


def test_points_run_in_parallel_give_the_same_rows(fitted, expert_features):
    grid = {"l_seg": [100], "m_sim": [fitted.m_sim_, 2 * fitted.m_sim_], "q": [0.3, 0.6],
            "n_bootstrap": 1}
    alone = sweep(expert_features[:20], **grid)
    with ProcessPoolExecutor(2) as pool:
        parallel = sweep(expert_features[:20], **grid, map_=pool.map)
    # Bit for bit: each point runs the same function on the same arrays, only in another
    # process of the same machine.
    assert parallel == alone


@pytest.mark.parametrize("grid, field", [({"l_seg": []}, "l_seg"), ({"q": 0.5}, "q"),
                                         ({"m_sim": [0.01, -1]}, "m_sim"),
                                         ({"l_seg": [100, 1]}, "l_seg")])
def test_a_bad_grid_is_refused_naming_the_axis(expert_features, grid, field):
    with pytest.raises(ValueError, match=f"^{field}: "):
        sweep(expert_features[:5], **grid)


def test_auto_is_a_point_like_any_other(expert_features):
    (row,) = sweep(expert_features[:20], m_sim=["auto"], n_bootstrap=0)
    assert row["m_sim"] == "auto" and row["m_sim_used"] > 0 and row["stability"] is None
    assert np.isfinite(row["explained"])


def test_the_sweep_figure_draws_every_score_of_every_point(rows, tmp_path):
    from mdssb import plots

    fig = plots.sweep_scores(rows)
    panels = [ax for ax in fig.axes if ax.get_title()]
    assert len(panels) == 4  # one q: one row of four scores
    cells = {t.get_text() for ax in panels for t in ax.texts}
    assert f"{rows[0]['explained']:.0%}" in cells
    assert f"{rows[-1]['stability']:.2f}" in cells
    assert [t.get_text() for t in panels[0].get_yticklabels()] == ["50", "100"]
    plots.save(fig, tmp_path / "sweep.png")
    assert (tmp_path / "sweep.png").read_bytes()[:4] == b"\x89PNG"
    assert plots.sweep_scores([]).axes  # an empty sweep says so instead of failing
