// The library explorer: the libraries, and one library's primitives, evidence warnings,
// prevalence, occurrence, Fourier baseline and the segmentation of its recordings.

import { api, h, lineChart, me, movementColor, pct, route, seconds, when } from "./core.js";

const PAGE = 20;
// Features are resampled to 100 Hz by preprocessing, so sample i is at i / 100 s.
const FS = 100;
const UNEXPLAINED = "unexplained";
const CURVE_POINTS = 120;

// Rotation vectors come in radians and positions in metres; teachers read degrees and
// millimetres.
const UNITS = {
  r: { scale: 180 / Math.PI, unit: "degrees" },
  p: { scale: 1000, unit: "mm" },
  f: { scale: 1, unit: "newtons" },
  t: { scale: 1, unit: "newton metres" },
};

export function channelUnit(channel) {
  return UNITS[String(channel)[0]] || { scale: 1, unit: "" };
}

export function isTeacher(who) {
  return who && (who.role === "admin" || who.role === "researcher");
}

function shortId(id) {
  return id ? String(id).slice(0, 8) : "–";
}

function kindCounts(kinds) {
  const counts = new Map();
  for (const k of kinds) counts.set(k, (counts.get(k) || 0) + 1);
  return counts;
}

function kindChips(kinds) {
  const counts = kindCounts(kinds);
  if (!counts.size) return h("span", { text: "none" });
  return h("ul", { class: "kind-chips" },
    [...counts].map(([kind, n]) => h("li", { class: "kind-chip" },
      h("span", { class: "kind-swatch", "aria-hidden": "true", style: { background: movementColor(kind) } }),
      `${n} ${kind}`)));
}

/** Previous/next links over an API listing; `hashFor(offset)` makes each link. */
export function pager({ offset, limit, total, hashFor, label }) {
  const last = Math.min(offset + limit, total);
  const shown = total ? `${offset + 1}–${last} of ${total}` : "none";
  return h("nav", { class: "pager", "aria-label": label },
    offset > 0
      ? h("a", { href: hashFor(Math.max(0, offset - limit)), rel: "prev" }, "← Previous")
      : null,
    h("span", { class: "pager-range", "aria-live": "polite", text: shown }),
    last < total ? h("a", { href: hashFor(offset + limit), rel: "next" }, "Next →") : null);
}

/** showProblem puts its summary first in the form: moved below the form's heading, where
 * it reads as part of the form it is about. */
export function underHeading(form) {
  const summary = form.querySelector(":scope > .problem-summary");
  const heading = form.querySelector(":scope > h2");
  if (summary && heading) heading.after(summary);
}

function offsetOf(query) {
  const n = Number.parseInt((query && query.offset) || "0", 10);
  return Number.isFinite(n) && n > 0 ? n : 0;
}

// ---------------------------------------------------------------- #/libraries

async function libraryList(_params, main, query) {
  const offset = offsetOf(query);
  const [who, page] = await Promise.all([me(), api("/v1/libraries", { query: { limit: PAGE, offset } })]);
  const teacher = isTeacher(who);
  const root = h("section", { class: "libraries", "data-page": "libraries" });
  root.append(
    h("h1", { text: "Libraries" }),
    h("p", { class: "lead", text:
      "Each library is what one job learnt from a set of expert recordings: the movement " +
      "primitives that recur in them. Open one to see its primitives and how much of each " +
      "tooth group's motion they explain." }));
  if (!page.items.length) {
    root.append(h("p", { class: "empty", text: offset ? "No libraries on this page." :
      "No library yet. A teacher builds one from the Jobs page." }));
  } else {
    root.append(h("table", { class: "data libraries-table" },
      h("caption", { text: `Libraries, oldest first (${page.total} in all)` }),
      h("thead", {}, h("tr", {},
        ["Library", "Made by job", "Extractions", "Primitives by kind", "m_sim used", "Created"]
          .map((t) => h("th", { scope: "col", text: t })))),
      h("tbody", {}, page.items.map((lib) => h("tr", { "data-library-id": lib.id },
        h("th", { scope: "row" }, h("a", { href: `#/libraries/${lib.id}` }, `Library ${shortId(lib.id)}`)),
        h("td", {}, teacher
          ? h("a", { href: `#/jobs/${lib.job_id}` }, h("code", { text: shortId(lib.job_id) }))
          : h("code", { text: shortId(lib.job_id) })),
        h("td", { class: "num", text: lib.n_extractions }),
        h("td", {}, `${lib.n_primitives}: `, kindChips(lib.kinds)),
        h("td", { class: "num", text: lib.m_sim.toPrecision(3) }),
        h("td", { text: when(lib.created_at) }))))));
  }
  root.append(pager({ offset, limit: PAGE, total: page.total, label: "Pages of libraries",
    hashFor: (o) => `#/libraries?offset=${o}` }));
  main.append(root);
}

// ---------------------------------------------------------------- #/libraries/:id

async function libraryDetail({ id }, main) {
  const base = `/v1/libraries/${encodeURIComponent(id)}`;
  const [who, lib, prevalence, occurrence, fourier] = await Promise.all([
    me(), api(base), api(`${base}/prevalence`), api(`${base}/occurrence`), api(`${base}/fourier`),
  ]);
  const urls = [];
  const state = { alive: true, urls };
  const byId = new Map(lib.primitives.map((p) => [p.id, p]));
  const root = h("section", { class: "library", "data-page": "library", "data-library-id": lib.id });
  root.append(header(lib, isTeacher(who)), warnings(lib.warnings, byId));
  root.append(primitivesSection(lib));
  root.append(prevalenceSection(prevalence, byId));
  root.append(occurrenceSection(occurrence, byId));
  root.append(fourierSection(fourier, lib.channel_labels));
  root.append(segmentationSection(lib, base, state));
  main.append(root);
  const stopFitting = fitCharts(root);
  // Lets a reader (and a test) know every table and chart is in place.
  root.dataset.ready = "true";
  return () => {
    state.alive = false;
    stopFitting();
    urls.forEach((u) => URL.revokeObjectURL(u));
  };
}

function header(lib, teacher) {
  const p = lib.params || {};
  const groups = kindCounts(lib.groups);
  return h("header", { class: "library-header" },
    h("p", { class: "breadcrumb" }, h("a", { href: "#/libraries" }, "Libraries"), " / ", shortId(lib.id)),
    h("h1", { text: `Library ${shortId(lib.id)}` }),
    h("p", { class: "lead" },
      `Learnt from ${lib.extraction_ids.length} recordings (`,
      [...groups].map(([g, n]) => `${n} ${g}`).join(", "),
      `) on ${when(lib.created_at)}, by job `,
      teacher ? h("a", { href: `#/jobs/${lib.job_id}` }, h("code", { text: shortId(lib.job_id) }))
        : h("code", { text: shortId(lib.job_id) }),
      `. ${lib.primitives.length} primitives from ${lib.n_clusters} clusters.`),
    h("dl", { class: "facts" },
      fact("Segment length", `${p.l_seg} samples (${seconds((p.l_seg || 0) / FS)})`),
      fact("Similarity threshold (m_sim)", `${lib.m_sim.toPrecision(3)}${p.m_sim === "auto" ? " (chosen from the data)" : ""}`),
      fact("Representation", p.representation),
      fact("Mining stops at (q)", p.q),
      fact("Channels", (lib.channels || []).map((c) => lib.channel_labels[c] || c).join("; "))));
}

function fact(term, value) {
  return [h("dt", { text: term }), h("dd", { text: value ?? "–" })];
}

function warnings(list, byId) {
  const section = h("section", { class: "warnings", "aria-labelledby": "warnings-heading" },
    h("h2", { id: "warnings-heading", text: list.length ? `Where the evidence is thin (${list.length})` : "Evidence" }));
  if (!list.length) {
    section.classList.add("none");
    section.append(h("p", { text: "No warnings: every group has enough recordings and every share a narrow interval." }));
    return section;
  }
  section.append(h("ul", {}, list.map((w) => h("li", { class: "warning", "data-code": w.code },
    w.message,
    w.primitive !== null && w.primitive !== undefined && byId.has(w.primitive)
      ? h("span", { class: "about" }, " (", jumpTo(`primitive-${w.primitive}`, `see ${byId.get(w.primitive).name}`), ")")
      : null))));
  return section;
}

// A hash link would be taken for a route: a button that scrolls instead.
function jumpTo(id, text) {
  return h("button", { type: "button", class: "link", on: { click: () => {
    const target = document.getElementById(id);
    if (target) {
      target.scrollIntoView({ block: "start" });
      target.setAttribute("tabindex", "-1");
      target.focus({ preventScroll: true });
    }
  } } }, text);
}

/** "twisting (about the long axis)" -> "twisting": short enough for a chart's legend. */
export function shortLabel(label) {
  return String(label).split(" (")[0];
}

// -- charts drawn at the width they are shown at -----------------------------------------

// lineChart writes its text 11 units high in a viewBox that scales with the element:
// drawn 560 units wide in a 350 px card that text came out 7 px high, and across a wide
// page it grows as much. A chart drawn as wide as its holder (a little narrower, so the
// text comes out near 12.5 px), and again when that width changes by more than a tenth,
// keeps readable text in a card and across the page alike.
const TEXT_SCALE = 1.15;
const REFIT = 0.1;

/** A holder whose chart `draw(width)` is drawn by fitCharts once it is in the page. */
export function chartSlot(draw, { fallback = 480 } = {}) {
  const slot = h("div", { class: "chart-slot" });
  slot.drawChart = draw;
  slot.fallbackWidth = fallback;
  return slot;
}

function paint(slot, width) {
  slot.dataset.width = String(width);
  const units = width ? Math.round(width / TEXT_SCALE) : slot.fallbackWidth;
  slot.replaceChildren(slot.drawChart(Math.max(200, units)));
}

/**
 * Draw every chartSlot under `root` (in the page) at its width now, and again when that
 * width changes (a window resized, a tablet turned). Returns the function that stops
 * watching, for the view's cleanup.
 */
export function fitCharts(root) {
  const slots = [...root.querySelectorAll(".chart-slot")];
  // Every width is read before any chart is drawn: one layout, not one per chart.
  const widths = slots.map((slot) => slot.clientWidth);
  slots.forEach((slot, i) => paint(slot, widths[i]));
  if (typeof ResizeObserver !== "function") return () => {};
  let frame = 0;
  const due = new Map();
  const observer = new ResizeObserver((entries) => {
    for (const entry of entries) {
      const width = Math.round(entry.contentRect.width);
      const drawn = Number(entry.target.dataset.width) || 0;
      if (width && Math.abs(width - drawn) > drawn * REFIT) due.set(entry.target, width);
    }
    // Drawn in the next frame: a redraw changes the holder's height, and within this
    // callback that would be a resize loop.
    if (due.size && !frame) {
      frame = requestAnimationFrame(() => {
        frame = 0;
        due.forEach((width, slot) => slot.isConnected && paint(slot, width));
        due.clear();
      });
    }
  });
  slots.forEach((slot) => observer.observe(slot));
  return () => {
    observer.disconnect();
    if (frame) cancelAnimationFrame(frame);
  };
}

/**
 * A chart's legend as a list under it, in the page's own text: it wraps within a narrow
 * card, where lineChart's single row of labels ran past the card's edge.
 */
export function chartLegend(series) {
  return h("ul", { class: "chart-legend" }, series.map((s) => h("li", {},
    h("span", { class: "legend-line", "aria-hidden": "true", style: { background: s.color || "currentColor" } }),
    s.label)));
}

/** `svg` without lineChart's own legend (a chartLegend stands for it). */
export function dropLegend(svg) {
  const legend = svg.querySelector("g.legend");
  if (legend) legend.remove();
  return svg;
}

// -- primitives ------------------------------------------------------------------------

function primitivesSection(lib) {
  const kinds = new Map();
  for (const p of lib.primitives) {
    if (!kinds.has(p.kind)) kinds.set(p.kind, []);
    kinds.get(p.kind).push(p);
  }
  return h("section", { class: "primitives", "aria-labelledby": "primitives-heading" },
    h("h2", { id: "primitives-heading", text: "Primitives by movement" }),
    h("p", { class: "hint", text:
      "Each curve is the average of a primitive's instances, centred on its mean; the shaded " +
      "band is one standard deviation across instances. Rotations are in degrees." }),
    [...kinds].map(([kind, prims]) => h("section", { class: "kind", "data-kind": kind },
      h("h3", {}, h("span", { class: "kind-swatch", "aria-hidden": "true", style: { background: movementColor(kind) } }),
        `${kind} (${prims.length})`),
      h("div", { class: "cards" }, prims.map((p) => primitiveCard(p, lib))))));
}

function primitiveCard(p, lib) {
  const channels = lib.channels || [];
  const d = p.duration_s || {};
  return h("article", { class: "primitive", id: `primitive-${p.id}`, "data-primitive-id": p.id, "data-kind": p.kind },
    h("h4", { text: p.name }),
    chartSlot((width) => meanCurveChart(p, channels, lib.channel_labels || {}, { width })),
    chartLegend(channels.map((c) => ({ label: `${c} ${shortLabel((lib.channel_labels || {})[c] || c)}`, color: CHANNEL_COLORS[c] }))),
    h("dl", { class: "facts" },
      fact("Instances", p.n_instances),
      fact("Duration", `${seconds(d.mean)} on average (± ${seconds(d.std)}; ${seconds(d.min)} to ${seconds(d.max)})`),
      fact("Motion energy", channels.map((c) => `${c} ${shortLabel(lib.channel_labels[c] || c)} ${pct(p.energy_share[c])}`).join(", "))),
    h("details", { class: "researchers" },
      h("summary", { text: "For researchers" }),
      h("dl", { class: "facts" },
        fact("Primitive id", p.id),
        fact("Cluster sequence", p.labels.join(" → ")),
        fact("Length", `${p.length} segments, mean curve of ${p.mean_curve.length} samples`))));
}

/**
 * The mean curve per channel with its spread as a shaded band, drawn with lineChart so
 * it looks like every other chart: each channel's mean ± spread are passed as extra
 * series (so the y range holds the band), then their two lines are replaced by one
 * filled area on the chart's own scale.
 */
export function meanCurveChart(p, channels, labels, { width = 560 } = {}) {
  // Every few samples are enough: the curves are low-passed at 1 Hz, and a page holds
  // many of these charts.
  const step = Math.max(1, Math.floor(p.mean_curve.length / CURVE_POINTS));
  const rows = p.mean_curve.filter((_, i) => i % step === 0);
  const spread = p.spread.length === p.mean_curve.length ? p.spread.filter((_, i) => i % step === 0) : [];
  const n = rows.length;
  const t = Array.from({ length: n }, (_, i) => (i * step) / FS);
  const means = [];
  const bounds = [];
  channels.forEach((c, j) => {
    const { scale } = channelUnit(c);
    const mean = rows.map((row) => row[j] * scale);
    const sd = spread.length === n ? spread.map((row) => row[j] * scale) : [];
    const color = CHANNEL_COLORS[c] || undefined;
    means.push({ label: `${c} ${shortLabel(labels[c] || c)}`, values: mean, color });
    if (sd.length === n) {
      bounds.push({ label: `${c} + spread`, values: mean.map((v, i) => v + sd[i]), color },
        { label: `${c} − spread`, values: mean.map((v, i) => v - sd[i]), color });
    }
  });
  const units = [...new Set(channels.map((c) => channelUnit(c).unit))].join(", ");
  const svg = lineChart({ t, series: [...means, ...bounds], height: 220, width,
    xLabel: "time (s)", yLabel: units });
  svg.setAttribute("aria-label", `Mean curve of ${p.name} (${units}): ${channels.map((c) => labels[c] || c).join(", ")}, with the spread across its ${p.n_instances} instances`);
  const paths = [...svg.querySelectorAll("path.series")];
  const boundPaths = paths.slice(means.length);
  for (let k = 0; k + 1 < boundPaths.length; k += 2) {
    const upper = points(boundPaths[k].getAttribute("d"));
    const lower = points(boundPaths[k + 1].getAttribute("d")).reverse();
    if (upper.length && lower.length) {
      const area = h("svg:path", {
        class: "spread", d: `M${[...upper, ...lower].join("L")}Z`,
        fill: boundPaths[k].getAttribute("stroke"), "fill-opacity": 0.18, stroke: "none",
      }, h("svg:title", { text: `${means[k / 2].label}: ± one standard deviation` }));
      paths[0].before(area);
    }
    boundPaths[k].remove();
    boundPaths[k + 1].remove();
  }
  // The card lists the channels under the chart (chartLegend).
  dropLegend(svg);
  return svg;
}

// Fixed per channel, so one channel has one colour on every chart of the view.
export const CHANNEL_COLORS = {
  rx: "#D55E00", ry: "#009E73", rz: "#0072B2",
  px: "#CC79A7", py: "#E69F00", pz: "#56B4E9",
  fx: "#D55E00", fy: "#009E73", fz: "#0072B2",
  tx: "#CC79A7", ty: "#E69F00", tz: "#56B4E9",
};

function points(d) {
  return [...String(d || "").matchAll(/[ML](-?[\d.]+),(-?[\d.]+)/g)].map((m) => `${m[1]},${m[2]}`);
}

// -- heatmap tables --------------------------------------------------------------------

function hexRgb(hex) {
  const v = hex.replace("#", "");
  return [0, 2, 4].map((i) => Number.parseInt(v.slice(i, i + 2), 16));
}

function luminance([r, g, b]) {
  const lin = (c) => {
    const s = c / 255;
    return s <= 0.03928 ? s / 12.92 : ((s + 0.055) / 1.055) ** 2.4;
  };
  return 0.2126 * lin(r) + 0.7152 * lin(g) + 0.0722 * lin(b);
}

/**
 * A cell's background for `share` in `color`, and the text colour that reads best on it.
 * The square root spreads the small shares most cells hold over more of the ramp; the
 * text is black or white, whichever contrasts more (never below 4.5:1).
 */
export function heatColors(share, color) {
  const x = Math.sqrt(Math.max(0, Math.min(1, share || 0))) * 0.85;
  const rgb = hexRgb(color).map((c) => Math.round(255 + (c - 255) * x));
  const l = luminance(rgb);
  const text = (1.05 / (l + 0.05)) > ((l + 0.05) / 0.05) ? "#ffffff" : "#000000";
  return { background: `rgb(${rgb.join(",")})`, color: text };
}

function shareCell(value, low, high, color, attrs = {}) {
  if (value === null || value === undefined) return h("td", { class: "heat", ...attrs, text: "–" });
  const wide = low !== null && high !== null && low !== undefined && high - low > value;
  const { background, color: ink } = heatColors(value, color);
  return h("td", {
    class: ["heat", wide && "wide"], "data-value": value, ...attrs,
    style: { background, color: ink },
    title: wide ? "The interval is wider than the share itself: tentative" : null,
  },
  h("span", { class: "share", text: pct(value) }),
  low !== null && low !== undefined
    ? h("span", { class: "interval", text: ` (${pct(low)}–${pct(high)})` }) : null,
  wide ? h("span", { class: "visually-hidden", text: " wide interval" }) : null);
}

/**
 * A groups x columns heatmap: `columns` [{key, label, color}], values[g][c] with their
 * intervals, then the unexplained share of each group in grey.
 */
function heatTable({ id, caption, table, columns, valueAt }) {
  const unexplainedColor = movementColor(UNEXPLAINED);
  const hasUnexplained = Array.isArray(table.unexplained);
  return h("table", { class: "data heatmap", id },
    h("caption", { text: caption }),
    h("thead", {}, h("tr", {},
      h("th", { scope: "col", text: "Tooth group" }),
      columns.map((c) => h("th", { scope: "col", "data-col": c.key },
        h("span", { class: "kind-swatch", "aria-hidden": "true", style: { background: c.color } }), c.label)),
      hasUnexplained ? h("th", { scope: "col", "data-col": UNEXPLAINED, class: "unexplained" }, "unexplained") : null)),
    h("tbody", {}, table.groups.map((g, gi) => h("tr", { "data-group": g },
      h("th", { scope: "row" }, g, h("span", { class: "n", text: ` (${table.n_extractions[gi]} recordings)` })),
      columns.map((c, ci) => shareCell(...valueAt(gi, ci), c.color, { "data-col": c.key })),
      hasUnexplained ? shareCell(table.unexplained[gi],
        table.unexplained_ci_low ? table.unexplained_ci_low[gi] : null,
        table.unexplained_ci_high ? table.unexplained_ci_high[gi] : null,
        unexplainedColor, { "data-col": UNEXPLAINED }) : null))));
}

function prevalenceSection(prev, byId) {
  const columns = prev.primitives.map((pid) => {
    const p = byId.get(pid);
    return { key: String(pid), label: p ? p.name : `primitive ${pid}`, color: movementColor(p ? p.kind : "") };
  });
  const level = Math.round((prev.confidence || 0.95) * 100);
  const section = h("section", { class: "prevalence", "aria-labelledby": "prevalence-heading" },
    h("h2", { id: "prevalence-heading", text: "How much of each group's motion each primitive explains" }),
    h("p", { class: "hint", text:
      `Each cell: the share of a tooth group's samples that fall in the primitive's instances, ` +
      `with its ${level}% interval (${prev.n_bootstrap} bootstrap resamples of the recordings) in ` +
      `brackets. "unexplained" is what no primitive covers. Darker: a larger share. A dashed ` +
      `border: the interval is wider than the share, so the share is tentative.` }),
    h("div", { class: "table-wrap", tabindex: 0, role: "region", "aria-label": "Table, scrolls sideways" }, heatTable({
      id: "prevalence-table", caption: "Share of each group's motion, per primitive", table: prev, columns,
      valueAt: (g, c) => [prev.values[g][c], prev.ci_low[g][c], prev.ci_high[g][c]],
    })));
  const bm = prev.by_movement;
  if (bm) {
    section.append(h("div", { class: "table-wrap", tabindex: 0, role: "region", "aria-label": "Table, scrolls sideways" }, heatTable({
      id: "movement-table", caption: "The same, with the primitives of each movement kind together", table: bm,
      columns: bm.movements.map((m) => ({ key: m, label: m, color: movementColor(m) })),
      valueAt: (g, c) => [bm.values[g][c], bm.ci_low[g][c], bm.ci_high[g][c]],
    })));
  }
  return section;
}

function occurrenceSection(occ, byId) {
  const groups = occ.groups;
  return h("section", { class: "occurrence", "aria-labelledby": "occurrence-heading" },
    h("h2", { id: "occurrence-heading", text: "Where each primitive occurs" }),
    h("p", { class: "hint", text:
      "Each row: how a primitive's instances are shared among the tooth groups (the count of " +
      "instances in brackets); a row adds up to 100%. The last row is each group's share of " +
      "samples no primitive explains." }),
    h("div", { class: "table-wrap", tabindex: 0, role: "region", "aria-label": "Table, scrolls sideways" }, h("table", { class: "data heatmap", id: "occurrence-table" },
      h("caption", { text: "Share of each primitive's instances by tooth group" }),
      h("thead", {}, h("tr", {}, h("th", { scope: "col", text: "Primitive" }),
        groups.map((g) => h("th", { scope: "col", "data-col": g, text: g })))),
      h("tbody", {},
        occ.primitives.map((pid, pi) => {
          const p = byId.get(pid);
          const color = movementColor(p ? p.kind : "");
          return h("tr", { "data-primitive-id": pid },
            h("th", { scope: "row", text: p ? p.name : `primitive ${pid}` }),
            groups.map((g, gi) => {
              const cell = shareCell(occ.values[pi][gi], null, null, color, { "data-col": g });
              cell.append(h("span", { class: "count", text: ` (${occ.counts[pi][gi]})` }));
              return cell;
            }));
        }),
        Array.isArray(occ.unexplained) ? h("tr", { class: "unexplained", "data-primitive-id": UNEXPLAINED },
          h("th", { scope: "row", text: "unexplained (share of the group's samples)" }),
          groups.map((g, gi) => shareCell(occ.unexplained[gi], null, null, movementColor(UNEXPLAINED), { "data-col": g })))
          : null))));
}

// -- Fourier baseline ------------------------------------------------------------------

function fourierSection(f, labels) {
  const groupColors = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9"];
  const hz = (v) => (v === null || v === undefined ? "–" : `${v.toFixed(2)} Hz`);
  return h("section", { class: "fourier", "aria-labelledby": "fourier-heading" },
    h("h2", { id: "fourier-heading", text: "Fourier baseline" }),
    h("p", { class: "hint", text:
      "The method the study compared against: the frequencies each group's recordings move " +
      "at, pooled over recordings and smoothed into a density (KDE). The peak is the most " +
      "common frequency. It says how fast teeth are moved, not which movements." }),
    h("div", { class: "table-wrap", tabindex: 0, role: "region", "aria-label": "Table, scrolls sideways" }, h("table", { class: "data", id: "fourier-table" },
      h("caption", { text: "Peak frequency per tooth group and channel" }),
      h("thead", {}, h("tr", {}, h("th", { scope: "col", text: "Tooth group" }),
        f.channels.map((c) => h("th", { scope: "col", "data-col": c, text: labels[c] || c })))),
      h("tbody", {}, f.groups.map((g, gi) => h("tr", { "data-group": g },
        h("th", { scope: "row", text: g }),
        f.channels.map((c, ci) => h("td", { class: "num", "data-col": c, text: hz(f.peak_hz[gi][ci]) }))))))),
    h("div", { class: "cards" }, f.channels.map((c, ci) => {
      const series = f.groups.map((g, gi) => ({ label: g, values: f.density[gi][ci], color: groupColors[gi % groupColors.length] }));
      return h("figure", { class: "chart-card" },
        chartSlot((width) => dropLegend(lineChart({
          t: f.frequency_hz, height: 220, width, xLabel: "frequency (Hz)", yLabel: "density", series,
        }))),
        chartLegend(series),
        h("figcaption", { text: `${labels[c] || c} [${c}]` }));
    })));
}

// -- segmentation of a training recording ---------------------------------------------

function segmentationSection(lib, base, state) {
  const byId = new Map(lib.primitives.map((p) => [p.id, p]));
  const groups = lib.groups || [];
  const out = h("div", { class: "segmentation-view", "aria-live": "polite" });
  const select = h("select", { id: "segmentation-extraction", name: "extraction" },
    h("option", { value: "", text: "Choose a recording…" }),
    lib.extraction_ids.map((eid, i) => (eid ? h("option", { value: `${i}:${eid}`,
      text: `#${i + 1}, ${groups[i] || "?"} (${shortId(eid)})` }) : null)));
  select.addEventListener("change", async () => {
    out.replaceChildren();
    if (!select.value) return;
    const [index, eid] = select.value.split(":");
    out.append(h("p", { class: "loading", text: "Loading…" }));
    try {
      const labels = await api(`${base}/extractions/${encodeURIComponent(eid)}/labels`);
      if (!state.alive) return;
      out.replaceChildren(
        timeline(labels, byId),
        h("p", {}, h("a", { href: `#/recordings/${eid}` }, "Open this recording"), " to see its curves."),
        figureButton(`${base}/figures/segmentation-${index}.svg`,
          `The service's segmentation figure of recording #${Number(index) + 1}`, state));
    } catch (err) {
      if (!state.alive) return;
      out.replaceChildren(h("p", { class: "problem-summary", role: "alert", text: err.message }));
    }
  });
  return h("section", { class: "segmentation", "aria-labelledby": "segmentation-heading" },
    h("h2", { id: "segmentation-heading", text: "A training recording, segmented" }),
    h("p", { class: "hint", text:
      "Where each primitive's instances fall in one of the recordings the library was learnt from." }),
    h("label", { for: "segmentation-extraction", text: "Recording" }), " ", select, out);
}

/**
 * The primitive spans of one recording as coloured blocks on a time line. Placed in
 * percent of the element's width, with no viewBox: the blocks stretch with the page and
 * the time labels keep their size, where a scaled viewBox drew them 20 px high on a
 * wide screen.
 */
export function timeline(labels, byId) {
  const n = Math.max(1, labels.n_samples);
  const X = (s) => (100 * s) / n;
  const at = (v) => `${v.toFixed(3)}%`;
  const rowH = 28;
  const svg = h("svg:svg", { width: "100%", height: rowH * 2 + 20, class: "timeline", role: "img" });
  const counts = new Map();
  svg.append(h("svg:rect", { x: 0, y: 0, width: "100%", height: rowH, fill: "#eeeeee" }));
  for (const span of labels.primitive_spans) {
    const p = byId.get(span.primitive);
    const name = p ? p.name : `primitive ${span.primitive}`;
    counts.set(name, (counts.get(name) || 0) + 1);
    const x = X(span.start);
    svg.append(h("svg:rect", {
      class: "span", x: at(x), y: 0, width: at(Math.max(0.15, X(span.end) - x)), height: rowH,
      fill: movementColor(p ? p.kind : ""), "data-primitive-id": span.primitive,
    }, h("svg:title", { text: `${name}: ${seconds(span.start / FS)} to ${seconds(span.end / FS)}` })));
  }
  // Cluster labels per segment: the researchers' row, grey for segments without one.
  const segW = X(labels.l_seg);
  labels.segment_labels.forEach((label, i) => {
    svg.append(h("svg:rect", {
      class: "segment", x: at(i * segW), y: rowH + 4, width: at(Math.max(0.08, segW * 0.95)), height: 10,
      fill: label < 0 ? "#dddddd" : `hsl(${(label * 47) % 360} 55% 55%)`,
    }, h("svg:title", { text: label < 0 ? "no cluster" : `cluster ${label}` })));
  });
  const total = labels.n_samples / FS;
  for (let s = 0; s <= total; s += niceStep(total)) {
    const x = X(s * FS);
    svg.append(h("svg:text", { class: "tick", x: at(x), y: rowH * 2 + 14, "font-size": 12, fill: "currentColor",
      "text-anchor": s === 0 ? "start" : x > 96 ? "end" : "middle", text: `${s} s` }));
  }
  const summary = [...counts].map(([name, k]) => `${name} ×${k}`).join(", ") || "no primitive";
  svg.setAttribute("aria-label", `Primitive instances over ${seconds(total)} (${labels.source} labels): ${summary}. Below: the cluster of each segment.`);
  const kinds = [...new Set([...byId.values()].map((p) => p.kind))];
  return h("figure", { class: "timeline-figure" }, svg,
    h("figcaption", {},
      h("ul", { class: "kind-chips" }, kinds.map((k) => h("li", { class: "kind-chip" },
        h("span", { class: "kind-swatch", "aria-hidden": "true", style: { background: movementColor(k) } }), k))),
      h("p", { class: "timeline-caption", text:
        `${labels.source === "training" ? "Training" : "Predicted"} labels: ${summary}. The thin row is each ${labels.l_seg}-sample segment's cluster (grey: none).` })));
}

function niceStep(total) {
  const raw = total / 8;
  return [1, 2, 5, 10, 15, 20, 30, 60, 120, 300].find((s) => s >= raw) || Math.ceil(raw);
}

/** A button that fetches one of the API's SVG figures (with the token) into an <img>. */
export function figureButton(path, alt, state) {
  const holder = h("div", { class: "figure-holder" });
  const button = h("button", { type: "button", class: "secondary" }, "Show the service's figure");
  button.addEventListener("click", async () => {
    button.disabled = true;
    holder.replaceChildren(h("p", { class: "loading", text: "Drawing the figure…" }));
    try {
      const img = await figureImage(path, alt, state);
      if (state.alive) holder.replaceChildren(img);
    } catch (err) {
      if (state.alive) holder.replaceChildren(h("p", { class: "problem-summary", role: "alert", text: err.message }));
    } finally {
      button.disabled = false;
    }
  });
  return h("div", { class: "figure-button" }, button, holder);
}

/** An <img> of an API figure: fetched with the bearer token, which an <img src> cannot send. */
export async function figureImage(path, alt, state) {
  const response = await api(path, { raw: true });
  const url = URL.createObjectURL(await response.blob());
  if (state && state.urls) state.urls.push(url);
  return h("img", { src: url, alt, class: "api-figure" });
}

route("/libraries", libraryList);
route("/libraries/:id", libraryDetail);
