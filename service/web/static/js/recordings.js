// Recordings: the stored extractions with the API's filters, one recording's curves in
// the tooth frame with a library's primitives over them, and (teachers) an upload form.

import { api, ApiError, CHANNEL_LABELS, clearProblem, h, lineChart, movementColor, route, seconds, showProblem, when, me } from "./core.js";
import { CHANNEL_COLORS, channelUnit, chartLegend, chartSlot, dropLegend, fitCharts, isTeacher, pager, shortLabel, underHeading } from "./library.js";

const PAGE = 20;
// Enough points for a chart a few hundred pixels wide; a minute-long recording has 6,000.
const MAX_POINTS = 1500;

const CHANNEL_SETS = {
  rotation: { label: "Rotation (degrees)", channels: ["rx", "ry", "rz"] },
  position: { label: "Position (mm)", channels: ["px", "py", "pz"] },
  force: { label: "Force (N)", channels: ["fx", "fy", "fz"] },
  torque: { label: "Torque (N·m)", channels: ["tx", "ty", "tz"] },
};

// The list's filters: exactly the query parameters of GET /v1/extractions.
const FILTERS = ["tooth", "group", "jaw", "operator", "level", "successful"];

function shortId(id) {
  return String(id).slice(0, 8);
}

function hashFor(filters, offset, limit = PAGE) {
  const q = new URLSearchParams();
  for (const k of FILTERS) if (filters[k]) q.set(k, filters[k]);
  if (offset) q.set("offset", String(offset));
  if (limit !== PAGE) q.set("limit", String(limit));
  const text = q.toString();
  return `#/recordings${text ? `?${text}` : ""}`;
}

// ---------------------------------------------------------------- #/recordings

async function recordingsPage(_params, main, query) {
  const who = await me();
  const filters = Object.fromEntries(FILTERS.map((k) => [k, (query && query[k]) || ""]));
  const offset = Math.max(0, Number.parseInt((query && query.offset) || "0", 10) || 0);
  const limit = Math.min(100, Math.max(1, Number.parseInt((query && query.limit) || String(PAGE), 10) || PAGE));
  const state = { alive: true };
  const listHolder = h("div", { class: "recordings-list", "aria-live": "polite" });
  const filterForm = filtersForm(filters);
  filterForm.dataset.limit = String(limit);
  const root = h("section", { class: "recordings", "data-page": "recordings" },
    h("h1", { text: "Recordings" }),
    h("p", { class: "lead", text:
      "Every stored extraction: the expert recordings libraries learn from" +
      (isTeacher(who) ? ", and the students'." : ", and your own promoted sessions.") }),
    filterForm, listHolder);
  if (isTeacher(who)) {
    root.append(uploadForm(async () => {
      await fillList(listHolder, filterForm, filters, offset, limit, state);
    }));
  }
  main.append(root);
  await fillList(listHolder, filterForm, filters, offset, limit, state);
  return () => {
    state.alive = false;
  };
}

function select(name, id, label, options, value, help) {
  return h("div", { class: "field" }, h("label", { for: id, text: label }),
    h("select", { id, name, "aria-describedby": help ? `${id}-help` : null },
      options.map(([v, text]) => h("option", { value: v, selected: v === value, text }))),
    help ? h("p", { class: "hint", id: `${id}-help`, text: help }) : null);
}

function input(name, id, label, value, help, attrs = {}) {
  return h("div", { class: "field" }, h("label", { for: id, text: label }),
    h("input", { id, name, type: "text", value, autocomplete: "off", "aria-describedby": help ? `${id}-help` : null, ...attrs }),
    help ? h("p", { class: "hint", id: `${id}-help`, text: help }) : null);
}

const GROUPS = [["", "all"], ["incisor", "incisors"], ["canine", "canines"], ["premolar", "premolars"], ["molar", "molars"]];

function filtersForm(filters) {
  const form = h("form", { class: "filters", id: "recordings-filters", novalidate: true, role: "search", "aria-label": "Filter the recordings" },
    h("div", { class: "filter-row" },
      input("tooth", "filter-tooth", "Tooth (FDI)", filters.tooth, null, { inputmode: "numeric", size: 4 }),
      select("group", "filter-group", "Tooth group", GROUPS, filters.group),
      select("jaw", "filter-jaw", "Jaw", [["", "both"], ["upper", "upper"], ["lower", "lower"]], filters.jaw),
      input("operator", "filter-operator", "Operator", filters.operator),
      select("level", "filter-level", "Operator level", [["", "any"], ["expert", "experts"], ["student", "students"]], filters.level),
      select("successful", "filter-successful", "Outcome", [["", "any"], ["true", "successful"], ["false", "unsuccessful"]], filters.successful)),
    h("div", { class: "actions" },
      h("button", { type: "submit", class: "primary", text: "Apply filters" }),
      h("a", { class: "button", href: "#/recordings", text: "Clear" })));
  form.addEventListener("submit", (event) => {
    event.preventDefault();
    const next = Object.fromEntries(FILTERS.map((k) => [k, form.elements[k].value.trim()]));
    location.hash = hashFor(next, 0, form.dataset.limit ? Number(form.dataset.limit) : PAGE);
  });
  return form;
}

async function fillList(holder, filterForm, filters, offset, limit, state) {
  let page;
  try {
    page = await api("/v1/extractions", { query: { ...filters, limit, offset } });
  } catch (err) {
    // A filter the API refuses (tooth 99) is named beside its field, not as a dead page.
    if (err instanceof ApiError && err.status === 422) {
      if (!state.alive) return;
      showProblem(filterForm, err);
      holder.replaceChildren(h("p", { class: "empty", text: "Fix the filter to see recordings." }));
      return;
    }
    throw err;
  }
  if (!state.alive) return;
  clearProblem(filterForm);
  const active = FILTERS.filter((k) => filters[k]).map((k) => `${k} ${filters[k]}`);
  holder.replaceChildren(
    page.items.length
      ? h("div", { class: "table-wrap", tabindex: 0, role: "region", "aria-label": "Table, scrolls sideways" }, h("table", { class: "data", id: "recordings-table", "data-total": page.total },
        h("caption", { text: `Recordings${active.length ? ` with ${active.join(", ")}` : ""}, oldest first (${page.total} in all)` }),
        h("thead", {}, h("tr", {}, ["Recording", "Tooth", "Group", "Jaw", "Operator", "Level", "Outcome", "Specimen", "Duration", "Stored"]
          .map((t) => h("th", { scope: "col", text: t })))),
        h("tbody", {}, page.items.map((e) => h("tr", { "data-extraction-id": e.id },
          h("th", { scope: "row" }, h("a", { href: `#/recordings/${e.id}` }, h("code", { text: shortId(e.id) }))),
          h("td", { class: "num", "data-col": "tooth", text: e.tooth }),
          h("td", { "data-col": "group", text: e.group }),
          h("td", { "data-col": "jaw", text: e.jaw }),
          h("td", { "data-col": "operator", text: e.operator }),
          h("td", { "data-col": "level", text: e.operator_level }),
          h("td", { "data-col": "successful", text: e.successful ? "successful" : "unsuccessful" }),
          h("td", { text: e.specimen || "–" }),
          h("td", { class: "num", text: `${seconds(e.duration_s)} (${e.n_samples} samples)` }),
          h("td", { text: when(e.created_at) }))))))
      : h("p", { class: "empty", text: "No recording matches these filters." }),
    pager({ offset, limit, total: page.total, label: "Pages of recordings", hashFor: (o) => hashFor(filters, o, limit) }));
}

// -- upload ----------------------------------------------------------------------------

// Where a problem of the upload is shown: metadata beside its own input, anything about
// the file's contents (its header, a column, a cell, its type) beside the file.
function uploadTarget(field) {
  const f = String(field || "");
  if (["tooth", "operator", "operator_level", "successful", "specimen", "notes"].includes(f)) return f;
  if (f.startsWith("tooth_frame")) return "tooth_frame";
  return "file";
}

function contentType(file) {
  const name = file.name.toLowerCase();
  if (name.endsWith(".csv")) return "text/csv";
  if (name.endsWith(".npz")) return "application/x-npz";
  return file.type || "";
}

function uploadForm(onStored) {
  const status = h("div", { class: "upload-status", role: "status", "aria-live": "polite" });
  const form = h("form", { class: "upload", id: "upload-form", novalidate: true, "aria-labelledby": "upload-heading" },
    h("h2", { id: "upload-heading", text: "Upload a recording" }),
    h("p", { class: "hint", text:
      "A CSV file (a header row t,px,py,pz,qw,qx,qy,qz,fx,fy,fz,tx,ty,tz, then one row per sample; seconds, metres, " +
      "a unit quaternion, newtons, newton metres) or a numpy .npz of the five arrays t, position, quaternion, force, " +
      "torque. Every problem is named beside its field and nothing is stored until all are fixed." }),
    h("div", { class: "field" }, h("label", { for: "upload-file", text: "Recording file (.csv or .npz)" }),
      h("input", { id: "upload-file", name: "file", type: "file", accept: ".csv,.npz,text/csv,application/x-npz", required: true })),
    h("div", { class: "filter-row" },
      input("tooth", "upload-tooth", "Tooth (FDI code)", "", "e.g. 11 (upper right central incisor) or 36 (lower left first molar)", { inputmode: "numeric", required: true }),
      input("operator", "upload-operator", "Operator", "", "Who extracted it: an id, up to 200 characters", { required: true }),
      select("operator_level", "upload-level", "Operator level", [["expert", "expert"], ["student", "student"]], "expert",
        "A job learns from expert recordings by default"),
      select("successful", "upload-successful", "Outcome", [["true", "successful: the tooth came out"], ["false", "unsuccessful"]], "true")),
    input("specimen", "upload-specimen", "Specimen (optional)", "", "The jaw specimen, up to 200 characters"),
    h("div", { class: "field" }, h("label", { for: "upload-notes", text: "Notes (optional)" }),
      h("textarea", { id: "upload-notes", name: "notes", rows: 2 })),
    h("div", { class: "field" }, h("label", { for: "upload-frame", text: "Tooth frame (optional, JSON)" }),
      h("textarea", { id: "upload-frame", name: "tooth_frame", rows: 2, spellcheck: "false", "aria-describedby": "upload-frame-help",
        placeholder: "{\"position\": [x, y, z], \"quaternion\": [w, x, y, z]}" }),
      h("p", { class: "hint", id: "upload-frame-help", text:
        "The tooth's pose in the sensor frame (metres, a unit quaternion). With it the curves are in the tooth's axes; without it in the sensor's." })),
    h("div", { class: "actions" }, h("button", { type: "submit", class: "primary", text: "Upload" })),
    status);
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    clearProblem(form);
    status.replaceChildren();
    const file = form.elements.file.files[0];
    if (!file) {
      showProblem(form, new ApiError(422, { detail: "Choose a file to upload.", errors: [{ field: "file", detail: "no file chosen" }] }));
      underHeading(form);
      return;
    }
    const query = {};
    for (const k of ["tooth", "operator", "operator_level", "successful", "specimen", "notes", "tooth_frame"]) {
      query[k] = form.elements[k].value.trim();
    }
    const button = form.querySelector("button[type=submit]");
    button.disabled = true;
    try {
      const type = contentType(file);
      const stored = await api("/v1/extractions", {
        method: "POST", raw: true, body: file, query, headers: type ? { "Content-Type": type } : {},
      });
      form.reset();
      status.replaceChildren(h("p", { class: "notice" }, "Stored as ",
        h("a", { href: `#/recordings/${stored.id}` }, h("code", { text: shortId(stored.id) })),
        `: tooth ${stored.tooth} (${stored.group}), ${stored.n_samples} samples, ${seconds(stored.duration_s)}.`));
      await onStored(stored);
    } catch (err) {
      showUploadProblem(form, err);
    } finally {
      button.disabled = false;
    }
  });
  return form;
}

function showUploadProblem(form, err) {
  if (!(err instanceof ApiError)) {
    showProblem(form, err);
    underHeading(form);
    return;
  }
  const merged = new Map();
  for (const e of err.problem.errors || []) {
    const target = uploadTarget(e.field);
    // The file's messages keep their own field ("samples.position: ..."): it says which part.
    const text = target === "file" && e.field !== "file" ? `${e.field}: ${e.detail}` : e.detail;
    merged.set(target, merged.has(target) ? `${merged.get(target)}; ${text}` : text);
  }
  const detail = err.problem.errors && err.problem.errors.length
    ? `Nothing was stored: ${err.problem.errors.length} problem${err.problem.errors.length > 1 ? "s" : ""} to fix.`
    : err.problem.detail || err.message;
  showProblem(form, new ApiError(err.status, { ...err.problem, detail,
    errors: [...merged].map(([field, d]) => ({ field, detail: d })) }));
  underHeading(form);
  const first = form.querySelector("[aria-invalid=true]");
  if (first) first.focus();
}

// ---------------------------------------------------------------- #/recordings/:id

async function recordingPage({ id }, main, query) {
  const eid = encodeURIComponent(id);
  const [rec, libraries] = await Promise.all([api(`/v1/extractions/${eid}`), api("/v1/libraries", { query: { limit: 100 } })]);
  const state = { alive: true, set: (query && query.channels) in CHANNEL_SETS ? query.channels : "rotation", library: "" };
  const libs = libraries.items;
  state.library = query && query.library ? query.library : libs.length ? libs[libs.length - 1].id : "";
  const chartHolder = h("div", { class: "chart-wrap recording-chart", "aria-live": "polite" });
  const spansHolder = h("div", { class: "spans" });
  const setSelect = select("channels", "recording-channels", "Show", Object.entries(CHANNEL_SETS).map(([k, v]) => [k, v.label]), state.set);
  const libSelect = select("library", "recording-library", "Primitives from library",
    [["", "none"], ...libs.map((l) => [l.id, `Library ${shortId(l.id)} (${l.n_extractions} recordings, ${l.n_primitives} primitives)`])],
    state.library, "Its primitives' instances in this recording are shaded in their movement's colour.");
  const root = h("section", { class: "recording", "data-page": "recording", "data-extraction-id": rec.id },
    h("p", { class: "breadcrumb" }, h("a", { href: "#/recordings" }, "Recordings"), " / ", shortId(rec.id)),
    h("h1", { text: `Recording ${shortId(rec.id)}: tooth ${rec.tooth}` }),
    h("dl", { class: "facts" },
      fact("Tooth", `${rec.tooth} (${rec.group}, ${rec.jaw} jaw)`),
      fact("Operator", `${rec.operator} (${rec.operator_level})`),
      fact("Outcome", rec.successful ? "successful" : "unsuccessful"),
      fact("Specimen", rec.specimen || "–"),
      fact("Length", `${seconds(rec.duration_s)}, ${rec.n_samples} samples`),
      fact("Stored", when(rec.created_at)),
      fact("Frame", rec.tooth_frame ? "the tooth's (curves in its axes: z along the long axis)" : "the sensor's (no tooth frame was given)"),
      rec.notes ? fact("Notes", rec.notes) : null),
    h("div", { class: "filter-row" }, setSelect, libSelect),
    chartHolder, spansHolder);
  main.append(root);

  let libraryCache = new Map();
  let stopFitting = () => {};
  const draw = async () => {
    chartHolder.replaceChildren(h("p", { class: "loading", text: "Loading the curves…" }));
    spansHolder.replaceChildren();
    const set = CHANNEL_SETS[state.set];
    const features = api(`/v1/extractions/${eid}/features`, { query: { channels: set.channels.join(",") } });
    let labels = null;
    let lib = null;
    let labelError = null;
    if (state.library) {
      try {
        const base = `/v1/libraries/${encodeURIComponent(state.library)}`;
        if (!libraryCache.has(state.library)) libraryCache.set(state.library, api(base));
        [lib, labels] = await Promise.all([libraryCache.get(state.library), api(`${base}/extractions/${eid}/labels`)]);
      } catch (err) {
        labelError = err;
      }
    }
    const f = await features;
    if (!state.alive) return;
    const names = { ...CHANNEL_LABELS, ...((lib && lib.channel_labels) || {}) };
    stopFitting();
    chartHolder.replaceChildren(...curves(f, names, labels, lib));
    stopFitting = fitCharts(chartHolder);
    spansHolder.replaceChildren(labelError
      ? h("p", { class: "problem-summary", role: "alert", text: `No primitives shown: ${labelError.message}` })
      : labels ? spanSummary(labels, lib, f.fs) : h("p", { class: "hint", text: "Choose a library to see its primitives here." }));
    root.dataset.ready = "true";
  };
  const redraw = () => {
    delete root.dataset.ready;
    draw().catch((err) => {
      if (state.alive) chartHolder.replaceChildren(h("p", { class: "problem-summary", role: "alert", text: err.message }));
    });
  };
  setSelect.querySelector("select").addEventListener("change", (e) => { state.set = e.target.value; redraw(); });
  libSelect.querySelector("select").addEventListener("change", (e) => { state.library = e.target.value; redraw(); });
  await draw();
  return () => {
    state.alive = false;
    stopFitting();
    libraryCache = new Map();
  };
}

function fact(term, value) {
  return [h("dt", { text: term }), h("dd", { text: value })];
}

function curves(f, names, labels, lib) {
  const n = f.values.length;
  const step = Math.max(1, Math.ceil(n / MAX_POINTS));
  const { fs } = f;
  const t = [];
  for (let i = 0; i < n; i += step) t.push(i / fs);
  const series = f.channels.map((c, j) => {
    const { scale } = channelUnit(c);
    const values = [];
    for (let i = 0; i < n; i += step) values.push(f.values[i][j] * scale);
    return { label: `${c} ${shortLabel(names[c] || c)}`, values, color: CHANNEL_COLORS[c] };
  });
  const byId = new Map(lib ? lib.primitives.map((p) => [p.id, p]) : []);
  const bands = labels ? labels.primitive_spans.map((s) => {
    const p = byId.get(s.primitive);
    return { from: s.start / fs, to: s.end / fs, label: p ? p.name : `primitive ${s.primitive}`, color: movementColor(p ? p.kind : "") };
  }) : [];
  const unit = channelUnit(f.channels[0]).unit;
  const label = `The recording over ${seconds(n / fs)} in ${unit}: ${f.channels.map((c) => `${names[c] || c} [${c}]`).join(", ")}` +
    (bands.length ? `, with ${bands.length} primitive instances shaded` : "");
  const slot = chartSlot((width) => {
    const svg = dropLegend(lineChart({ t, series, bands, height: 260, width, xLabel: "time (s)", yLabel: unit }));
    svg.setAttribute("aria-label", label);
    return svg;
  }, { fallback: 900 });
  return [slot, chartLegend(series)];
}

// `fs`: the features' rate, which the labels' sample indices count in.
function spanSummary(labels, lib, fs) {
  const byId = new Map(lib.primitives.map((p) => [p.id, p]));
  const counts = new Map();
  for (const s of labels.primitive_spans) {
    const p = byId.get(s.primitive);
    const key = p ? p.name : `primitive ${s.primitive}`;
    const entry = counts.get(key) || { n: 0, samples: 0, kind: p ? p.kind : "" };
    entry.n += 1;
    entry.samples += s.end - s.start;
    counts.set(key, entry);
  }
  const covered = [...counts.values()].reduce((a, e) => a + e.samples, 0);
  return h("div", {},
    h("p", {}, labels.source === "training"
      ? "This recording is one the library was learnt from: these are its training labels."
      : "This recording is new to the library: its primitives were found with the library's clusters.",
    ` ${labels.primitive_spans.length} instances cover ${Math.round((100 * covered) / Math.max(1, labels.n_samples))}% of it.`),
    counts.size ? h("ul", { class: "kind-chips" }, [...counts].map(([name, e]) => h("li", { class: "kind-chip" },
      h("span", { class: "kind-swatch", "aria-hidden": "true", style: { background: movementColor(e.kind) } }),
      `${name} ×${e.n} (${seconds(e.samples / fs)})`))) : null);
}

route("/recordings", recordingsPage);
route("/recordings/:id", recordingPage);
