"""Figures in a teacher's words: anatomical axes, primitive names, the unexplained share,
warnings where the evidence is thin, and a layout without overlapping text."""

from __future__ import annotations

import copy
import itertools

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from matplotlib import colors as mcolors  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402
from matplotlib.text import Text  # noqa: E402

from mdssb import CHANNEL_LABELS, MDSSB, analysis, plots, preprocess, synthetic  # noqa: E402

#: The figures a teacher reads, by the dispatcher's names.
TEACHER_FIGURES = ("library", "primitive-0", "occurrence", "prevalence", "fourier")
#: Words of the researchers' view that must not reach a teacher's.
RESEARCH_WORDS = ("cluster", "about x", "about y", "about z", "rx:", "ry:", "rz:")


@pytest.fixture(scope="module")
def data(figure_library):
    lib, features, groups, model = figure_library
    table = analysis.prevalence(model.sample_labels_, groups, len(model.primitives_),
                                n_bootstrap=100, random_state=0)
    return lib, features, groups, model, table


@pytest.fixture(scope="module")
def single():
    """A library built from one recording."""
    lib = synthetic.library(1, seed=5)
    features = [preprocess(e) for e in lib]
    model = MDSSB(m_sim="auto", n_bootstrap=0).fit(features)
    assert model.primitives_, "the fixture needs a primitive"
    return features, [e.group for e in lib], model


def _all_text(artist) -> list[Text]:
    return [t for t in artist.findobj(Text) if t.get_text().strip()]


def _words(artist) -> str:
    """Every text of a figure (or axes), whitespace folded: wrapped titles read whole."""
    return " ".join(" ".join(t.get_text().split()) for t in _all_text(artist))


def _legend_labels(fig) -> list[str]:
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    return [t.get_text() for legend in legends for t in legend.get_texts()]


def _warnings(fig) -> list[Text]:
    return [t for t in fig.findobj(Text) if t.get_gid() == "evidence-warning"]


def _drawn_texts(fig):
    """Each text the figure draws, with its extent in pixels (drawn: ticks outside the
    view are not)."""
    seen = []
    original = Text.draw

    def draw(self, renderer):
        original(self, renderer)
        if self.get_visible() and self.get_text().strip():
            seen.append((self, self.get_window_extent(renderer)))

    Text.draw = draw
    try:
        FigureCanvasAgg(fig).draw()
    finally:
        Text.draw = original
    return seen


def _figure(name, data, **kw):
    _, features, groups, model, table = data
    if name != "fourier":
        kw.setdefault("table", table)
    return plots.figure(name, model, features, groups, **kw)


# -- anatomical names ------------------------------------------------------------------


@pytest.mark.parametrize("name", ["library", "primitive-0", "fourier", "segmentation-0"])
def test_channels_are_named_by_what_the_tooth_does(data, name):
    model = data[3]
    fig = _figure(name, data)
    text = _words(fig)
    for c in model.channels_:
        # In the panel titles (wrapped) and, with the code for researchers, in the key.
        assert f"{CHANNEL_LABELS[c]} [{c}]" in text, c
    if name != "fourier":
        labels = _legend_labels(fig)
        for c in model.channels_:
            assert f"{CHANNEL_LABELS[c]} [{c}]" in labels, c
    for word in ("about x", "about y", "about z", "rx:", "ry:", "rz:"):
        assert word not in text


def test_panel_titles_put_the_axis_on_a_second_line(data):
    fig = _figure("primitive-0", data)
    titles = [ax.get_title() for ax in fig.axes]
    assert "twisting\n(about the long axis) [rz]" in titles
    assert "rocking bucco-lingually\n(about the mesio-distal axis) [rx]" in titles


# -- primitive names and no clusters ---------------------------------------------------


@pytest.mark.parametrize("name", TEACHER_FIGURES)
def test_teacher_figures_say_nothing_of_clusters(data, name):
    text = _words(_figure(name, data)).lower()
    for word in RESEARCH_WORDS:
        assert word not in text, (name, word)


def test_library_names_each_primitive(data):
    model = data[3]
    fig = _figure("library", data)
    headings = [sub.get_suptitle() for sub in fig.subfigs]
    assert [h.split("  ·  ")[0] for h in headings] == [p.name for p in model.primitives_[:8]]
    assert not any(f"Primitive {p.id}" in _words(fig) for p in model.primitives_)


def test_primitive_figure_is_titled_by_its_name(data):
    model = data[3]
    for p in model.primitives_[:3]:
        fig = _figure(f"primitive-{p.id}", data)
        assert fig.get_suptitle().split("  ·  ")[0] == p.name


def test_occurrence_pies_are_titled_by_name(data):
    model = data[3]
    fig = _figure("occurrence", data)
    titles = [ax.get_title() for ax in fig.axes]
    assert titles[-len(model.primitives_):] == [p.name for p in model.primitives_]


def test_prevalence_columns_are_named_and_end_with_unexplained(data):
    model = data[3]
    fig = _figure("prevalence", data)
    ticks = [t.get_text() for t in fig.axes[0].get_xticklabels()]
    assert ticks == [p.name for p in model.primitives_] + ["unexplained"]


def test_segmentation_teacher_panel_names_primitives_and_clusters_stay_in_the_strip(data):
    _, features, _, model, _ = data
    k = max(range(len(features)), key=lambda i: len(set(model.sample_labels_[i].tolist())))
    fig = _figure(f"segmentation-{k}", data)
    top, strip = fig.axes[0], fig.axes[1]
    present = sorted({int(v) for v in model.sample_labels_[k] if v >= 0})
    names = {p.id: p.name for p in model.primitives_}
    legend = [t.get_text() for t in top.get_legend().get_texts()]
    short = {p: plots._initials(names[p]) for p in present}
    assert [label.split(" (")[0] for label in legend] == [names[p] for p in present] + [
        "unexplained"]
    # The names over the instances: whole, kind over number, or initials where narrow,
    # which the legend then spells out ("twist 1 (T1)").
    bands = {" ".join(t.get_text().split()) for t in top.texts}
    assert bands and bands <= {names[p] for p in present} | set(short.values())
    for p in present:
        if short[p] in bands:
            assert f"{names[p]} ({short[p]})" in legend
    assert "unexplained" in top.get_title(loc="left")
    # Only the researchers' strip speaks of clusters; it says it is theirs.
    strip_texts = {id(t) for t in _all_text(strip)}
    outside = [t.get_text() for t in _all_text(fig) if id(t) not in strip_texts]
    assert not any("cluster" in t.lower() for t in outside)
    assert strip.get_title(loc="left").startswith("researcher view: clusters per window")
    assert any(t.startswith("cluster ") for t in
               [t.get_text() for t in strip.get_legend().get_texts()])


def test_names_are_made_from_the_kinds_when_primitives_have_none(data):
    _, features, groups, model, table = data
    unnamed = copy.copy(model)
    unnamed.primitives_ = [copy.copy(p) for p in model.primitives_]
    for p in unnamed.primitives_:
        p.name = ""
    fig = plots.figure("occurrence", unnamed, features, groups)
    assert [ax.get_title() for ax in fig.axes][-len(model.primitives_):] == [
        p.name for p in model.primitives_]
    heatmap = plots.prevalence_heatmap(table, kinds=[p.kind for p in model.primitives_])
    assert [t.get_text() for t in heatmap.axes[0].get_xticklabels()][:-1] == [
        p.name for p in model.primitives_]
    anonymous = plots.prevalence_heatmap(table)
    assert [t.get_text() for t in anonymous.axes[0].get_xticklabels()][0] == "primitive 0"


# -- the unexplained share -------------------------------------------------------------


def _column(ax, x) -> list[str]:
    """The cell texts of one heatmap column, top to bottom."""
    cells = sorted((t for t in ax.texts if t.get_position()[0] == x),
                   key=lambda t: t.get_position()[1])
    return [t.get_text() for t in cells]


def test_prevalence_unexplained_column_has_the_tables_shares_and_intervals(data):
    table = data[4]
    fig = plots.prevalence_heatmap(table, kinds=[p.kind for p in data[3].primitives_])
    ax = fig.axes[0]
    last = len(table["primitives"])
    expected = []
    for g in range(len(table["groups"])):
        v, lo, hi = (100 * table[k][g] for k in ("unexplained", "unexplained_ci_low",
                                                  "unexplained_ci_high"))
        text = f"{plots._percent(v)}%"
        if not (np.isclose(lo, v) and np.isclose(hi, v)):
            text += f"\n[{plots._percent(lo)}–{plots._percent(hi)}]"
        expected.append(text)
    assert _column(ax, last) == expected
    assert any("[" in t for t in expected)  # the fixture's shares do have intervals
    # With it, each row sums to 100%.
    rows = np.array(table["values"]).sum(axis=1) + np.array(table["unexplained"])
    assert np.allclose(rows, 1.0)
    # Capped, the unexplained column stays the last, with the same values.
    capped = plots.prevalence_heatmap(table, max_primitives=2)
    assert [t.get_text() for t in capped.axes[0].get_xticklabels()][-1] == "unexplained"
    assert _column(capped.axes[0], 3) == expected


def test_a_table_stored_without_unexplained_shares_gets_the_rest_of_the_row(data):
    table = {k: v for k, v in data[4].items() if not k.startswith("unexplained")}
    fig = plots.prevalence_heatmap(table)
    ax = fig.axes[0]
    rest = 100 - 100 * np.array(table["values"]).sum(axis=1)
    assert _column(ax, len(table["primitives"])) == [f"{plots._percent(v)}%" for v in rest]
    assert "stored without its unexplained shares" in _words(fig)
    assert "without an interval" in _words(fig)


def _unexplained_axes(fig):
    [ax] = [ax for ax in fig.axes if ax.get_title().startswith("unexplained")]
    return ax


def test_occurrence_shows_each_groups_unexplained_share(data):
    _, _, groups, model, _ = data
    fig = _figure("occurrence", data)
    ax = _unexplained_axes(fig)
    expected = analysis.occurrence(model.primitives_, groups, model.sample_labels_)
    widths = [bar.get_width() for bar in ax.patches if isinstance(bar, Rectangle)]
    assert np.allclose(widths, 100 * np.array(expected["unexplained"]))
    assert [t.get_text() for t in ax.get_yticklabels()] == expected["groups"]
    assert {t.get_text() for t in ax.texts} == {
        f"{plots._percent(100 * v)}%" for v in expected["unexplained"]}


def test_occurrence_without_sample_labels_leaves_the_panel_out(data):
    _, _, groups, model, _ = data
    bare = copy.copy(model)
    del bare.sample_labels_
    fig = plots.occurrence_pies(bare, groups)
    assert len(fig.axes) == len(model.primitives_)
    assert "unexplained" not in _words(fig)


# -- warnings where the evidence is thin -----------------------------------------------


@pytest.mark.parametrize("name", ["library", "occurrence", "prevalence"])
def test_a_library_of_one_recording_says_so(single, name):
    features, groups, model = single
    fig = plots.figure(name, model, features, groups,
                       **({"n_bootstrap": 20} if name == "prevalence" else {}))
    warned = _warnings(fig)
    assert warned and all(mcolors.same_color(t.get_color(), plots.WARNING_COLOR)
                          for t in warned)
    text = " ".join(" ".join(t.get_text().split()) for t in warned)
    assert "The library has only 1 recording" in text
    assert "cannot compare tooth groups" in text
    # Drawn inside the figure, under everything else.
    for t, box in _drawn_texts(fig):
        if t.get_gid() == "evidence-warning":
            assert box.x0 >= 0 and box.x1 <= fig.bbox.width
            assert box.y1 < min(b.y0 for a, b in _drawn_texts(fig) if a is fig._suptitle)


def test_warnings_follow_evidence_warnings_and_name_wide_intervals(data):
    _, _, groups, model, table = data
    expected = analysis.evidence_warnings(groups, model.primitives_, table)
    assert any(w["code"] == "wide_interval" for w in expected)
    for name in ("library", "occurrence", "prevalence"):
        fig = _figure(name, data)
        drawn = [" ".join(t.get_text().lstrip("• ").split()) for t in _warnings(fig)]
        assert drawn[0] == "Where the evidence is thin"
        shown = expected[: plots._MAX_WARNINGS - (len(expected) > plots._MAX_WARNINGS)]
        assert drawn[1 : 1 + len(shown)] == [w["message"] for w in shown], name
        if len(expected) > plots._MAX_WARNINGS:
            rest = len(expected) - len(shown)
            assert drawn[-1].startswith(f"... and {rest} more:")
    # Without the table, the library's figure warns of counts only.
    _, features, groups, model, _ = data
    fig = plots.figure("library", model, features, groups, max_primitives=1)
    text = " ".join(t.get_text() for t in _warnings(fig))
    assert "anywhere in" not in text and "recordings of canines" in text


def test_prevalence_marks_the_cells_whose_interval_is_wide(data):
    _, _, groups, model, table = data
    wide = [w for w in analysis.evidence_warnings(groups, model.primitives_, table)
            if w["code"] == "wide_interval"]
    fig = _figure("prevalence", data)
    borders = [p for p in fig.axes[0].patches if isinstance(p, Rectangle)
               and not p.get_fill()]
    assert len(borders) == len(wide)
    for w in wide:
        g, p = table["groups"].index(w["group"]), w["primitive"]
        assert any(np.allclose(b.get_xy(), (p - 0.45, g - 0.45)) for b in borders)
    assert "interval is wider than the share" in _words(fig)


def test_a_primitive_with_few_instances_is_warned_about_in_its_figure(data):
    _, features, groups, model, _ = data
    few = copy.copy(model)
    few.primitives_ = [copy.copy(p) for p in model.primitives_]
    few.primitives_[0].instances = list(model.primitives_[0].instances[:2])
    fig = plots.figure("primitive-0", few, features, groups)
    text = " ".join(t.get_text() for t in _warnings(fig))
    assert f"{model.primitives_[0].name} has only 2 instances" in text
    assert not _warnings(plots.figure("primitive-1", few, features, groups))


def test_given_warnings_replace_the_computed_ones(data):
    _, features, groups, model, _ = data
    fig = plots.primitive_library(model, features, groups, max_primitives=1,
                                  warnings=["Recorded on a phantom jaw."])
    assert [t.get_text() for t in _warnings(fig)][1:] == ["• Recorded on a phantom jaw."]
    assert not _warnings(plots.primitive_library(model, features, groups,
                                                 max_primitives=1, warnings=[]))


# -- layout ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", [*TEACHER_FIGURES, "segmentation-0"])
def test_no_text_overlaps_or_leaves_the_figure(data, name):
    fig = _figure(name, data)
    drawn = _drawn_texts(fig)
    width, height = fig.bbox.width, fig.bbox.height
    for t, box in drawn:
        assert box.x0 >= -1 and box.x1 <= width + 1, (name, t.get_text())
        assert box.y0 >= -1 and box.y1 <= height + 1, (name, t.get_text())
    for (a, box_a), (b, box_b) in itertools.combinations(drawn, 2):
        dx = min(box_a.x1, box_b.x1) - max(box_a.x0, box_b.x0)
        dy = min(box_a.y1, box_b.y1) - max(box_a.y0, box_b.y0)
        assert dx <= 1 or dy <= 1, (name, a.get_text(), b.get_text())


@pytest.mark.parametrize("name", [*TEACHER_FIGURES, "segmentation-0"])
def test_text_is_readable_on_a_1280_px_wide_screen(data, name):
    """Shown 1280 px wide, no text is smaller than 9 px (and the teachers' 10 px)."""
    fig = _figure(name, data)
    scale = 1280 / (fig.get_figwidth() * 72)  # px per point at that width
    for t, _ in _drawn_texts(fig):
        assert t.get_fontsize() * scale >= 9.0, (name, t.get_text(), t.get_fontsize())


def test_one_recording_figures_lay_out_cleanly(single):
    features, groups, model = single
    for name in ("library", "occurrence", "prevalence", "segmentation-0"):
        fig = plots.figure(name, model, features, groups)
        drawn = _drawn_texts(fig)
        for (a, box_a), (b, box_b) in itertools.combinations(drawn, 2):
            dx = min(box_a.x1, box_b.x1) - max(box_a.x0, box_b.x0)
            dy = min(box_a.y1, box_b.y1) - max(box_a.y0, box_b.y0)
            assert dx <= 1 or dy <= 1, (name, a.get_text(), b.get_text())
        assert all(box.x1 <= fig.bbox.width + 1 for _, box in drawn), name
