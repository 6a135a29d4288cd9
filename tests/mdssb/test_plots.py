"""Figures of a fitted model (mdssb.plots): they render, carry their labels, agree on colours."""

from __future__ import annotations

import importlib
import io
import sys

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from matplotlib import colors as mcolors  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from mdssb import MDSSB, analysis, plots, synthetic  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def data(figure_library):
    return figure_library


@pytest.fixture(scope="module")
def empty_model(data):
    """A fitted model whose mining found nothing (the library stripped after fitting)."""
    _, features, _, _ = data
    model = MDSSB(m_sim=5e-4).fit(features)
    model.primitives_ = []
    model.sample_labels_ = [np.full(n, -1, dtype=np.int64) for n in model.n_samples_]
    return model


def _explained(model) -> int:
    """The shortest training extraction with a primitive in it (cheap to draw)."""
    return min((i for i, s in enumerate(model.sample_labels_) if (s >= 0).any()),
               key=lambda i: len(model.sample_labels_[i]))


def _texts(fig: Figure) -> str:
    """Every piece of text in a figure, subfigures and legends included."""
    return "\n".join(t.get_text() for t in fig.findobj(lambda a: hasattr(a, "get_text")))


def _check_renders(fig: Figure) -> None:
    png = plots.render(fig, "png")
    assert png.startswith(PNG_MAGIC)
    svg = plots.render(fig, "svg")
    assert b"<svg" in svg[:2000]


def _rgba(color) -> tuple:
    return tuple(np.round(mcolors.to_rgba(color)[:3], 4))


def _line_colours(ax) -> set:
    found = set()
    for artist in ax.collections:
        if isinstance(artist, LineCollection):
            found |= {_rgba(c) for c in artist.get_colors()}
    for line in ax.get_lines():
        found.add(_rgba(line.get_color()))
    return found


# -- colours ---------------------------------------------------------------------------


def test_colours_are_fixed_per_id_and_unlabelled_is_grey():
    assert plots.primitive_color(0) == plots.primitive_color(0)
    assert len({plots.primitive_color(i) for i in range(18)}) == 18
    assert len({plots.cluster_color(i) for i in range(27)}) == 27
    assert plots.primitive_color(-1) == plots.cluster_color(-1) == plots.UNLABELLED_COLOR
    assert plots.UNLABELLED_COLOR not in {plots.primitive_color(i) for i in range(40)}
    assert len({plots.group_color(g) for g in ("incisor", "canine", "premolar", "molar")}) == 4


# -- figures ---------------------------------------------------------------------------


def test_primitive_overlay(data):
    _, features, _, model = data
    p = model.primitives_[0]
    fig = plots.primitive_overlay(model, p.id, features, max_instances=20)
    assert isinstance(fig, Figure)
    assert len(fig.axes) == len(model.channels_) + 1
    text = _texts(fig)
    assert fig.get_suptitle().startswith(p.name) and "cluster" not in text
    assert f"{len(p.instances)} instances" in text and "(showing 20)" in text
    assert "combined" in text and "time from instance centre (s)" in text
    assert "rotation (rad)" in text
    _check_renders(fig)


def test_primitive_overlay_in_degrees_scales_the_mean(data):
    _, features, _, model = data
    rad = plots.primitive_overlay(model, 0, features)
    deg = plots.primitive_overlay(model, 0, features, unit="deg")
    assert "rotation (°)" in _texts(deg)
    top_rad = np.abs(rad.axes[0].get_lines()[0].get_ydata()).max()
    top_deg = np.abs(deg.axes[0].get_lines()[0].get_ydata()).max()
    assert top_deg == pytest.approx(top_rad * 180 / np.pi)
    with pytest.raises(ValueError, match="unit"):
        plots.primitive_overlay(model, 0, features, unit="furlong")


def test_primitive_overlay_without_features_draws_the_mean(data):
    _, _, _, model = data
    fig = plots.primitive_overlay(model, 0)
    assert fig.axes[0].get_lines()
    assert not any(isinstance(c, LineCollection) for c in fig.axes[0].collections)


def test_primitive_overlay_unknown_id(data):
    _, features, _, model = data
    with pytest.raises(ValueError, match="no primitive 999"):
        plots.primitive_overlay(model, 999, features)


def test_primitive_library_layout_and_cap(data):
    _, features, groups, model = data
    n_p, d = len(model.primitives_), len(model.channels_)
    fig = plots.primitive_library(model, features, groups, max_instances=5)
    assert len(fig.axes) == min(n_p, 8) * (d + 2)
    text = _texts(fig)
    assert "Movement primitive library" in text and "occurrence" in text
    for g in set(groups):
        assert g in text
    for p in model.primitives_[:8]:
        assert f"{p.name}  ·  " in text

    capped = plots.primitive_library(model, features, groups, max_primitives=1,
                                     max_instances=10)
    assert len(capped.axes) == d + 2
    assert f"first 1 of {n_p} primitives" in _texts(capped)
    _check_renders(capped)
    without_pies = plots.primitive_library(model, features, None, max_primitives=1)
    assert len(without_pies.axes) == d + 1
    with pytest.raises(ValueError, match="max_primitives"):
        plots.primitive_library(model, features, groups, max_primitives=0)


def test_occurrence_pies(data):
    _, _, groups, model = data
    fig = plots.occurrence_pies(model, groups)
    assert len(fig.axes) == len(model.primitives_) + 1  # and the unexplained shares
    text = _texts(fig)
    for p in model.primitives_:
        assert p.name in text
    table = analysis.occurrence(model.primitives_, groups)
    for g in table["groups"]:
        assert g in text
    _check_renders(fig)
    with pytest.raises(ValueError, match="groups"):
        plots.occurrence_pies(model, groups[:1])


def test_prevalence_heatmap(data):
    _, _, groups, model = data
    table = analysis.prevalence(model.sample_labels_, groups, len(model.primitives_),
                                n_bootstrap=50)
    kinds = [p.kind for p in model.primitives_]
    fig = plots.prevalence_heatmap(table, kinds=kinds)
    assert len(fig.axes) == 2  # heatmap and colour bar
    text = _texts(fig)
    values = np.array(table["values"])
    g, p = np.unravel_index(np.argmax(values), values.shape)
    v, lo, hi = (100 * table[k][g][p] for k in ("values", "ci_low", "ci_high"))
    assert v >= 10 and lo < v < hi  # a clear cell, printed like "32%" over "[25–40]"
    assert f"{v:.0f}%\n[{plots._percent(lo)}–{plots._percent(hi)}]" in text
    assert kinds[0] in text and "share of the group's motion (%)" in text
    for name in table["groups"]:
        assert name in text
    _check_renders(fig)
    # More primitives than columns: the rest is summed into one neutral column.
    capped = plots.prevalence_heatmap(table, kinds=kinds, max_primitives=2)
    assert f"{len(kinds) - 2} more\nprimitives" in _texts(capped)
    with pytest.raises(ValueError, match="kinds"):
        plots.prevalence_heatmap(table, kinds=kinds + ["extra"])


def test_fourier_grid(data):
    _, features, groups, model = data
    table = analysis.fourier_baseline(features, groups, model.channels_)
    fig = plots.fourier_grid(table)
    assert len(fig.axes) == len(table["groups"]) * len(table["channels"])
    text = _texts(fig)
    assert "frequency (rad/s)" in text
    assert fig.axes[0].get_shared_x_axes().joined(fig.axes[0], fig.axes[-1])
    assert fig.axes[0].get_shared_y_axes().joined(fig.axes[0], fig.axes[-1])
    hz = plots.fourier_grid(table, unit="Hz")
    assert "frequency (Hz)" in _texts(hz)
    assert hz.axes[0].get_xlim()[1] == pytest.approx(fig.axes[0].get_xlim()[1] / (2 * np.pi))
    _check_renders(fig)
    with pytest.raises(ValueError, match="unit"):
        plots.fourier_grid(table, unit="rpm")


def test_segmentation(data):
    lib, features, _, model = data
    k = _explained(model)
    fig = plots.segmentation(model, features, k)
    assert len(fig.axes) == 2
    text = _texts(fig)
    assert "time (s)" in text and "movement primitives" in text and "clusters" in text
    assert "rotation (rad)" in text
    truth = lib[k].truth[: len(features[k])]
    striped = plots.segmentation(model, features, k, truth=truth,
                                 truth_names=synthetic.MOTIONS)
    assert len(striped.axes) == 3
    assert "ground truth" in _texts(striped)
    _check_renders(striped)
    with pytest.raises(ValueError, match="out of range"):
        plots.segmentation(model, features, len(features))


def test_segmentation_of_new_data_uses_predict(data):
    _, features, _, model = data
    fig = plots.segmentation(model, [features[0][:-7]], 0)
    assert len(fig.axes) == 2


def test_same_primitive_same_colour_in_overlay_and_segmentation(data):
    _, features, _, model = data
    k = _explained(model)
    present = sorted(set(model.sample_labels_[k][model.sample_labels_[k] >= 0].tolist()))
    seg = plots.segmentation(model, features, k)
    seg_colours = _line_colours(seg.axes[0])
    for pid in present:
        overlay = plots.primitive_overlay(model, pid, features)
        overlay_colours = _line_colours(overlay.axes[0])
        assert overlay_colours == {_rgba(plots.primitive_color(pid))}
        assert _rgba(plots.primitive_color(pid)) in seg_colours
    assert _rgba(plots.UNLABELLED_COLOR) in seg_colours or all(model.sample_labels_[k] >= 0)
    # Bottom panel: coloured by cluster.
    clusters = {int(c) for c in model.segment_labels_[k]}
    assert {_rgba(plots.cluster_color(c)) for c in clusters} <= _line_colours(seg.axes[1])


# -- dispatcher ------------------------------------------------------------------------


def test_figure_names_and_dispatcher(data):
    _, features, groups, model = data
    assert set(plots.FIGURE_NAMES) == {"library", "primitive-<id>", "occurrence",
                                       "prevalence", "fourier", "segmentation-<index>"}
    names = plots.available_figures(model)
    assert "primitive-0" in names and f"segmentation-{len(features) - 1}" in names
    options = {"library": {"max_primitives": 2}, "prevalence": {"n_bootstrap": 20},
               "fourier": {"n_grid": 50}, "primitive-0": {"max_instances": 5}}
    for name in ("library", "primitive-0", "occurrence", "prevalence", "fourier",
                 "segmentation-0"):
        fig = plots.figure(name, model, features, groups, **options.get(name, {}))
        assert isinstance(fig, Figure) and fig.axes, name
        if name == "primitive-0":
            assert len(fig.axes) == len(model.channels_) + 1
        if name == "segmentation-0":
            assert f"Extraction 0 ({groups[0]})" in _texts(fig)


@pytest.mark.parametrize("name", ["nonsense", "primitive-", "segmentation-x", "Library2"])
def test_dispatcher_rejects_unknown_names(data, name):
    _, features, groups, model = data
    with pytest.raises(ValueError, match="valid names") as info:
        plots.figure(name, model, features, groups)
    for valid in ("library", "occurrence", "prevalence", "fourier", "primitive-<id>",
                  "segmentation-<index>"):
        assert valid in str(info.value)


def test_dispatcher_rejects_out_of_range_ids(data):
    _, features, groups, model = data
    with pytest.raises(ValueError, match="no primitive"):
        plots.figure("primitive-99", model, features, groups)
    with pytest.raises(ValueError, match="out of range"):
        plots.figure(f"segmentation-{len(features)}", model, features, groups)
    with pytest.raises(ValueError, match="groups"):
        plots.figure("occurrence", model, features, None)


# -- a model without primitives --------------------------------------------------------


def test_zero_primitives_still_render(data, empty_model):
    _, features, groups, _ = data
    for name in ("library", "occurrence", "prevalence", "segmentation-0"):
        fig = plots.figure(name, empty_model, features, groups,
                           **({"n_bootstrap": 0} if name == "prevalence" else {}))
        assert plots.render(fig, "png").startswith(PNG_MAGIC), name
        text = _texts(fig)
        assert "no primitives" in text or "no movement primitives" in text, name
    assert plots.available_figures(empty_model, 0) == ["library", "occurrence", "prevalence",
                                                       "fourier"]
    with pytest.raises(ValueError, match="no primitives"):
        plots.figure("primitive-0", empty_model, features, groups)


# -- saving ----------------------------------------------------------------------------


def test_figures_render_from_threads(data):
    """No pyplot state: figures built and rendered in parallel match serial ones."""
    from concurrent.futures import ThreadPoolExecutor

    _, _, groups, model = data
    table = analysis.prevalence(model.sample_labels_, groups, len(model.primitives_),
                                n_bootstrap=0)

    def draw(n):
        return plots.render(plots.prevalence_heatmap(table, max_primitives=n), "png")

    serial = [draw(n) for n in (1, 2)]
    with ThreadPoolExecutor(2) as pool:
        assert list(pool.map(draw, (1, 2))) == serial


def test_save_to_path_and_file(tmp_path):
    fig = Figure(figsize=(2.0, 1.0))
    fig.add_subplot().plot([0, 1], [1, 0])
    plots.save(fig, tmp_path / "a.png")
    plots.save(fig, str(tmp_path / "a.svg"))
    png = (tmp_path / "a.png").read_bytes()
    assert png.startswith(PNG_MAGIC)
    assert int.from_bytes(png[16:20], "big") == round(fig.get_figwidth() * 150)  # 150 dpi
    assert b"<svg" in (tmp_path / "a.svg").read_bytes()[:2000]
    buffer = io.BytesIO()
    plots.save(fig, buffer, format="svg")
    assert b"<svg" in buffer.getvalue()[:2000]
    with pytest.raises(ValueError, match="format"):
        plots.save(fig, tmp_path / "a.jpg")
    with pytest.raises(ValueError, match="format"):
        plots.render(fig, "pdf")


def test_import_without_matplotlib_says_how_to_install(monkeypatch):
    monkeypatch.delitem(sys.modules, "mdssb.plots")
    for name in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(ImportError, match=r"mdssb\[plots\]"):
        importlib.import_module("mdssb.plots")
