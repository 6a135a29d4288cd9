"""Lecture-ready figures of a fitted MDSSB model (the optional ``plots`` extra).

Every function returns a :class:`matplotlib.figure.Figure` built directly, without
pyplot and its global figure manager, so figures can be made from several threads of a
server at once. :func:`save` writes a figure to a path or file as PNG (150 dpi) or SVG;
:func:`render` returns the bytes.

Colours are fixed functions of an id, so one primitive (or cluster, or tooth group) has
the same colour in every figure: :func:`primitive_color`, :func:`cluster_color`,
:func:`group_color`. Unlabelled samples and outlier segments are light grey.

The figures are written for teachers: a channel is named by what the tooth does
(:data:`mdssb.CHANNEL_LABELS`, with the channel code in brackets for researchers,
"twisting (about the long axis) [rz]"), a primitive by its name (``Primitive.name``,
"twist 1"), and what no primitive explains is shown as "unexplained". Cluster ids appear
in one place only, the researcher strip at the bottom of the ``segmentation-<index>``
figure. The ``library``, ``primitive-<id>``, ``occurrence`` and ``prevalence`` figures
end with the :func:`mdssb.analysis.evidence_warnings` that concern them, in amber, under
the figure: where the library has too few recordings for its shares to be trusted.

Examples
--------
>>> from mdssb import MDSSB, plots, preprocess_many, synthetic
>>> lib = synthetic.library(6, seed=1)
>>> features = preprocess_many(lib)
>>> model = MDSSB(m_sim="auto", n_bootstrap=0).fit(features)
>>> fig = plots.figure("library", model, features, [e.group for e in lib])
>>> plots.save(fig, "library.png")  # doctest: +SKIP
"""

from __future__ import annotations

import io
import os
import re
import textwrap

import numpy as np

try:
    import matplotlib
    from matplotlib import colors as mcolors
    from matplotlib import patheffects
    from matplotlib.backends.backend_agg import RendererAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import FancyBboxPatch, Patch, Rectangle
    from matplotlib.transforms import blended_transform_factory
except ImportError as exc:  # pragma: no cover - exercised with matplotlib hidden
    raise ImportError(
        "mdssb.plots needs matplotlib, which is an optional dependency: "
        "install it with  pip install 'mdssb[plots]'"
    ) from exc

from . import analysis
from ._errors import InputError
from ._preprocess import CHANNEL_LABELS
from ._primitive import primitive_names
from .teeth import GROUPS

__all__ = [
    "FIGURE_NAMES",
    "UNLABELLED_COLOR",
    "WARNING_COLOR",
    "available_figures",
    "describe_figures",
    "cluster_color",
    "figure",
    "fourier_grid",
    "group_color",
    "occurrence_pies",
    "prevalence_heatmap",
    "primitive_color",
    "primitive_library",
    "primitive_overlay",
    "render",
    "save",
    "segmentation",
    "sweep_scores",
]

#: Figure names served by :func:`figure`, with what each shows.
FIGURE_NAMES = {
    "library": "every primitive (up to max_primitives rows), by name: per-channel and "
               "combined overlay of its instances, mean +-1 s.d., and its occurrence pie "
               "(Fig. 14); warnings where the evidence is thin",
    "primitive-<id>": "one primitive, by name: per-channel and combined overlay of its "
                      "instances; warnings about it",
    "occurrence": "one pie per primitive: share of its instances in each tooth group; "
                  "the share of each group's motion no primitive explains; warnings",
    "prevalence": "tooth groups x primitives heatmap of the share of motion explained, "
                  "with bootstrap confidence intervals, and the unexplained share "
                  "(Fig. 13); warnings where the evidence is thin",
    "fourier": "tooth groups x channels grid of the Fourier + KDE baseline (Fig. 15)",
    "segmentation-<index>": "one training extraction coloured by primitive (top, the "
                            "teachers' view) and a researcher strip coloured by cluster "
                            "per window (bottom) (Figs. 10/11)",
}

#: Colour of unlabelled samples, outlier segments and unexplained time.
UNLABELLED_COLOR = "#d3d3d3"
#: Colour of the warnings where the evidence is thin (dark amber: reads on white).
WARNING_COLOR = "#9a4d00"
_WARNING_FILL = "#fff4e5"
#: Warnings drawn under a figure at most; the rest are counted in one more line.
_MAX_WARNINGS = 6

_FORMATS = ("png", "svg")
_PNG_DPI = 150

# Font sizes (points), set explicitly on every artist: rcParams are process-global and a
# server must not change them, so nothing here reads or writes them.
_TITLE = 14
_SUBTITLE = 11.5
_LABEL = 10.5
_TICK = 9.5
_SMALL = 8.5

# One line style per channel (the paper's convention); dash-dot before dotted because the
# third channel, rz, carries the twist and must stay visible.
_LINESTYLES = ("-", "--", "-.", ":")
_QUANTITY = {"r": "rotation", "p": "position", "f": "force", "t": "torque"}
_SI_UNIT = {"r": "rad", "p": "m", "f": "N", "t": "N m"}


# -- colours ---------------------------------------------------------------------------


def _palette_primitives() -> tuple[str, ...]:
    # tab10 order first (tab20's dark shades), then tab20's light shades; the grey pair is
    # left out so no primitive can be mistaken for unlabelled time.
    tab20 = matplotlib.colormaps["tab20"].colors
    dark = [c for i, c in enumerate(tab20[0::2]) if i != 7]
    light = [c for i, c in enumerate(tab20[1::2]) if i != 7]
    return tuple(mcolors.to_hex(c) for c in dark + light)


def _palette_clusters() -> tuple[str, ...]:
    # tab20b and tab20c hold nine chromatic hues of four shades each (tab20c's last hue is
    # grey and is left out). Walking hue by hue within a shade keeps neighbouring ids far
    # apart in colour.
    shades = list(matplotlib.colormaps["tab20b"].colors) + list(
        matplotlib.colormaps["tab20c"].colors[:16]
    )
    hues = [shades[4 * h : 4 * h + 4] for h in range(9)]
    order = [hue[s] for s in (1, 0, 2, 3) for hue in hues]
    return tuple(mcolors.to_hex(c) for c in order)


_PRIMITIVE_COLORS = _palette_primitives()
_CLUSTER_COLORS = _palette_clusters()
_GROUP_COLORS = tuple(mcolors.to_hex(c) for c in matplotlib.colormaps["Set2"].colors)
_TRUTH_COLORS = tuple(mcolors.to_hex(c) for c in matplotlib.colormaps["Dark2"].colors)


def _ink(color, factor: float = 0.72) -> str:
    """A darker shade of ``color``, for text that must stay readable on white."""
    return mcolors.to_hex(np.clip(np.array(mcolors.to_rgb(color)) * factor, 0, 1))


def _text_color(color) -> str:
    """``color`` darkened until text in it reads well on white (luminance <= 0.4)."""
    rgb = np.array(mcolors.to_rgb(color))
    luminance = float(rgb @ [0.299, 0.587, 0.114])
    return mcolors.to_hex(rgb * min(1.0, 0.4 / luminance)) if luminance > 0 else "#000000"


def _cycled(palette, index: int) -> str:
    # Past the palette's end the same hues come back darker, so ids up to twice the
    # palette length stay distinct; beyond that colours repeat (the labels tell them apart).
    base = palette[index % len(palette)]
    return base if (index // len(palette)) % 2 == 0 else _ink(base, 0.6)


def primitive_color(pid: int) -> str:
    """Colour of primitive ``pid`` in every figure (hex); light grey for ``-1``.

    Ids 0-9 get tab10's colours (grey excepted), 10-17 tab20's lighter shades, 18-35
    the same hues darker; then colours repeat.

    Examples
    --------
    >>> from mdssb import plots
    >>> plots.primitive_color(0), plots.primitive_color(10), plots.primitive_color(-1)
    ('#1f77b4', '#ffbb78', '#d3d3d3')
    """
    pid = int(pid)
    return UNLABELLED_COLOR if pid < 0 else _cycled(_PRIMITIVE_COLORS, pid)


def cluster_color(cid: int) -> str:
    """Colour of cluster ``cid`` in every figure (hex); light grey for ``-1`` (outlier).

    Drawn from tab20b/tab20c, a palette apart from the primitives' (72 distinct colours).

    Examples
    --------
    >>> from mdssb import plots
    >>> plots.cluster_color(0), plots.cluster_color(-1) == plots.UNLABELLED_COLOR
    ('#5254a3', True)
    """
    cid = int(cid)
    return UNLABELLED_COLOR if cid < 0 else _cycled(_CLUSTER_COLORS, cid)


def group_color(group: str) -> str:
    """Colour of a tooth group (hex): the groups of :data:`mdssb.teeth.GROUPS` in order.

    Examples
    --------
    >>> from mdssb import plots
    >>> plots.group_color("incisor"), plots.group_color("molar")
    ('#66c2a5', '#e78ac3')
    """
    group = str(group)
    if group in GROUPS:
        return _GROUP_COLORS[GROUPS.index(group)]
    # Other names get one of Set2's remaining colours (its last, grey, is left out).
    spare = _GROUP_COLORS[len(GROUPS) : -1]
    return spare[sum(map(ord, group)) % len(spare)]


# -- saving ----------------------------------------------------------------------------


def _format_of(path_or_file, format) -> str:
    if format is None:
        name = path_or_file if isinstance(path_or_file, (str, os.PathLike)) else getattr(
            path_or_file, "name", None)
        suffix = os.path.splitext(os.fspath(name))[1].lstrip(".").lower() if isinstance(
            name, (str, os.PathLike)) else ""
        format = suffix or "png"
    format = str(format).lower()
    if format not in _FORMATS:
        raise InputError("format", f"{format!r} is not supported; choose from {list(_FORMATS)}")
    return format


def save(fig: Figure, path_or_file, format: str | None = None) -> None:
    """Write ``fig`` as PNG (150 dpi) or SVG.

    Parameters
    ----------
    fig : Figure
    path_or_file : str, path-like or binary file object
    format : {"png", "svg"}, optional
        Default: the path's suffix, else PNG.

    Examples
    --------
    >>> from matplotlib.figure import Figure
    >>> from mdssb import plots
    >>> fig = Figure(figsize=(2, 1))
    >>> _ = fig.add_subplot().plot([0, 1], [1, 0])
    >>> import io
    >>> buffer = io.BytesIO()
    >>> plots.save(fig, buffer, format="svg")
    >>> b"<svg" in buffer.getvalue()
    True
    >>> plots.save(fig, "figure.png")  # doctest: +SKIP
    """
    format = _format_of(path_or_file, format)
    options = {"dpi": _PNG_DPI} if format == "png" else {"metadata": {"Date": None}}
    fig.savefig(path_or_file, format=format, facecolor="white", **options)


def render(fig: Figure, format: str = "png") -> bytes:
    """The bytes of ``fig`` as PNG (150 dpi) or SVG.

    Examples
    --------
    >>> from matplotlib.figure import Figure
    >>> from mdssb import plots
    >>> fig = Figure(figsize=(2, 1))
    >>> _ = fig.add_subplot().plot([0, 1], [1, 0])
    >>> plots.render(fig)[:8]
    b'\\x89PNG\\r\\n\\x1a\\n'
    >>> b"<svg" in plots.render(fig, "svg")
    True
    """
    buffer = io.BytesIO()
    save(fig, buffer, format=_format_of(buffer, format))
    return buffer.getvalue()


# -- small helpers ---------------------------------------------------------------------


def _new_figure(width: float, height: float) -> Figure:
    return Figure(figsize=(width, height), layout="constrained", facecolor="white")


def _style(ax, grid: bool = True) -> None:
    ax.tick_params(labelsize=_TICK)
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)
    if grid:
        ax.grid(True, color="0.9", linewidth=0.7)
        ax.set_axisbelow(True)


def _message(ax, text: str) -> None:
    """An explanatory note in place of an empty panel."""
    ax.set_axis_off()
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center",
            fontsize=_LABEL, color="0.35", wrap=True)


def _empty_figure(title: str, text: str, width: float = 8.0, height: float = 3.0) -> Figure:
    fig = _new_figure(width, height)
    fig.suptitle(title, fontsize=_TITLE, fontweight="bold")
    _message(fig.add_subplot(), text)
    return fig


def _check_unit(unit: str) -> str:
    unit = str(unit).lower()
    aliases = {"rad": "rad", "radian": "rad", "radians": "rad",
               "deg": "deg", "degree": "deg", "degrees": "deg"}
    if unit not in aliases:
        raise InputError("unit", f"{unit!r} is not supported; choose 'rad' or 'deg'")
    return aliases[unit]


def _scale(channel: str, unit: str) -> tuple[float, str]:
    """Factor and unit label of one channel."""
    family = channel[:1]
    if family == "r":
        return (180.0 / np.pi, "°") if unit == "deg" else (1.0, "rad")
    return 1.0, _SI_UNIT.get(family, "a.u.")


def _value_label(channels, unit: str) -> str:
    families = {c[:1] for c in channels}
    if len(families) == 1:
        family = families.pop()
        return f"{_QUANTITY.get(family, 'value')} ({_scale(channels[0], unit)[1]})"
    return "value (see panel units)"


def _channel_name(channel: str, code: bool = True) -> str:
    """What a channel means for the tooth, with its code in brackets for researchers:
    ``"twisting (about the long axis) [rz]"`` (:data:`mdssb.CHANNEL_LABELS`)."""
    label = CHANNEL_LABELS.get(channel)
    if label is None:
        return channel
    return f"{label} [{channel}]" if code else label


def _channel_short(channel: str) -> str:
    """The channel's words without the axis in brackets: ``"twisting"``."""
    return CHANNEL_LABELS.get(channel, channel).split(" (")[0]


def _channel_title(channel: str, unit: str, mixed: bool) -> str:
    """A panel title: the channel's words on two lines where they have an axis part."""
    label = CHANNEL_LABELS.get(channel)
    if label is None:
        title = channel
    else:
        head, bracket, axis = label.partition(" (")
        title = f"{head}\n({axis} [{channel}]" if bracket else f"{label} [{channel}]"
    return f"{title} ({_scale(channel, unit)[1]})" if mixed else title


def _names(primitives) -> dict:
    """Each primitive's name by id: ``Primitive.name``, else made from the kinds."""
    made = primitive_names([p.kind for p in primitives])
    return {p.id: (getattr(p, "name", "") or made[k]) for k, p in enumerate(primitives)}


def _name(p, names: dict | None = None) -> str:
    if names is not None and p.id in names:
        return names[p.id]
    return getattr(p, "name", "") or primitive_names([p.kind])[0]


def _energy_words(p) -> str:
    """Where a primitive's motion lies, in the channels' words: "twisting (97% of its
    energy)", "rocking bucco-lingually 55%, twisting 40% of its energy"."""
    shares = sorted((p.energy_share or {}).items(), key=lambda kv: -kv[1])
    main = [(c, v) for c, v in shares if v >= 0.2][:2]
    if not main:
        return ""
    if len(main) == 1 or main[0][1] >= 0.8:
        c, v = main[0]
        return f"{_channel_short(c)} ({100 * v:.0f}% of its energy)"
    return ", ".join(f"{_channel_short(c)} {100 * v:.0f}%" for c, v in main) + " of its energy"


def _primitive_heading(p, n_shown: int | None = None, names: dict | None = None) -> str:
    n = len(p.instances)
    median = p.duration_s.get("median")
    parts = [_name(p, names), _energy_words(p), f"{n} instance{'s' if n != 1 else ''}"]
    if median is not None:
        parts.append(f"median {median:.1f} s")
    heading = "  ·  ".join(part for part in parts if part)
    if n_shown is not None and n_shown < n:
        heading += f"  (showing {n_shown})"
    return heading


def _fs(model) -> float:
    return float(getattr(model, "fs", 100.0))


def _channels(model) -> tuple[str, ...]:
    channels = getattr(model, "channels_", None)
    if channels is None:
        raise InputError("model", "not fitted (no channels_); call fit() first")
    return tuple(channels)


def _primitives(model) -> list:
    primitives = getattr(model, "primitives_", None)
    if primitives is None:
        raise InputError("model", "not fitted (no primitives_); call fit() first")
    return list(primitives)


def _primitive(model, primitive):
    primitives = _primitives(model)
    pid = primitive.id if hasattr(primitive, "instances") else primitive
    try:
        pid = int(pid)
    except (TypeError, ValueError):
        raise InputError("primitive", f"expected an id or a Primitive, got {primitive!r}") from None
    by_id = {p.id: p for p in primitives}
    if pid not in by_id:
        valid = f"0..{len(primitives) - 1}" if primitives else "none, the model has no primitives"
        raise InputError("primitive", f"no primitive {pid} (valid ids: {valid})")
    return by_id[pid]


def _check_features(features, model, needed: bool = True):
    if features is None:
        if needed:
            raise InputError("features", "the extractions' features are needed for this figure")
        return None
    if isinstance(features, np.ndarray) and features.ndim == 2:
        features = [features]
    features = list(features)
    width = len(_channels(model))
    for k, x in enumerate(features):
        shape = np.shape(x)
        if len(shape) != 2 or shape[1] != width:
            raise InputError(f"features[{k}]", f"expected shape (T, {width}), got {shape}")
    return features


def _instance_curves(p, features, max_instances: int | None):
    """Mean-centred instance curves, evenly thinned to ``max_instances``."""
    if features is None:
        return []
    instances = list(p.instances)
    if max_instances is not None and len(instances) > max_instances:
        keep = np.unique(np.linspace(0, len(instances) - 1, max_instances).round().astype(int))
        instances = [instances[i] for i in keep]
    curves = []
    for inst in instances:
        if not 0 <= inst.extraction < len(features):
            continue
        curve = np.asarray(features[inst.extraction][inst.start : inst.end], dtype=np.float64)
        if len(curve):
            curves.append(curve - curve.mean(axis=0))
    return curves


def _centred_time(n: int, fs: float) -> np.ndarray:
    return (np.arange(n) - (n - 1) / 2.0) / fs


def _outlined(width: float = 4.0):
    return [patheffects.withStroke(linewidth=width, foreground="white")]


# -- the band under a figure: legends, notes, warnings ---------------------------------

#: Words for a count of warnings of one code, for the line that stands for the rest.
_WARNING_WORDS = {
    "few_extractions": ("library with few recordings", "libraries with few recordings"),
    "one_group": ("library of one tooth group", "libraries of one tooth group"),
    "few_in_group": ("tooth group with few recordings", "tooth groups with few recordings"),
    "few_instances": ("primitive with few instances", "primitives with few instances"),
    "wide_interval": ("share with a wide interval", "shares with a wide interval"),
}


def _table_groups(table) -> list[str]:
    """One tooth group per extraction, as far as a prevalence table tells them."""
    if not table:
        return []
    counts = table.get("n_extractions") or [0] * len(table.get("groups", []))
    return [str(g) for g, n in zip(table.get("groups", []), counts, strict=False)
            for _ in range(int(n))]


def _evidence(primitives, groups=None, table=None) -> list[dict]:
    """`analysis.evidence_warnings` of a library; the groups from ``table`` when not given."""
    groups = [str(g) for g in groups] if groups is not None else _table_groups(table)
    try:
        return analysis.evidence_warnings(groups, primitives, table or None)
    except (KeyError, IndexError, TypeError, ValueError):  # a table of another shape
        return analysis.evidence_warnings(groups, primitives)


def _warning_messages(warnings) -> list[str]:
    """The messages drawn: at most `_MAX_WARNINGS` lines, the rest counted in the last."""
    warnings = [w if isinstance(w, dict) else {"message": str(w)} for w in warnings or []]
    messages = [str(w.get("message", "")) for w in warnings if w.get("message")]
    if len(messages) <= _MAX_WARNINGS:
        return messages
    rest = warnings[_MAX_WARNINGS - 1 :]
    counts: dict[str, int] = {}
    for w in rest:
        counts[w.get("code", "")] = counts.get(w.get("code", ""), 0) + 1
    what = [f"{n} {_WARNING_WORDS[c][n != 1]}" if c in _WARNING_WORDS
            else f"{n} other{'s' * (n != 1)}" for c, n in counts.items()]
    return messages[: _MAX_WARNINGS - 1] + [f"... and {len(rest)} more: {', '.join(what)}."]


def _inches(fig, artist, renderer) -> tuple[float, float]:
    bbox = artist.get_window_extent(renderer)
    return bbox.width / fig.dpi, bbox.height / fig.dpi


def _fitted_text(fig, renderer, x, text, room, **kw):
    """A figure text wrapped until it is at most ``room`` inches wide."""
    artist = fig.text(x, 0.0, text, transform=fig.dpi_scale_trans, va="top", **kw)
    lines = text.split("\n")
    chars = max(len(line) for line in lines)
    for _ in range(6):
        width, _height = _inches(fig, artist, renderer)
        if width <= room or chars <= 24:
            break
        chars = max(24, int(chars * room / width * 0.96))
        artist.set_text("\n".join(textwrap.fill(line, chars, break_on_hyphens=False,
                                                subsequent_indent="   " if
                                                line.startswith("•") else "")
                                  for line in lines))
    return artist


def _fit_suptitle(fig, renderer) -> None:
    """Wrap the figure's title onto balanced lines where it is wider than the figure."""
    title = getattr(fig, "_suptitle", None)
    if title is None or not title.get_text():
        return
    room = fig.get_figwidth() - 0.3
    text = " ".join(title.get_text().split())
    for n_lines in range(2, 5):
        if title.get_window_extent(renderer).width / fig.dpi <= room:
            return
        title.set_text(textwrap.fill(text, -(-len(text) // n_lines) + 2))


def _footer(fig, legends=(), notes=(), warnings=()) -> None:
    """Grow ``fig`` by a band under its panels and draw in it, top to bottom: the legends
    (each a list of handles, or ``(handles, title)``; as many columns as fit the width),
    grey ``notes`` and the evidence ``warnings`` (messages or dicts with ``message``) in
    `WARNING_COLOR` on a light amber ground.

    The panels keep their size: the figure's layout is confined above the band. Every
    size is measured, so nothing in the band overlaps nor runs off the figure.
    """
    messages = _warning_messages(warnings)
    legends = [entry if isinstance(entry, tuple) else (entry, None) for entry in legends]
    legends = [(list(h), t) for h, t in legends if h]
    notes = [str(n) for n in notes if n]
    width, height = fig.get_figwidth(), fig.get_figheight()
    renderer = RendererAgg(8, 8, fig.dpi)  # measures text only: sizes, not positions
    _fit_suptitle(fig, renderer)
    if not legends and not notes and not messages:
        return
    margin, gap, pad = 0.15, 0.07, 0.08
    room = width - 2 * margin
    placed = []  # (artist, height, place(y_top))
    for handles, title in legends:
        for ncols in range(len(handles), 0, -1):
            legend = fig.legend(handles=handles, loc="upper center", ncols=ncols,
                                bbox_to_anchor=(width / 2, 0.0),
                                bbox_transform=fig.dpi_scale_trans, fontsize=_LABEL - 0.5,
                                frameon=False, title=title, title_fontsize=_LABEL - 0.5,
                                handlelength=2.2, columnspacing=1.5, borderaxespad=0.0,
                                borderpad=0.1)
            if _inches(fig, legend, renderer)[0] <= room or ncols == 1:
                break
            legend.remove()
        placed.append((legend, _inches(fig, legend, renderer)[1],
                       lambda y, a=legend: a.set_bbox_to_anchor(
                           (width / 2, y), transform=fig.dpi_scale_trans)))
    for note in notes:
        text = _fitted_text(fig, renderer, width / 2, note, room, ha="center",
                            multialignment="center", fontsize=_SMALL, color="0.35")
        placed.append((text, _inches(fig, text, renderer)[1],
                       lambda y, a=text: a.set_y(y)))
    box = None
    if messages:
        inner = room - 0.3
        lines = [_fitted_text(fig, renderer, margin + 0.15, "Where the evidence is thin",
                              inner, ha="left", fontsize=_SMALL + 0.5, fontweight="bold",
                              color=WARNING_COLOR)]
        lines += [_fitted_text(fig, renderer, margin + 0.15, f"• {m}", inner, ha="left",
                               fontsize=_SMALL + 0.5, color=WARNING_COLOR, linespacing=1.2)
                  for m in messages]
        for line in lines:
            line.set_gid("evidence-warning")
        box = FancyBboxPatch((margin, 0.0), room, 0.0, boxstyle="round,pad=0,rounding_size=0.06",
                             transform=fig.dpi_scale_trans, facecolor=_WARNING_FILL,
                             edgecolor=mcolors.to_rgba(WARNING_COLOR, 0.45), linewidth=0.8,
                             zorder=-1)
        fig.add_artist(box)
        for k, line in enumerate(lines):
            # The block's inner padding is part of its first and last line's height.
            extra = 0.06 * (k == 0) + 0.06 * (k == len(lines) - 1)
            placed.append((line, _inches(fig, line, renderer)[1] + extra,
                           lambda y, a=line, top=k == 0: a.set_y(y - 0.06 * top)))
    total = pad + sum(h for _, h, _ in placed) + gap * (len(placed) - 1) + pad
    y = total - pad
    block = []
    for artist, h, place in placed:
        place(y)
        if box is not None and artist.get_gid() == "evidence-warning":
            block.append((y, y - h))
        y -= h + gap
    if block:
        top, bottom = block[0][0], block[-1][1]
        box.set_bounds(margin, bottom, room, top - bottom)
    fig.set_figheight(height + total)
    fig.get_layout_engine().set(rect=(0, total / (height + total), 1,
                                      height / (height + total)))


def _draw_overlay(axes, model, p, features, unit: str, max_instances: int | None,
                  panel_titles: bool = True, xlabel: bool = True, ylabel: str | None = None):
    """Per-channel panels plus a combined one for primitive ``p``; returns curves shown.

    The key to the combined panel's line styles is the caller's (`_overlay_handles`)."""
    channels = tuple(p.channels) or _channels(model)
    fs = _fs(model)
    color = primitive_color(p.id)
    mixed = len({c[:1] for c in channels}) > 1
    curves = _instance_curves(p, features, max_instances)
    mean = np.asarray(p.mean_curve, dtype=np.float64)
    spread = np.asarray(p.spread, dtype=np.float64)
    has_mean = mean.ndim == 2 and mean.shape[0] > 0 and mean.shape[1] == len(channels)
    alpha = float(np.clip(6.0 / max(len(curves), 1), 0.06, 0.45))
    shares = p.energy_share or {}
    combined = axes[len(channels)]
    for d, channel in enumerate(channels):
        ax = axes[d]
        _style(ax)
        factor = _scale(channel, unit)[0]
        if panel_titles:
            ax.set_title(_channel_title(channel, unit, mixed), fontsize=_LABEL)
        if not curves and not has_mean:
            _message(ax, "no instances")
            continue
        lines = [np.column_stack([_centred_time(len(c), fs), c[:, d] * factor]) for c in curves]
        if lines:
            ax.add_collection(LineCollection(lines, colors=color, linewidths=0.8, alpha=alpha))
            combined.add_collection(LineCollection(
                lines, colors=color, linewidths=0.6, alpha=alpha * 0.6,
                linestyles=_LINESTYLES[d % len(_LINESTYLES)]))
        if has_mean:
            t = _centred_time(len(mean), fs)
            m, s = mean[:, d] * factor, spread[:, d] * factor if spread.shape == mean.shape else 0
            for target in (ax, combined):
                target.fill_between(t, m - s, m + s, color=color, alpha=0.22, linewidth=0)
            ax.plot(t, m, color=color, linewidth=2.6, path_effects=_outlined())
            style = _LINESTYLES[d % len(_LINESTYLES)]
            # An outline would show in the gaps of a dashed line as white specks.
            combined.plot(t, m, color=color, linewidth=2.4, linestyle=style,
                          label=_channel_name(channel),
                          path_effects=_outlined() if style == "-" else None)
        if channel in shares:
            ax.text(0.03, 0.95, f"energy {100 * shares[channel]:.0f}%", transform=ax.transAxes,
                    ha="left", va="top", fontsize=_SMALL, color="0.25",
                    bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none",
                          "alpha": 0.75})
        ax.autoscale_view()
    _style(combined)
    if panel_titles:
        combined.set_title("combined", fontsize=_LABEL)
    if not curves and not has_mean:
        _message(combined, "no instances")
    else:
        combined.autoscale_view()
    # A few unusually long instances would squash the typical one: the time axis covers
    # 90% of the instances (and the mean curve); the rest run off the edges.
    lengths = [len(c) for c in curves] + ([len(mean)] if has_mean else [])
    if lengths:
        typical = max(float(np.quantile([len(c) for c in curves], 0.9)) if curves else 0.0,
                      float(len(mean)) if has_mean else 0.0, 2.0)
        half = 0.54 * typical / fs
        for ax in axes[: len(channels) + 1]:
            ax.set_xlim(-half, half)
    for ax in axes[: len(channels) + 1]:
        if xlabel:
            ax.set_xlabel("time from instance centre (s)", fontsize=_LABEL)
    if ylabel is not None:
        axes[0].set_ylabel(ylabel, fontsize=_LABEL)
    return curves


def _channel_handles(channels, color="0.2", linewidth: float = 1.8) -> list:
    """The key to the line styles: one per channel, in its anatomical words."""
    return [Line2D([], [], color=color, linewidth=linewidth,
                   linestyle=_LINESTYLES[d % len(_LINESTYLES)], label=_channel_name(c))
            for d, c in enumerate(channels)]


def _overlay_handles(channels, color) -> tuple[list, list]:
    """The keys of an overlay: the channels' line styles, and instances and mean."""
    return _channel_handles(channels), [
        Line2D([], [], color=color, linewidth=0.8, alpha=0.6, label="instances"),
        Patch(facecolor=color, alpha=0.35, label="mean ±1 s.d.")]


def _share_y(axes) -> None:
    lows, highs = [], []
    for ax in axes:
        if ax.axison:
            low, high = ax.get_ylim()
            lows.append(low)
            highs.append(high)
    if lows:
        for ax in axes:
            if ax.axison:
                ax.set_ylim(min(lows), max(highs))


# -- 1. one primitive ------------------------------------------------------------------


def _model_evidence(model, groups=None, table=None) -> list[dict]:
    """The evidence warnings of a model's library: all of them with its groups (or its
    prevalence table), those about single primitives only without."""
    primitives = _primitives(model)
    if groups is None and not table:
        return [w for w in analysis.evidence_warnings([], primitives) if "group" not in w
                and "primitive" in w]
    return _evidence(primitives, groups, table)


def primitive_overlay(model, primitive, features=None, *, unit: str = "rad",
                      max_instances: int | None = 200, prevalence_table: dict | None = None,
                      warnings=None) -> Figure:
    """Every instance of one primitive overlaid, per channel and combined.

    Parameters
    ----------
    model : fitted MDSSB
    primitive : int or Primitive
        The primitive (its id).
    features : list of ndarray, shape (T_k, D), optional
        The training features the instances index into; without them only the mean
        curve and its spread are drawn.
    unit : {"rad", "deg"}
        Unit of rotation channels.
    max_instances : int or None
        Draw at most this many instances (evenly picked), to keep files small.
    prevalence_table : dict, optional
        The library's :func:`mdssb.analysis.prevalence` table: its intervals too wide
        for this primitive's shares are warned about.
    warnings : list, optional
        Evidence warnings to draw under the figure (dicts with ``message``, or strings);
        default: those of :func:`mdssb.analysis.evidence_warnings` about this primitive.

    Returns
    -------
    Figure
        ``D + 1`` axes: one per channel and a combined one, sharing the y range.

    Examples
    --------
    >>> from mdssb import MDSSB, plots, preprocess_many, synthetic
    >>> library = synthetic.library(6, seed=1)
    >>> features, groups = preprocess_many(library), [e.group for e in library]
    >>> model = MDSSB(m_sim="auto", n_bootstrap=0).fit(features)
    >>> fig = plots.primitive_overlay(model, 0, features)
    >>> len(fig.axes) == len(model.channels_) + 1  # one panel per channel and a combined one
    True
    >>> fig.get_suptitle().startswith(model.primitives_[0].name)  # e.g. "rock 1  ·  ..."
    True
    """
    unit = _check_unit(unit)
    p = _primitive(model, primitive)
    features = _check_features(features, model, needed=False)
    channels = tuple(p.channels) or _channels(model)
    names = _names(_primitives(model))
    if warnings is None:
        warnings = [w for w in _model_evidence(model, None, prevalence_table)
                    if w.get("primitive") == p.id]
    fig = _new_figure(3.3 * (len(channels) + 1), 3.6)
    axes = list(fig.subplots(1, len(channels) + 1, squeeze=False)[0])
    curves = _draw_overlay(axes, model, p, features, unit, max_instances,
                           ylabel=_value_label(channels, unit))
    _share_y(axes)
    shown = len(curves) if features is not None else None
    fig.suptitle(_primitive_heading(p, shown, names), fontsize=_TITLE, fontweight="bold",
                 color=_text_color(primitive_color(p.id)))
    _footer(fig, legends=list(_overlay_handles(channels, primitive_color(p.id))),
            warnings=warnings)
    return fig


# -- 2./3. library and occurrence ------------------------------------------------------


def _occurrence(model, groups):
    primitives = _primitives(model)
    groups = [str(g) for g in groups]
    needed = max((i.extraction for p in primitives for i in p.instances), default=-1) + 1
    if len(groups) < needed:
        raise InputError(
            "groups", f"{len(groups)} given, but the primitives index {needed} extractions"
        )
    labels = getattr(model, "sample_labels_", None)
    if labels is not None and len(labels) == len(groups):
        return analysis.occurrence(primitives, groups, labels)
    return analysis.occurrence(primitives, groups)


def _draw_pie(ax, counts, names, title: str, color: str = "black") -> None:
    counts = np.asarray(counts, dtype=np.float64)
    ax.set_title(title, fontsize=_LABEL, color=color, fontweight="bold")
    if counts.sum() <= 0:
        _message(ax, "no instances")
        return
    keep = counts > 0
    total = counts.sum()

    def percent(value):
        return f"{value:.0f}%" if value >= 6 else ""

    ax.pie(counts[keep], colors=[group_color(g) for g, k in zip(names, keep, strict=True) if k],
           startangle=90, counterclock=False, autopct=percent, pctdistance=0.68,
           textprops={"fontsize": _SMALL, "color": "0.1"},
           wedgeprops={"edgecolor": "white", "linewidth": 1.2})
    ax.set_xlim(-1.08, 1.08)
    ax.set_ylim(-1.08, 1.08)
    ax.set_aspect("equal")
    ax.set_xlabel(f"n = {int(total)} instances", fontsize=_SMALL, color="0.3", labelpad=2)


def _draw_unexplained(ax, names, shares) -> None:
    """Per tooth group, the share of its motion no primitive explains, as bars."""
    _style(ax)
    ax.grid(False, axis="y")
    values = [100 * float(v) for v in shares]
    rows = np.arange(len(names))
    ax.barh(rows, values, color=[group_color(g) for g in names], edgecolor="white",
            height=0.62)
    for r, v in zip(rows, values, strict=True):
        inside = v >= 70
        ax.text(v - 2 if inside else v + 2, r, f"{_percent(v)}%", va="center",
                ha="right" if inside else "left", fontsize=_SMALL, color="0.1")
    ax.set_yticks(rows, names, fontsize=_TICK)
    ax.set_ylim(max(len(names), 4) - 0.5, -0.5)  # top down; a bar no thicker than a fourth
    ax.set_xlim(0, 100)
    ax.set_xticks([0, 50, 100])
    ax.set_xlabel("% of the group's motion", fontsize=_SMALL, color="0.3", labelpad=2)
    ax.set_title("unexplained\n(motion no primitive matches)", fontsize=_LABEL,
                 color="0.3", fontweight="bold")


def primitive_library(model, features=None, groups=None, *, unit: str = "rad",
                      max_primitives: int = 8, max_instances: int | None = 150,
                      prevalence_table: dict | None = None, warnings=None) -> Figure:
    """The primitive library, one row per primitive, as the paper's Figure 14.

    Each row: the primitive's name ("twist 1") and what it moves, one overlay panel per
    channel (titled in anatomical words), a combined panel, and (when ``groups`` is
    given) a pie of the primitive's occurrence per tooth group. Under the figure, the
    key to the line styles and the warnings where the evidence is thin.

    Parameters
    ----------
    model : fitted MDSSB
    features : list of ndarray, optional
        Training features (for the instance overlays).
    groups : sequence of str, optional
        Tooth group of each training extraction (for the pies and the warnings).
    unit : {"rad", "deg"}
    max_primitives : int
        Rows drawn at most (the first primitives, which explain the most data).
    max_instances : int or None
        Instances drawn per primitive at most.
    prevalence_table : dict, optional
        The library's :func:`mdssb.analysis.prevalence` table, for the warnings about
        intervals wider than their shares.
    warnings : list, optional
        Evidence warnings to draw (dicts with ``message``, or strings); default
        :func:`mdssb.analysis.evidence_warnings` of the model's primitives, ``groups``
        and ``prevalence_table`` (without groups or table: those about primitives).

    Returns
    -------
    Figure
        ``rows * (D + 2)`` axes with pies, ``rows * (D + 1)`` without; a single note when
        the model found no primitives.

    Examples
    --------
    >>> from mdssb import MDSSB, plots, preprocess_many, synthetic
    >>> library = synthetic.library(6, seed=1)
    >>> features, groups = preprocess_many(library), [e.group for e in library]
    >>> model = MDSSB(m_sim="auto", n_bootstrap=0).fit(features)
    >>> fig = plots.primitive_library(model, features, groups, max_primitives=2)
    >>> len(fig.axes) == 2 * (len(model.channels_) + 2)  # two rows: channels, combined, pie
    True
    """
    unit = _check_unit(unit)
    if int(max_primitives) < 1:
        raise InputError("max_primitives", f"must be >= 1, got {max_primitives!r}")
    primitives = _primitives(model)
    channels = _channels(model)
    features = _check_features(features, model, needed=False)
    title = "Movement primitive library"
    if warnings is None:
        warnings = _model_evidence(model, groups, prevalence_table)
    if not primitives:
        fig = _empty_figure(title, "The model found no movement primitives: no label "
                            "sequence recurs often enough.\nTry a larger m_sim or more "
                            "extractions.")
        _footer(fig, warnings=warnings)
        return fig
    table = _occurrence(model, groups) if groups is not None else None
    names = _names(primitives)
    shown = primitives[: int(max_primitives)]
    n_cols = len(channels) + 1 + (table is not None)
    fig = _new_figure(2.9 * (len(channels) + 1) + (2.6 if table else 0), 2.75 * len(shown) + 1.2)
    rows = fig.subfigures(len(shown), 1, squeeze=False)[:, 0]
    ylabel = _value_label(channels, unit)
    for r, (p, row) in enumerate(zip(shown, rows, strict=True)):
        ratios = [1.0] * (len(channels) + 1) + ([0.85] if table is not None else [])
        axes = list(row.subplots(1, n_cols, squeeze=False, width_ratios=ratios)[0])
        overlay = axes[: len(channels) + 1]
        _draw_overlay(overlay, model, p, features, unit, max_instances, panel_titles=r == 0,
                      xlabel=r == len(shown) - 1, ylabel=ylabel)
        _share_y(overlay)
        if table is not None:
            index = table["primitives"].index(p.id)
            _draw_pie(axes[-1], table["counts"][index], table["groups"],
                      "occurrence" if r == 0 else "")
        row.suptitle(_primitive_heading(p, names=names), fontsize=_SUBTITLE,
                     fontweight="bold", color=_text_color(primitive_color(p.id)), x=0.01,
                     ha="left")
    if len(primitives) > len(shown):
        title += f" (first {len(shown)} of {len(primitives)} primitives)"
    fig.suptitle(title, fontsize=_TITLE + 1, fontweight="bold")
    lines, spread = _overlay_handles(channels, "0.45")
    if table is not None:
        spread += [Patch(facecolor=group_color(g), edgecolor="white", label=g)
                   for g in table["groups"]]
    _footer(fig, legends=[lines, spread], warnings=warnings)
    return fig


def occurrence_pies(model, groups, *, ncols: int | None = None,
                    max_primitives: int = 24, prevalence_table: dict | None = None,
                    warnings=None) -> Figure:
    """One pie per primitive: the share of its instances in each tooth group.

    Each pie is titled by the primitive's name ("twist 1"). When the model has its
    training labels (``sample_labels_``), a last panel shows the share of each tooth
    group's motion that no primitive explains; under the figure, the warnings where the
    evidence is thin.

    Parameters
    ----------
    model : fitted MDSSB
    groups : sequence of str
        Tooth group of each training extraction.
    ncols : int, optional
        Pies per row; default up to 6.
    max_primitives : int
        Pies drawn at most (the first primitives, which explain the most data).
    prevalence_table : dict, optional
        The library's :func:`mdssb.analysis.prevalence` table, for the warnings about
        intervals wider than their shares.
    warnings : list, optional
        Evidence warnings to draw (dicts with ``message``, or strings); default
        :func:`mdssb.analysis.evidence_warnings` of the model's primitives, ``groups``
        and ``prevalence_table``.

    Returns
    -------
    Figure
        One axes per primitive drawn, and one for the unexplained shares when the model
        has its sample labels; a single note when the model found no primitives.

    Examples
    --------
    >>> from mdssb import MDSSB, plots, preprocess_many, synthetic
    >>> library = synthetic.library(6, seed=1)
    >>> features, groups = preprocess_many(library), [e.group for e in library]
    >>> model = MDSSB(m_sim="auto", n_bootstrap=0).fit(features)
    >>> fig = plots.occurrence_pies(model, groups)
    >>> len(fig.axes) == len(model.primitives_) + 1  # the pies and the unexplained shares
    True
    """
    primitives = _primitives(model)
    title = "Occurrence: share of each primitive's instances per tooth group"
    if groups is None:
        raise InputError("groups", "the tooth group of each extraction is needed for the pies")
    if int(max_primitives) < 1:
        raise InputError("max_primitives", f"must be >= 1, got {max_primitives!r}")
    if warnings is None:
        warnings = _model_evidence(model, groups, prevalence_table)
    if not primitives:
        fig = _empty_figure(title, "The model found no movement primitives: all of the "
                            "motion is unexplained.")
        _footer(fig, warnings=warnings)
        return fig
    table = _occurrence(model, groups)
    names = _names(primitives)
    unexplained = table.get("unexplained")
    shown = primitives[: int(max_primitives)]
    if ncols is None:
        ncols = min(6, max(3, int(np.ceil(np.sqrt(len(shown) * 1.5)))))
    ncols = max(1, min(int(ncols), len(shown)))
    nrows = -(-len(shown) // ncols)
    side = 3.4 if unexplained is not None else 0.0
    pies_width = max(2.6 * ncols, 8.6 - side)
    fig = _new_figure(pies_width + side, 3.15 * nrows + 0.6)
    pies = fig
    if unexplained is not None:
        # The unexplained shares in a column of their own, level with the first pies.
        pies, right = fig.subfigures(1, 2, width_ratios=[pies_width, side], wspace=0.0)
        slots = right.subplots(nrows, 1, squeeze=False)[:, 0]
        _draw_unexplained(slots[0], table["groups"], unexplained)
        for ax in slots[1:]:
            ax.remove()
    grid = pies.subplots(nrows, ncols, squeeze=False).ravel()
    for ax, p, counts in zip(grid, shown, table["counts"], strict=False):
        _draw_pie(ax, counts, table["groups"], names[p.id], _text_color(primitive_color(p.id)))
    for ax in grid[len(shown):]:
        ax.remove()
    if len(primitives) > len(shown):
        title += f"\n(first {len(shown)} of {len(primitives)} primitives)"
    fig.suptitle(title, fontsize=_TITLE, fontweight="bold")
    handles = [Patch(facecolor=group_color(g), edgecolor="white", label=g)
               for g in table["groups"]]
    _footer(fig, legends=[(handles, "tooth group")], warnings=warnings)
    return fig


# -- 4. prevalence ---------------------------------------------------------------------


def _percent(value: float) -> str:
    """A share in percent: whole numbers from 10 %, one decimal below."""
    return f"{value:.0f}" if abs(value) >= 9.95 or value == 0 else f"{value:.1f}"


class _Named:
    """A stand-in for a primitive of which only the name is known (a table's column)."""

    def __init__(self, pid, name):
        self.id, self.name, self.instances, self.kind = pid, name, [], ""


def _table_evidence(table, names) -> list[dict]:
    """The evidence warnings a prevalence table supports on its own: its recordings per
    group and its intervals (not the primitives' instances, which it does not hold)."""
    stand_ins = [_Named(i, n) for i, n in enumerate(names)]
    return [w for w in _evidence(stand_ins, None, table) if w["code"] != "few_instances"]


def prevalence_heatmap(prevalence_table: dict, *, kinds=None, names=None,
                       title: str | None = None, max_primitives: int = 16,
                       warnings=None) -> Figure:
    """Tooth groups x primitives heatmap of the share of motion explained (Fig. 13).

    Each cell shows the percentage of the group's samples the primitive explains and
    its bootstrap confidence interval, e.g. ``32%`` over ``[25–40]``. The last column,
    in grey, is the share no primitive explains ("unexplained"), so a row sums to 100%:
    with its interval from the table's ``unexplained``, ``unexplained_ci_low`` and
    ``unexplained_ci_high``; a table stored without them gets 100% minus the row's sum,
    without an interval, and a note says so. Cells whose interval is wider than their
    share have an amber dashed border; under the figure, the warnings where the
    evidence is thin.

    Parameters
    ----------
    prevalence_table : dict
        As returned by :func:`mdssb.analysis.prevalence`.
    kinds : sequence of str, optional
        Kind of each primitive (``Primitive.kind``): names the columns ("twist 1") when
        ``names`` is not given.
    names : sequence of str, optional
        Name of each primitive (``Primitive.name``), the column labels; default made
        from ``kinds``, else "primitive <id>".
    title : str, optional
    max_primitives : int
        Primitive columns drawn at most; the primitives after these are summed into one
        more column (without an interval: intervals do not add up).
    warnings : list, optional
        Evidence warnings to draw (dicts with ``message``, or strings); default those of
        :func:`mdssb.analysis.evidence_warnings` the table supports on its own (its
        recordings per group and its intervals; `figure` adds those about primitives).

    Returns
    -------
    Figure
        The heatmap axes and its colour bar.

    Examples
    --------
    >>> from mdssb import analysis, plots
    >>> labels = [[0] * 60 + [-1] * 40, [0] * 20 + [1] * 80, [1] * 100]
    >>> table = analysis.prevalence(labels, ["incisor", "incisor", "molar"], 2, n_bootstrap=50)
    >>> fig = plots.prevalence_heatmap(table, kinds=["twist", "rock"])
    >>> len(fig.axes)  # the heatmap and its colour bar
    2
    >>> [t.get_text() for t in fig.axes[0].get_xticklabels()]
    ['twist 1', 'rock 1', 'unexplained']
    """
    groups = list(prevalence_table.get("groups", []))
    pids = list(prevalence_table.get("primitives", []))
    values = np.asarray(prevalence_table.get("values", []), dtype=np.float64) * 100
    title = title or "Prevalence: share of each tooth group's motion per primitive"
    if int(max_primitives) < 1:
        raise InputError("max_primitives", f"must be >= 1, got {max_primitives!r}")
    if kinds is not None:
        kinds = [str(k) for k in kinds]
        if len(kinds) != len(pids):
            raise InputError("kinds", f"{len(kinds)} given for {len(pids)} primitives")
    if names is not None:
        names = [str(n) for n in names]
        if len(names) != len(pids):
            raise InputError("names", f"{len(names)} given for {len(pids)} primitives")
    else:
        names = primitive_names(kinds) if kinds is not None else [f"primitive {i}"
                                                                  for i in pids]
    if warnings is None:
        warnings = _table_evidence(prevalence_table, names) if groups else []
    if not groups or not pids or values.size == 0:
        fig = _empty_figure(title, "Nothing to show: the model found no movement primitives."
                            if groups else "Nothing to show: no tooth groups.")
        _footer(fig, warnings=warnings)
        return fig
    values = values.reshape(len(groups), len(pids))
    low = np.asarray(prevalence_table.get("ci_low", values / 100), dtype=np.float64)
    high = np.asarray(prevalence_table.get("ci_high", values / 100), dtype=np.float64)
    low, high = low.reshape(values.shape) * 100, high.reshape(values.shape) * 100
    # The unexplained share: the table's, with its interval; else what the row leaves.
    stored = prevalence_table.get("unexplained")
    if (stored is not None and len(stored) == len(groups)
            and np.isfinite(np.asarray(stored, dtype=np.float64)).all()):
        rest_of = np.asarray(stored, dtype=np.float64) * 100
        rest_low = np.asarray(prevalence_table.get("unexplained_ci_low", stored),
                              dtype=np.float64) * 100
        rest_high = np.asarray(prevalence_table.get("unexplained_ci_high", stored),
                               dtype=np.float64) * 100
        derived = False
    else:
        rest_of = np.clip(100.0 - values.sum(axis=1), 0.0, 100.0)
        rest_low = rest_high = np.full(len(groups), np.nan)
        derived = True
    labels = list(names)
    colours = [_text_color(primitive_color(i)) for i in pids]
    keep = int(max_primitives)
    if len(pids) > keep:
        more = len(pids) - keep
        values = np.column_stack([values[:, :keep], values[:, keep:].sum(axis=1)])
        low = np.column_stack([low[:, :keep], np.full(len(groups), np.nan)])
        high = np.column_stack([high[:, :keep], np.full(len(groups), np.nan)])
        labels = labels[:keep] + [f"{more} more\nprimitives"]
        colours = colours[:keep] + ["0.35"]
    own = min(len(pids), keep)  # the columns of one primitive each
    values = np.column_stack([values, rest_of])
    low = np.column_stack([low, rest_low])
    high = np.column_stack([high, rest_high])
    labels.append("unexplained")
    colours.append("0.3")
    n_cols = values.shape[1]
    last = n_cols - 1
    fig = _new_figure(max(7.5, 1.1 * n_cols + 3.6), max(3.6, 0.9 * len(groups) + 2.2))
    ax = fig.add_subplot()
    # Only the primitives' own cells set the blue scale: the summed column and the
    # unexplained one are drawn on their own (neutral, grey) scales.
    shown = np.ma.masked_invalid(values.copy())
    shown[:, own:] = np.ma.masked
    top = max(float(shown.max()) if shown.count() else 0.0, 1.0)
    cmap = matplotlib.colormaps["Blues"].with_extremes(bad="#eeeeee")
    image = ax.imshow(shown, cmap=cmap, vmin=0.0, vmax=top, aspect="auto")
    greys = mcolors.LinearSegmentedColormap.from_list(
        "unexplained", [matplotlib.colormaps["Greys"](0.04), matplotlib.colormaps["Greys"](0.42)]
    ).with_extremes(bad=(0, 0, 0, 0))
    rest = np.ma.masked_all(values.shape)
    rest[:, last] = values[:, last]
    ax.imshow(rest, cmap=greys, vmin=0.0, vmax=100.0, aspect="auto")
    size = _LABEL if n_cols <= 9 else _SMALL
    for g in range(len(groups)):
        for p in range(n_cols):
            v = values[g, p]
            if p == last:
                shade = greys(v / 100.0)
            elif p < own:
                shade = cmap(v / top)
            else:
                shade = (0.93, 0.93, 0.93)
            dark = 0.299 * shade[0] + 0.587 * shade[1] + 0.114 * shade[2] < 0.5
            text = f"{_percent(v)}%"
            lo, hi = low[g, p], high[g, p]
            if np.isfinite(lo) and np.isfinite(hi) and not (np.isclose(lo, v)
                                                             and np.isclose(hi, v)):
                text += f"\n[{_percent(lo)}–{_percent(hi)}]"
            ax.text(p, g, text, ha="center", va="center", fontsize=size,
                    color="white" if dark else "0.1", linespacing=1.25,
                    fontstyle="italic" if p == last else "normal")
    # The cells the warnings name for their wide interval.
    wide = {(w.get("group"), w.get("primitive")) for w in warnings or []
            if isinstance(w, dict) and w.get("code") == "wide_interval"}
    marked = 0
    for g, group in enumerate(groups):
        for p in range(own):
            if (group, pids[p]) in wide:
                ax.add_patch(Rectangle(
                    (p - 0.45, g - 0.45), 0.9, 0.9, fill=False, edgecolor=WARNING_COLOR,
                    linewidth=1.4, linestyle=(0, (3, 2)), zorder=3))
                marked += 1
    ax.set_xticks(range(n_cols), labels, fontsize=_TICK)
    for tick, colour in zip(ax.get_xticklabels(), colours, strict=True):
        tick.set_color(colour)
        tick.set_fontweight("bold")
    counts = prevalence_table.get("n_extractions")
    ylabels = [f"{g}\n({counts[i]} recording{'s' * (counts[i] != 1)})" if counts else g
               for i, g in enumerate(groups)]
    ax.set_yticks(range(len(groups)), ylabels, fontsize=_TICK)
    ax.tick_params(length=0)
    for spine in ax.spines.values():
        spine.set_visible(False)
    ax.set_xticks(np.arange(n_cols + 1) - 0.5, minor=True)
    ax.set_yticks(np.arange(len(groups) + 1) - 0.5, minor=True)
    ax.grid(which="minor", color="white", linewidth=2)
    ax.tick_params(which="minor", length=0)
    ax.axvline(last - 0.5, color="white", linewidth=7)  # the unexplained column apart
    ax.set_xlabel("movement primitive", fontsize=_LABEL)
    ax.set_ylabel("tooth group", fontsize=_LABEL)
    bar = fig.colorbar(image, ax=ax, shrink=0.9, pad=0.02)
    bar.set_label("share of the group's motion (%)", fontsize=_LABEL)
    bar.ax.tick_params(labelsize=_TICK)
    confidence = prevalence_table.get("confidence")
    n_boot = prevalence_table.get("n_bootstrap")
    subtitle = "cell: % of the group's motion the primitive explains"
    if confidence is not None and n_boot:
        subtitle += f"  [{100 * confidence:.0f}% bootstrap interval over recordings]"
    ax.set_title(subtitle, fontsize=_SMALL + 0.5, color="0.3")
    fig.suptitle(title, fontsize=_TITLE, fontweight="bold")
    notes = ["unexplained: the share of the group's motion no primitive matches; "
             "with it, a row sums to 100%."]
    if derived:
        notes.append("This library's table was stored without its unexplained shares: "
                     "they are 100% minus the row's sum, without an interval.")
    if marked:
        notes.append("Amber dashed border: the share's interval is wider than the share "
                     "itself.")
    _footer(fig, notes=[" ".join(notes)], warnings=warnings)
    return fig


# -- 5. Fourier baseline ---------------------------------------------------------------


def fourier_grid(fourier_table: dict, *, unit: str = "rad/s",
                 title: str | None = None) -> Figure:
    """Tooth groups (rows) x channels (columns) of the Fourier + KDE baseline (Fig. 15).

    Parameters
    ----------
    fourier_table : dict
        As returned by :func:`mdssb.analysis.fourier_baseline`.
    unit : {"rad/s", "Hz"}
        Frequency axis unit.
    title : str, optional

    Returns
    -------
    Figure
        ``groups x channels`` axes sharing both axes.

    Examples
    --------
    >>> import numpy as np
    >>> from mdssb import analysis, plots
    >>> t = np.arange(1000) / 100
    >>> twist = np.column_stack([0 * t, 0 * t, 0.2 * np.sin(2 * np.pi * 0.5 * t)])
    >>> table = analysis.fourier_baseline([twist], ["incisor"], ["rx", "ry", "rz"])
    >>> len(plots.fourier_grid(table, unit="Hz").axes)  # one group, three channels
    3
    """
    key = {"rad/s": "rad_s", "hz": "hz"}.get(str(unit).lower())
    if key is None:
        raise InputError("unit", f"{unit!r} is not supported; choose 'rad/s' or 'Hz'")
    label = "rad/s" if key == "rad_s" else "Hz"
    names = list(fourier_table.get("groups", []))
    channels = list(fourier_table.get("channels", []))
    title = title or "Fourier baseline: where the movement's frequencies lie"
    if not names or not channels:
        return _empty_figure(title, "Nothing to show: no tooth groups or channels.")
    freq = np.asarray(fourier_table[f"frequency_{key}"], dtype=np.float64)
    magnitude = np.asarray(fourier_table["magnitude"], dtype=np.float64)
    peaks = fourier_table.get(f"peak_{key}")
    fig = _new_figure(max(7.0, 3.2 * len(channels) + 1.0), 1.9 * len(names) + 1.5)
    grid = fig.subplots(len(names), len(channels), sharex=True, sharey=True, squeeze=False)
    top = float(np.nanmax(magnitude)) if magnitude.size else 1.0
    for g, name in enumerate(names):
        color = group_color(name)
        edge = mcolors.to_hex(np.array(mcolors.to_rgb(color)) * 0.7)
        for c, channel in enumerate(channels):
            ax = grid[g, c]
            _style(ax)
            curve = magnitude[g, c]
            ax.fill_between(freq, 0, curve, color=color, alpha=0.55, linewidth=0)
            ax.plot(freq, curve, color=edge, linewidth=1.6)
            peak = peaks[g][c] if peaks else None
            if peak is not None and np.any(curve > 0):
                strong = curve.max() >= 0.1 * top
                ax.axvline(peak, color="0.25" if strong else "0.7", linewidth=0.9,
                           linestyle="--")
                ax.text(0.97, 0.9, f"peak {peak:.2f} {label}", transform=ax.transAxes,
                        ha="right", va="top", fontsize=_SMALL, color="0.2",
                        bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none",
                              "alpha": 0.8})
            elif not np.any(curve > 0):
                ax.text(0.5, 0.5, "no components", transform=ax.transAxes, ha="center",
                        va="center", fontsize=_SMALL, color="0.4")
            if g == 0:
                ax.set_title(_channel_title(channel, "", False), fontsize=_LABEL)
            if c == 0:
                ax.set_ylabel(f"{name}\nmagnitude", fontsize=_LABEL)
            if g == len(names) - 1:
                ax.set_xlabel(f"frequency ({label})", fontsize=_LABEL)
    grid[0, 0].set_xlim(freq[0] if freq.size else 0.0, freq[-1] if freq.size else 1.0)
    grid[0, 0].set_ylim(0.0, top * 1.12 if top > 0 else 1.0)
    fig.suptitle(title, fontsize=_TITLE, fontweight="bold")
    _footer(fig, notes=["per recording and channel: amplitude spectrum, components under "
                        "5% of the maximum dropped; per group: amplitude-weighted KDE over "
                        "frequency"])
    return fig


# -- 6. one extraction -----------------------------------------------------------------


def _runs(labels) -> list[tuple[int, int, int]]:
    labels = np.asarray(labels)
    if labels.size == 0:
        return []
    cut = np.flatnonzero(np.diff(labels)) + 1
    starts = np.r_[0, cut]
    ends = np.r_[cut, labels.size]
    return [(int(s), int(e), int(labels[s])) for s, e in zip(starts, ends, strict=True)]


def _coloured_lines(ax, t, x, labels, color_of, channels, unit) -> None:
    """Each channel as one line whose colour follows ``labels`` run by run."""
    runs = _runs(labels)
    for d, channel in enumerate(channels):
        y = x[:, d] * _scale(channel, unit)[0]
        pieces, colours = [], []
        for start, end, label in runs:
            stop = min(end + 1, len(t))  # reach the next run's first sample: no gaps
            pieces.append(np.column_stack([t[start:stop], y[start:stop]]))
            colours.append(color_of(label))
        ax.add_collection(LineCollection(pieces, colors=colours, linewidths=1.7,
                                         linestyles=_LINESTYLES[d % len(_LINESTYLES)],
                                         capstyle="butt"))
    ax.autoscale_view()


def _extraction_labels(model, x, extraction: int):
    """Segment labels, sample labels and primitive spans of one extraction."""
    trained = (hasattr(model, "segment_labels_") and extraction < len(model.segment_labels_)
               and int(model.n_samples_[extraction]) == len(x))
    if trained:
        segments = np.asarray(model.segment_labels_[extraction])
        samples = np.asarray(model.sample_labels_[extraction])
    else:
        segments = np.asarray(model.predict([x])[0])
        samples = np.asarray(model.sample_labels([segments], [len(x)])[0])
    spans = model.primitive_spans([segments])[0]
    return segments, samples, spans


def _capped(handles, limit: int) -> list:
    if len(handles) <= limit:
        return list(handles)
    extra = len(handles) - (limit - 1)
    return list(handles[: limit - 1]) + [Patch(facecolor="none", edgecolor="none",
                                               label=f"... {extra} more")]


def _initials(name: str) -> str:
    """A primitive's name in short, for an instance too narrow for it: "twist 1" is
    "T1", "rock+twist 2" "RT2"."""
    kind, _, number = name.rpartition(" ")
    if not kind:
        return name
    return "".join(part[:1].upper() for part in kind.split("+")) + number


def _legend_right(ax, handles, title: str, rows: int = 9) -> None:
    ncols = 1 if len(handles) <= rows else 2
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=_SMALL,
              title=title, title_fontsize=_SMALL + 0.5, frameon=False, ncols=ncols,
              handlelength=1.8, borderaxespad=0.0)


def segmentation(model, features, extraction: int, *, truth=None, truth_names=None,
                 unit: str = "rad", title: str | None = None) -> Figure:
    """One extraction by primitive (top) and by cluster per window (bottom), Figs. 10/11.

    The top panel is the teachers' view: the recording coloured by primitive, each
    instance shaded and named ("twist 1") where the name fits, what no primitive
    explains in grey ("unexplained"), the key to the line styles in anatomical words
    under the figure. The bottom strip is the researchers' view, and the only place a
    figure shows cluster ids: the same recording coloured by the cluster of each window
    (``l_seg`` samples), the ids written over the windows where they fit.

    Parameters
    ----------
    model : fitted MDSSB
    features : list of ndarray, shape (T_k, D)
        Features of the extractions; ``features[extraction]`` is drawn. A training
        extraction uses the model's stored labels, any other is labelled with
        :meth:`MDSSB.predict`.
    extraction : int
        Index into ``features``.
    truth : array_like of int, optional
        Ground-truth code per sample (e.g. ``synthetic.Extraction.truth``), drawn as a
        thin strip under the panels.
    truth_names : sequence of str, optional
        Name of each truth code (e.g. ``synthetic.MOTIONS``).
    unit : {"rad", "deg"}
    title : str, optional

    Returns
    -------
    Figure
        Two axes (primitives; the researchers' clusters), three with ``truth``.

    Examples
    --------
    >>> from mdssb import MDSSB, plots, preprocess_many, synthetic
    >>> library = synthetic.library(6, seed=1)
    >>> features, groups = preprocess_many(library), [e.group for e in library]
    >>> model = MDSSB(m_sim="auto", n_bootstrap=0).fit(features)
    >>> fig = plots.segmentation(model, features, 0, truth=library[0].truth[:len(features[0])],
    ...                          truth_names=synthetic.MOTIONS)
    >>> len(fig.axes)  # primitives, clusters, ground truth
    3
    """
    unit = _check_unit(unit)
    features = _check_features(features, model)
    channels = _channels(model)
    try:
        extraction = int(extraction)
    except (TypeError, ValueError):
        raise InputError("extraction", f"expected an index, got {extraction!r}") from None
    if not 0 <= extraction < len(features):
        raise InputError("extraction", f"{extraction} is out of range "
                         f"(0..{len(features) - 1})")
    x = np.asarray(features[extraction], dtype=np.float64)
    fs, l_seg = _fs(model), int(model.l_seg)
    segments, samples, spans = _extraction_labels(model, x, extraction)
    t = np.arange(len(x)) / fs
    names = _names(_primitives(model))

    heights = [3.2, 2.0] + ([0.32] if truth is not None else [])
    fig = _new_figure(13.0, 5.8 + (0.7 if truth is not None else 0.0))
    axes = list(fig.subplots(len(heights), 1, sharex=True, height_ratios=heights))
    top, bottom = axes[0], axes[1]
    ylabel = _value_label(channels, unit)

    # Top: primitives.
    _style(top)
    _coloured_lines(top, t, x, samples, primitive_color, channels, unit)
    width = max(t[-1] if len(t) else 1.0, 1e-9)
    on_top = blended_transform_factory(top.transData, top.transAxes)
    stacked, abbreviated = False, set()
    for s in spans:
        color = primitive_color(s["primitive"])
        top.axvspan(s["start"] / fs, s["end"] / fs, facecolor=mcolors.to_rgba(color, 0.13),
                    edgecolor=mcolors.to_rgba(color, 0.55), linewidth=0.8)
        # Name the instance where the name fits: the axes span about 9.5 in, a character
        # of the label about 0.065 in; else kind over number ("twist" over "1"); else its
        # initials ("T1", spelled out in the legend); else the colour tells it.
        name = names.get(s["primitive"], str(s["primitive"]))
        span_in = 9.5 * (s["end"] - s["start"]) / fs / width
        kind, _, number = name.rpartition(" ")
        if span_in >= 0.065 * len(name) + 0.08:
            label = name
        elif kind and span_in >= 0.065 * max(len(kind), len(number)) + 0.08:
            label, stacked = f"{kind}\n{number}", True
        elif span_in >= 0.065 * len(_initials(name)) + 0.05:
            label = _initials(name)
            abbreviated.add(s["primitive"])
        else:
            continue
        top.text((s["start"] + s["end"]) / 2 / fs, 0.985, label, transform=on_top,
                 ha="center", va="top", fontsize=_SMALL - 1, color=_text_color(color),
                 fontweight="bold", linespacing=1.0)
    present = sorted({s["primitive"] for s in spans})
    handles = []
    for p in present:
        name = names.get(p, str(p))
        label = f"{name} ({_initials(name)})" if p in abbreviated else name
        handles.append(Patch(facecolor=primitive_color(p), label=label))
    handles = _capped(handles, 17) + [Patch(facecolor=UNLABELLED_COLOR,
                                            label="unexplained")]
    _legend_right(top, handles, "movement primitive")
    explained = float(np.mean(samples >= 0)) if len(samples) else 0.0
    note = (f"{100 * explained:.0f}% of the motion explained, "
            f"{100 - round(100 * explained):.0f}% unexplained")
    if not names:
        note = "the model found no primitives: all of the motion is unexplained"
    top.set_title(f"movement primitives  ({note})", fontsize=_LABEL, loc="left")
    top.set_ylabel(ylabel, fontsize=_LABEL)
    top.margins(x=0.0, y=0.2 if stacked else 0.12)

    # Bottom: the researchers' strip, clusters per window.
    _style(bottom, grid=False)
    bottom.grid(True, axis="y", color="0.9", linewidth=0.7)
    per_sample = np.full(len(x), -1, dtype=np.int64)
    if len(segments):
        per_sample[: len(segments) * l_seg] = np.repeat(segments, l_seg)
    _coloured_lines(bottom, t, x, per_sample, cluster_color, channels, unit)
    for n in range(len(segments) + 1):
        bottom.axvline(n * l_seg / fs, color="0.55", linewidth=0.6, alpha=0.7, zorder=0)
    on_bottom = blended_transform_factory(bottom.transData, bottom.transAxes)
    # Cluster ids over the segments where they fit: the axes span about 9.5 in, an id
    # needs about 0.07 in per digit plus a margin; staggered in two rows when tight.
    digits = max((len(str(int(c))) for c in segments), default=1)
    segment_in = 9.5 * l_seg / fs / width
    need_in = 0.07 * digits + 0.06
    if len(segments) and 2 * segment_in >= need_in:
        stagger = segment_in < need_in
        for n, c in enumerate(segments):
            bottom.text((n + 0.5) * l_seg / fs, 0.985 - 0.06 * (stagger and n % 2),
                        "-" if c < 0 else str(int(c)), transform=on_bottom, ha="center",
                        va="top", fontsize=_SMALL - 1.5,
                        color=_text_color(cluster_color(c)) if c >= 0 else "0.5")
    used = sorted({int(c) for c in segments}, key=lambda c: (c < 0, c))
    handles = [Patch(facecolor=cluster_color(c), label="outlier" if c < 0 else f"cluster {c}")
               for c in used]
    if len(segments) * l_seg < len(x):
        if -1 not in used:
            handles.append(Patch(facecolor=UNLABELLED_COLOR, label="tail (< 1 window)"))
    _legend_right(bottom, _capped(handles, 12), "cluster", rows=6)
    bottom.set_title(f"researcher view: clusters per window  ({l_seg} samples = "
                     f"{l_seg / fs:g} s each)", fontsize=_LABEL, loc="left", color="0.3")
    bottom.set_ylabel(ylabel, fontsize=_LABEL)
    bottom.margins(x=0.0, y=0.2 if len(segments) and 2 * segment_in >= need_in else 0.12)

    if truth is not None:
        strip = axes[2]
        truth = np.asarray(truth).astype(np.int64).ravel()
        motions = list(truth_names) if truth_names is not None else None
        chromatic = iter(_TRUTH_COLORS * 4)
        palette = {}
        for code in sorted({int(v) for v in truth}):
            name = (motions[code] if motions is not None and 0 <= code < len(motions)
                    else str(code))
            palette[code] = (name, UNLABELLED_COLOR if name in ("rest", "none", "-1")
                             else next(chromatic))
        for start, end, code in _runs(truth):
            strip.axvspan(start / fs, end / fs, facecolor=palette[code][1], linewidth=0)
        strip.set_yticks([])
        strip.set_ylabel("truth", fontsize=_SMALL, rotation=0, ha="right", va="center")
        strip.tick_params(labelsize=_TICK)
        for side in ("top", "right", "left"):
            strip.spines[side].set_visible(False)
        handles = [Patch(facecolor=c, label=n) for n, c in palette.values()]
        strip.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.6),
                     fontsize=_SMALL, frameon=False, ncols=min(len(handles), 3),
                     title="ground truth", title_fontsize=_SMALL + 0.5, borderaxespad=0.0,
                     handlelength=1.2, columnspacing=0.8)
    axes[-1].set_xlabel("time (s)", fontsize=_LABEL)
    axes[-1].set_xlim(0, width)
    fig.suptitle(title or f"Extraction {extraction}: segmentation", fontsize=_TITLE,
                 fontweight="bold")
    _footer(fig, legends=[_channel_handles(channels, "0.25", 1.6)])
    return fig


# -- 6b. parameter sweeps ---------------------------------------------------------------

#: The scores `sweep_scores` draws: (row key, panel title, colour map, number format).
_SWEEP_SCORES = (
    ("explained", "share of samples explained", "Blues", "{:.0%}"),
    ("stability", "label stability (bootstrap ARI)", "Greens", "{:.2f}"),
    ("compactness", "compactness (MSE / m_sim, lower is tighter)", "Oranges_r", "{:.2f}"),
    ("n_primitives", "primitives found", "Purples", "{:.0f}"),
)


def _sweep_axis_label(value) -> str:
    return value if isinstance(value, str) else f"{value:.3g}"


def sweep_scores(rows, *, title: str | None = None) -> Figure:
    """The scores of a parameter sweep (`mdssb.sweep`) as heatmaps over l_seg x m_sim.

    One row of panels per ``q``, one panel per score; a missing score (no bootstrap,
    no clustered segment) is drawn grey. A sweep over several representations (or one
    other than ``"shape"``) has a row per representation and ``q``, grouped by
    representation, each labelled with its representation.

    Parameters
    ----------
    rows : list of dict
        As returned by :func:`mdssb.sweep`.
    title : str, optional

    Returns
    -------
    Figure

    Examples
    --------
    >>> from mdssb import plots
    >>> rows = [{"l_seg": 100, "m_sim": m, "q": 0.5, "explained": e, "stability": None,
    ...          "compactness": 0.4, "n_primitives": 3} for m, e in ((5e-4, 0.6), (1e-3, 0.7))]
    >>> fig = plots.sweep_scores(rows)
    >>> [ax.get_title() for ax in fig.axes][:2]
    ['share of samples explained', 'label stability (bootstrap ARI)']

    Each representation of the grid gets rows of its own:

    >>> rows += [{**r, "representation": "spectrum"} for r in rows]
    >>> [ax.get_ylabel() for ax in plots.sweep_scores(rows).axes[::4]]
    ['shape\\nl_seg (samples), q = 0.5', 'spectrum\\nl_seg (samples), q = 0.5']
    """
    rows = list(rows)
    title = title or "Parameter sweep: what each setting of MDSSB finds"
    if not rows:
        return _empty_figure(title, "Nothing to show: the sweep has no points.")

    def represented(row):  # a row of a sweep made before there was a choice: "shape"
        return row.get("representation", "shape")

    l_segs = list(dict.fromkeys(r["l_seg"] for r in rows))
    m_sims = list(dict.fromkeys(r["m_sim"] for r in rows))
    qs = list(dict.fromkeys(r["q"] for r in rows))
    representations = list(dict.fromkeys(represented(r) for r in rows))
    present = {(represented(r), r["q"]) for r in rows}
    panel_rows = [(rep, q) for rep in representations for q in qs if (rep, q) in present]
    named = representations != ["shape"]
    fig = _new_figure(4.2 * len(_SWEEP_SCORES),
                      max(3.0, 0.55 * len(l_segs) + 2.2) * len(panel_rows) + 0.6)
    axes = fig.subplots(len(panel_rows), len(_SWEEP_SCORES), squeeze=False)
    for i, (rep, q) in enumerate(panel_rows):
        at = {(r["l_seg"], r["m_sim"]): r for r in rows if r["q"] == q and represented(r) == rep}
        for j, (key, name, cmap_name, fmt) in enumerate(_SWEEP_SCORES):
            ax = axes[i, j]
            grid = np.array([[np.nan if at.get((seg, m), {}).get(key) is None
                              else float(at[(seg, m)][key]) for m in m_sims]
                             for seg in l_segs])
            cmap = matplotlib.colormaps[cmap_name].with_extremes(bad="#eeeeee")
            shown = np.ma.masked_invalid(grid)
            ax.imshow(shown, cmap=cmap, aspect="auto")
            low, high = (float(shown.min()), float(shown.max())) if shown.count() else (0, 1)
            if key == "stability" and not shown.count():
                # A sweep over one recording has nothing to resample: say so, not grey.
                ax.text((len(m_sims) - 1) / 2, (len(l_segs) - 1) / 2,
                        "not measured:\nneeds 2 or more recordings", ha="center",
                        va="center", fontsize=_LABEL, color="0.25")
            for a in range(len(l_segs)):
                for b in range(len(m_sims)):
                    v = grid[a, b]
                    if np.isfinite(v):
                        level = 0.5 if high == low else (v - low) / (high - low)
                        if cmap_name.endswith("_r"):
                            level = 1 - level
                        ax.text(b, a, fmt.format(v), ha="center", va="center",
                                fontsize=_SMALL, color="white" if level > 0.6 else "0.1")
            ax.set_xticks(range(len(m_sims)), [_sweep_axis_label(m) for m in m_sims],
                          fontsize=_TICK)
            ax.set_yticks(range(len(l_segs)), [str(v) for v in l_segs], fontsize=_TICK)
            ax.tick_params(length=0)
            ax.set_xlabel("m_sim", fontsize=_LABEL)
            if j == 0:
                ax.set_ylabel((f"{rep}\n" if named else "") + f"l_seg (samples), q = {q:g}",
                              fontsize=_LABEL)
            ax.set_title(name, fontsize=_LABEL)
    fig.suptitle(title, fontsize=_TITLE, fontweight="bold")
    return fig


# -- 7. dispatcher ---------------------------------------------------------------------

_PREVALENCE_ARGS = ("n_bootstrap", "confidence", "random_state")
_FOURIER_ARGS = ("threshold", "n_grid", "max_hz")


def available_figures(model, n_extractions: int | None = None) -> list[str]:
    """The concrete figure names :func:`figure` accepts for ``model``.

    Examples
    --------
    >>> from mdssb import MDSSB, plots, preprocess_many, synthetic
    >>> library = synthetic.library(6, seed=1)
    >>> features, groups = preprocess_many(library), [e.group for e in library]
    >>> model = MDSSB(m_sim="auto", n_bootstrap=0).fit(features)
    >>> plots.available_figures(model, n_extractions=2)[:4]
    ['library', 'occurrence', 'prevalence', 'fourier']
    >>> plots.available_figures(model, n_extractions=2)[-2:]
    ['segmentation-0', 'segmentation-1']
    """
    names = ["library", "occurrence", "prevalence", "fourier"]
    names += [f"primitive-{p.id}" for p in _primitives(model)]
    if n_extractions is None:
        n_extractions = len(getattr(model, "n_samples_", []) or [])
    names += [f"segmentation-{k}" for k in range(int(n_extractions))]
    return names


def describe_figures(model, n_extractions: int) -> str:
    """The figure names :func:`figure` accepts for ``model``, in words, for a message.

    Examples
    --------
    >>> from mdssb import MDSSB, preprocess_many, synthetic
    >>> model = MDSSB(m_sim=0.02, n_bootstrap=0).fit(
    ...     preprocess_many(synthetic.library(4, seed=1)))
    >>> text = describe_figures(model, 4)
    >>> text.startswith("library, occurrence, prevalence, fourier, primitive-<id>")
    True
    >>> text.endswith("segmentation-<index> (index in 0..3)")
    True
    """
    pids = [str(p.id) for p in getattr(model, "primitives_", []) or []]
    valid = ["library", "occurrence", "prevalence", "fourier",
             f"primitive-<id> (id in {', '.join(pids)})" if pids
             else "primitive-<id> (none: the model has no primitives)"]
    if n_extractions:
        valid.append(f"segmentation-<index> (index in 0..{n_extractions - 1})")
    return ", ".join(valid)


def _unknown(name, model, n_extractions) -> InputError:
    return InputError("figure", f"unknown name {name!r}; valid names: "
                                f"{describe_figures(model, n_extractions)}")


def _need(value, what: str, name: str):
    if value is None:
        raise InputError(what, f"needed by figure {name!r}")
    return value


def figure(name: str, model, features=None, groups=None, **kw) -> Figure:
    """A figure by name, as the service serves them (see :data:`FIGURE_NAMES`).

    Parameters
    ----------
    name : str
        ``"library"``, ``"primitive-<id>"``, ``"occurrence"``, ``"prevalence"``,
        ``"fourier"`` or ``"segmentation-<index>"``.
    model : fitted MDSSB
    features : list of ndarray, optional
        Training features (needed by ``fourier`` and ``segmentation-*``; ``library`` and
        ``primitive-*`` draw the instances with them).
    groups : sequence of str, optional
        Tooth group of each training extraction (needed by ``occurrence``,
        ``prevalence`` and ``fourier``; ``library`` draws pies with them). With them
        the ``library``, ``occurrence`` and ``prevalence`` figures draw the
        :func:`mdssb.analysis.evidence_warnings` of the library.
    **kw
        Passed to the figure function. ``prevalence`` and ``fourier`` also take
        ``table=`` (a precomputed analysis table) and the analysis options
        (``n_bootstrap``, ``confidence``, ``random_state``; ``threshold``, ``n_grid``,
        ``max_hz``). ``library``, ``occurrence`` and ``primitive-<id>`` take the
        library's prevalence table as ``table=`` too: their warnings then name the
        shares whose interval is wider than the share.

    Raises
    ------
    InputError
        For an unknown name (field ``"figure"``; the detail lists the valid ones), a
        primitive id (``"primitive"``) or extraction index (``"figure"``) out of range,
        or a missing input (``"features"``, ``"groups"``).

    Examples
    --------
    >>> from mdssb import MDSSB, plots, preprocess_many, synthetic
    >>> library = synthetic.library(6, seed=1)
    >>> features, groups = preprocess_many(library), [e.group for e in library]
    >>> model = MDSSB(m_sim="auto", n_bootstrap=0).fit(features)
    >>> fig = plots.figure("prevalence", model, features, groups, n_bootstrap=50)
    >>> type(fig).__name__
    'Figure'
    >>> from mdssb import InputError
    >>> try:
    ...     plots.figure("fourier", model)
    ... except InputError as error:
    ...     print(error)
    features: needed by figure 'fourier'
    """
    if not isinstance(name, str):
        raise InputError("figure", f"name must be a string, got {name!r}")
    n_extractions = len(features) if features is not None else len(
        getattr(model, "n_samples_", []) or [])
    key = name.strip().lower()
    if key == "library":
        kw.setdefault("prevalence_table", kw.pop("table", None))
        return primitive_library(model, features, groups, **kw)
    if key == "occurrence":
        kw.setdefault("prevalence_table", kw.pop("table", None))
        return occurrence_pies(model, _need(groups, "groups", name), **kw)
    if key == "prevalence":
        table = kw.pop("table", None)
        options = {k: kw.pop(k) for k in _PREVALENCE_ARGS if k in kw}
        primitives = _primitives(model)
        if table is None:
            table = analysis.prevalence(model.sample_labels_, _need(groups, "groups", name),
                                        len(primitives), **options)
        if len(table.get("primitives", [])) == len(primitives):
            names = _names(primitives)
            kw.setdefault("names", [names[p.id] for p in primitives])
            kw.setdefault("kinds", [p.kind for p in primitives])
            kw.setdefault("warnings", _evidence(primitives, groups, table))
        return prevalence_heatmap(table, **kw)
    if key == "fourier":
        table = kw.pop("table", None)
        options = {k: kw.pop(k) for k in _FOURIER_ARGS if k in kw}
        if table is None:
            table = analysis.fourier_baseline(
                _need(features, "features", name), _need(groups, "groups", name),
                _channels(model), fs=_fs(model), **options)
        return fourier_grid(table, **kw)
    match = re.fullmatch(r"primitive-(\d+)", key)
    if match:
        kw.setdefault("prevalence_table", kw.pop("table", None))
        return primitive_overlay(model, int(match.group(1)), features, **kw)
    match = re.fullmatch(r"segmentation-(\d+)", key)
    if match:
        index = int(match.group(1))
        kw.pop("table", None)  # a segmentation draws no analysis table
        features = _need(features, "features", name)
        if index >= len(features):
            raise InputError("figure", f"{name!r} names extraction {index}, which is out of "
                             f"range (0..{len(features) - 1})")
        if "title" not in kw and groups is not None and index < len(groups):
            kw["title"] = f"Extraction {index} ({groups[index]}): segmentation"
        return segmentation(model, features, index, **kw)
    raise _unknown(name, model, n_extractions)
