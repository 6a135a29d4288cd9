// Jobs (teachers only): the list with live progress, a form to run MDSSB or a parameter
// sweep with every parameter explained, one job's page, and a sweep's scores.

import { api, ApiError, CHANNEL_LABELS, clearProblem, h, me, pct, route, showProblem, when } from "./core.js";
import { figureImage, isTeacher, pager, underHeading } from "./library.js";

const PAGE = 20;
const POLL_MS = 1000;
const FINAL = new Set(["succeeded", "failed", "cancelled"]);
const REPRESENTATIONS = ["shape", "spectrum", "shape+level", "spectrum+level"];
const CHANNELS = Object.keys(CHANNEL_LABELS);
/**
 * The parameters of a job (service/jobs/params.py), with their defaults and what each
 * does in words a teacher can act on. `main` ones are shown; the rest sit in a
 * collapsed "more" group.
 */
const PARAMS = [
  { name: "l_seg", label: "Segment length (l_seg, samples)", value: "100", kind: "int", main: true,
    help: "Recordings are cut into windows of this many samples (100 = 1 s at 100 Hz) and similar windows are clustered. Longer windows find slower, longer movements. 2 to 10,000." },
  { name: "m_sim", label: "Similarity threshold (m_sim)", value: "auto", kind: "auto-number", main: true,
    help: "How alike two windows must be (mean squared difference) to share a cluster: smaller makes more, tighter clusters. \"auto\" (the default) sets it to the median energy of the windows, chosen from the data." },
  { name: "q", label: "Unexplained share to stop at (q)", value: "0.5", kind: "number", main: true,
    help: "Primitives are mined until less than this share of the cluster sequence is left unexplained: lower finds more primitives. 0 to 1." },
  { name: "representation", label: "What the clustering compares", value: "shape", kind: "choice", choices: REPRESENTATIONS, main: true,
    help: "\"shape\": the window's course (the study's method); \"spectrum\": how much each axis moves at each frequency, blind to where in the window a movement starts; \"+level\": with the window's mean posture added. Mean curves stay in time whatever is chosen." },
  { name: "channels", label: "Channels", value: ["rx", "ry", "rz"], kind: "channels", main: true,
    help: "What of the motion is analysed, in the tooth's frame: the study used the three rotations." },
  { name: "n_bootstrap", label: "Stability refits (n_bootstrap)", value: "10", kind: "int",
    help: "How many resampled refits score the stability of an automatic m_sim (0: none, faster). 0 to 200." },
  { name: "min_cluster_size", label: "Smallest cluster (min_cluster_size)", value: "3", kind: "int",
    help: "Clusters with fewer windows are treated as noise. At least 1." },
  { name: "n_iter", label: "Mining passes (n_iter)", value: "1", kind: "int",
    help: "Further passes join primitives that always follow each other into longer ones; many passes end with one primitive per recording. 1 to 10." },
  { name: "cutoff", label: "Low-pass cutoff (Hz)", value: "1.0", kind: "number",
    help: "Motion faster than this is filtered out before segmenting (above 0, below 50)." },
  { name: "order", label: "Low-pass filter order", value: "4", kind: "int", help: "Butterworth order, 1 to 10." },
  { name: "savgol_window", label: "Smoothing window (samples)", value: "31", kind: "int",
    help: "Savitzky-Golay smoothing after the low-pass, 11 to 1001 samples." },
  { name: "savgol_order", label: "Smoothing order", value: "3", kind: "int", help: "Polynomial order of the smoothing, 0 to 10." },
  { name: "n_shards", label: "Clustering shards (n_shards)", value: "auto", kind: "auto-number",
    help: "\"auto\": one pass below 2,000 recordings, one shard per 1,000 above; or a number of shards to cluster in parallel." },
];

const NUMBER = /^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$/;

/** A text field's value for the API: a number when it reads as one, else sent as typed
 * so the API names what is wrong with it. */
function typed(text, kind) {
  const v = String(text).trim();
  if (v === "") return undefined;
  if (kind === "auto-number" && v.toLowerCase() === "auto") return "auto";
  return NUMBER.test(v) ? Number(v) : v;
}

function list(text, kind) {
  return String(text).split(",").map((s) => s.trim()).filter(Boolean).map((s) => typed(s, kind));
}

function notForStudents(main, what) {
  main.append(h("section", { class: "not-for-role", "data-page": "jobs" },
    h("h1", { text: what }),
    h("p", { class: "notice", role: "status", text:
      "Jobs are for teachers: they build the libraries everyone learns from. A student's token cannot see or start them." }),
    h("p", {}, h("a", { href: "#/libraries" }, "See the libraries"), " instead.")));
}

// ---------------------------------------------------------------- #/jobs

async function jobsPage(_params, main, query) {
  const who = await me();
  // Decided before any request: a student never asks the API for jobs at all.
  if (!isTeacher(who)) {
    notForStudents(main, "Jobs");
    return undefined;
  }
  const status = query && query.status ? query.status : undefined;
  const timers = { alive: true, interval: null };
  const root = h("section", { class: "jobs", "data-page": "jobs" },
    h("h1", { text: "Jobs" }),
    h("p", { class: "lead", text:
      "A job runs MDSSB over a set of recordings and stores a library; a sweep runs it at every point of a grid of parameters and scores each, to help choose them." }));
  const listHolder = h("div", { class: "jobs-list" });
  root.append(jobForm(async (job) => {
    // The new job is the last one: show the newest page, where it is.
    await fillList(listHolder, { status: undefined, offset: undefined, timers });
    const row = listHolder.querySelector(`tr[data-job-id="${job.id}"]`);
    if (row) row.classList.add("new");
  }), h("h2", { id: "jobs-list-heading", text: "All jobs" }), statusFilter(status), listHolder);
  main.append(root);
  await fillList(listHolder, { status, offset: query && query.offset, timers });
  timers.interval = setInterval(() => poll(listHolder, timers), POLL_MS);
  return () => {
    timers.alive = false;
    clearInterval(timers.interval);
  };
}

function statusFilter(status) {
  const select = h("select", { id: "jobs-status", name: "status" },
    ["", "queued", "running", "succeeded", "failed", "cancelled"].map((s) =>
      h("option", { value: s, selected: s === (status || ""), text: s || "any" })));
  select.addEventListener("change", () => {
    location.hash = select.value ? `#/jobs?status=${select.value}` : "#/jobs";
  });
  return h("div", { class: "inline-filter" }, h("label", { for: "jobs-status", text: "Status" }), select);
}

async function fillList(holder, { status, offset, timers }) {
  let from = Number.parseInt(offset ?? "", 10);
  let page;
  if (!Number.isFinite(from)) {
    // The API lists oldest first; the newest are what a teacher wants to see first.
    const { total } = await api("/v1/jobs", { query: { limit: 1, status } });
    from = Math.max(0, total - PAGE);
  }
  page = await api("/v1/jobs", { query: { limit: PAGE, offset: from, status } });
  if (!timers.alive) return;
  const items = [...page.items].reverse();
  holder.replaceChildren(
    items.length
      ? h("div", { class: "table-wrap", tabindex: 0, role: "region", "aria-label": "Table, scrolls sideways" }, h("table", { class: "data jobs-table", id: "jobs-table", "aria-describedby": "jobs-list-heading" },
        h("caption", { text: `Jobs, newest first (${page.total}${status ? ` ${status}` : ""} in all)` }),
        h("thead", {}, h("tr", {}, ["Job", "Kind", "Status", "Progress", "Submitted", "Result", ""]
          .map((t) => h("th", { scope: "col" }, t || h("span", { class: "visually-hidden", text: "Actions" }))))),
        h("tbody", {}, items.map((job) => jobRow(job)))))
      : h("p", { class: "empty", text: "No jobs yet." }),
    pager({ offset: from, limit: PAGE, total: page.total, label: "Pages of jobs",
      hashFor: (o) => `#/jobs?offset=${o}${status ? `&status=${status}` : ""}` }));
}

function statusBadge(job) {
  const cls = { succeeded: "status-ok", failed: "status-bad", cancelled: "status-bad" }[job.status];
  return h("span", { class: ["badge", "job-status", cls], "data-status": job.status, text: job.status });
}

function progressCell(job) {
  return h("span", { class: "job-progress" },
    h("progress", { max: 1, value: job.progress, "aria-label": `progress of job ${job.id.slice(0, 8)}` }),
    ` ${pct(job.progress)}`);
}

function resultLink(job) {
  if (job.library_id) return h("a", { href: `#/libraries/${job.library_id}` }, "library");
  if (job.sweep_id) return h("a", { href: `#/sweeps/${job.sweep_id}` }, "sweep scores");
  if (job.error) return h("span", { class: "status-bad", text: job.error.length > 80 ? `${job.error.slice(0, 77)}…` : job.error });
  return "–";
}

function cancelButton(job, onDone) {
  if (FINAL.has(job.status)) return null;
  const button = h("button", { type: "button", class: "danger cancel", "data-job-id": job.id,
    "aria-label": `Cancel job ${job.id.slice(0, 8)}` }, "Cancel");
  button.addEventListener("click", async () => {
    button.disabled = true;
    try {
      onDone(await api(`/v1/jobs/${encodeURIComponent(job.id)}/cancel`, { method: "POST" }));
    } catch (err) {
      // 409: it finished meanwhile; the next poll shows how.
      button.after(h("span", { class: "field-error", role: "alert", text: err.message }));
    }
  });
  return button;
}

function jobRow(job) {
  const row = h("tr", { "data-job-id": job.id, "data-status": job.status });
  const fill = (j) => {
    row.dataset.status = j.status;
    row.replaceChildren(
      h("th", { scope: "row" }, h("a", { href: `#/jobs/${j.id}` }, h("code", { text: j.id.slice(0, 8) }))),
      h("td", { text: j.kind }),
      h("td", {}, statusBadge(j)),
      h("td", {}, progressCell(j)),
      h("td", { text: when(j.created_at) }),
      h("td", {}, resultLink(j)),
      h("td", {}, cancelButton(j, fill)));
  };
  fill(job);
  row.refresh = fill;
  return row;
}

async function poll(holder, timers) {
  if (timers.busy) return;
  const rows = [...holder.querySelectorAll("tr[data-job-id]")]
    .filter((r) => !FINAL.has(r.dataset.status));
  if (!rows.length) return;
  timers.busy = true;
  try {
    await Promise.all(rows.map(async (row) => {
      const job = await api(`/v1/jobs/${encodeURIComponent(row.dataset.jobId)}`);
      if (timers.alive && row.isConnected) row.refresh(job);
    }));
  } catch {
    // A failed poll is tried again at the next tick.
  } finally {
    timers.busy = false;
  }
}

// -- the form --------------------------------------------------------------------------

function field(def, prefix = "params") {
  const name = `${prefix}.${def.name}`;
  const id = `job-${prefix}-${def.name}`;
  const helpId = `${id}-help`;
  const help = h("p", { class: "hint", id: helpId, text: def.help });
  if (def.kind === "choice") {
    return h("div", { class: "field" }, h("label", { for: id, text: def.label }),
      h("select", { id, name, "aria-describedby": helpId },
        def.choices.map((c) => h("option", { value: c, selected: c === def.value, text: c }))), help);
  }
  if (def.kind === "channels") {
    return h("fieldset", { class: "field channels", "data-field": name, "aria-describedby": helpId },
      h("legend", { text: def.label }),
      h("div", { class: "checks" }, CHANNELS.map((c) => h("label", { class: "check" },
        h("input", { type: "checkbox", name: "channel", value: c, checked: def.value.includes(c) }),
        ` ${c}: ${CHANNEL_LABELS[c]}`))), help);
  }
  return h("div", { class: "field" }, h("label", { for: id, text: def.label }),
    h("input", { id, name, type: "text", value: def.value, "aria-describedby": helpId,
      inputmode: def.kind === "auto-number" ? "text" : "decimal", autocomplete: "off", spellcheck: "false" }), help);
}

function selectField(name, label, options, help, selected = "") {
  const id = `job-${name.replace(/\./g, "-")}`;
  return h("div", { class: "field" }, h("label", { for: id, text: label }),
    h("select", { id, name, "aria-describedby": `${id}-help` },
      options.map(([value, text]) => h("option", { value, selected: value === selected, text }))),
    h("p", { class: "hint", id: `${id}-help`, text: help }));
}

function textField(name, label, help, value = "") {
  const id = `job-${name.replace(/\./g, "-")}`;
  return h("div", { class: "field" }, h("label", { for: id, text: label }),
    h("input", { id, name, type: "text", value, "aria-describedby": `${id}-help`, autocomplete: "off" }),
    h("p", { class: "hint", id: `${id}-help`, text: help }));
}

function jobForm(onSubmitted) {
  const status = h("div", { class: "submit-status", role: "status", "aria-live": "polite" });
  const kindLibrary = h("input", { type: "radio", name: "kind", value: "library", id: "job-kind-library", checked: true });
  const kindSweep = h("input", { type: "radio", name: "kind", value: "sweep", id: "job-kind-sweep" });
  const grid = h("fieldset", { class: "grid-axes", id: "job-grid", hidden: true },
    h("legend", { text: "The grid a sweep tries" }),
    h("p", { class: "hint", text: "Comma-separated values; the sweep fits every combination (at most 200, 20 per axis). An axis left empty tries the value set above." }),
    textField("grid.l_seg", "Segment lengths (l_seg)", "e.g. 50, 100, 200", "50, 100"),
    textField("grid.m_sim", "Similarity thresholds (m_sim)", "numbers or \"auto\", e.g. auto, 0.001", "auto"),
    textField("grid.q", "Stop shares (q)", "between 0 and 1, e.g. 0.3, 0.5", ""),
    h("fieldset", { class: "field", "data-field": "grid.representation" },
      h("legend", { text: "Representations" }),
      h("div", { class: "checks" }, REPRESENTATIONS.map((r) => h("label", { class: "check" },
        h("input", { type: "checkbox", name: "grid-representation", value: r }), ` ${r}`))),
      h("p", { class: "hint", text: "None ticked: the one chosen above. Compare representations with m_sim \"auto\"." })));
  const sync = () => { grid.hidden = !kindSweep.checked; };
  kindLibrary.addEventListener("change", sync);
  kindSweep.addEventListener("change", sync);

  const mainParams = PARAMS.filter((p) => p.main);
  const moreParams = PARAMS.filter((p) => !p.main);
  const form = h("form", { class: "job-form", id: "job-form", novalidate: true, "aria-labelledby": "job-form-heading" },
    h("h2", { id: "job-form-heading", text: "Run a job" }),
    h("fieldset", { class: "kind", "data-field": "kind" }, h("legend", { text: "What to run" }),
      h("label", { class: "check", for: "job-kind-library" }, kindLibrary, " A library: one fit of MDSSB"),
      h("label", { class: "check", for: "job-kind-sweep" }, kindSweep, " A sweep: a grid of parameters, each point scored")),
    h("fieldset", { class: "params" }, h("legend", { text: "Parameters" }),
      mainParams.map((p) => field(p)),
      h("details", { class: "more-params" }, h("summary", { text: "Preprocessing and more" }),
        moreParams.map((p) => field(p)))),
    grid,
    h("fieldset", { class: "filter" }, h("legend", { text: "Which recordings to learn from" }),
      selectField("filter.operator_level", "Operator level",
        [["expert", "experts"], ["student", "students"], ["", "any"]],
        "The study learnt from experts' recordings only.", "expert"),
      selectField("filter.successful", "Outcome",
        [["true", "successful extractions"], ["false", "unsuccessful ones"], ["", "any"]],
        "Whether the tooth came out.", "true"),
      selectField("filter.group", "Tooth group",
        [["", "all groups"], ["incisor", "incisors"], ["canine", "canines"], ["premolar", "premolars"], ["molar", "molars"]],
        "A library of one group cannot compare groups: its prevalence table has one row."),
      selectField("filter.jaw", "Jaw", [["", "both"], ["upper", "upper"], ["lower", "lower"]], "Upper or lower jaw."),
      textField("filter.tooth", "Tooth (FDI code)", "One tooth only, e.g. 36; empty: any."),
      textField("filter.operator", "Operator", "One operator's recordings only; empty: anyone's.")),
    h("div", { class: "actions" }, h("button", { type: "submit", class: "primary", text: "Submit" })),
    status);

  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    clearProblem(form);
    status.replaceChildren();
    const button = form.querySelector("button[type=submit]");
    button.disabled = true;
    try {
      const job = await api("/v1/jobs", { method: "POST", body: jobBody(form, kindSweep.checked) });
      status.replaceChildren(h("p", { class: "notice" }, `Submitted ${job.kind} job `,
        h("a", { href: `#/jobs/${job.id}` }, h("code", { text: job.id.slice(0, 8) })), `: ${job.status}.`));
      await onSubmitted(job);
    } catch (err) {
      showFormProblem(form, err);
    } finally {
      button.disabled = false;
    }
  });
  return form;
}

function jobBody(form, sweep) {
  const params = {};
  for (const def of PARAMS) {
    if (def.kind === "channels") {
      params.channels = [...form.querySelectorAll("input[name=channel]:checked")].map((i) => i.value);
      continue;
    }
    const input = form.elements[`params.${def.name}`];
    const v = def.kind === "choice" ? input.value : typed(input.value, def.kind);
    if (v !== undefined) params[def.name] = v;
  }
  const filter = {};
  const level = form.elements["filter.operator_level"].value;
  filter.operator_level = level || null;
  const ok = form.elements["filter.successful"].value;
  filter.successful = ok === "" ? null : ok === "true";
  for (const key of ["group", "jaw", "operator"]) {
    const v = form.elements[`filter.${key}`].value.trim();
    if (v) filter[key] = v;
  }
  const tooth = typed(form.elements["filter.tooth"].value, "int");
  if (tooth !== undefined) filter.tooth = tooth;
  const body = { kind: sweep ? "sweep" : "library", params, filter };
  if (sweep) {
    const grid = {};
    for (const [axis, kind] of [["l_seg", "int"], ["m_sim", "auto-number"], ["q", "number"]]) {
      const values = list(form.elements[`grid.${axis}`].value, kind);
      if (values.length) grid[axis] = values;
    }
    const reps = [...form.querySelectorAll("input[name=grid-representation]:checked")].map((i) => i.value);
    if (reps.length) grid.representation = reps;
    body.grid = grid;
  }
  return body;
}

/**
 * showProblem with the API's fields mapped onto this form: a list item's error
 * ("grid.l_seg[0]") goes beside its list, and every message of one field is kept (the
 * API may name one field more than once). An error inside the collapsed group opens it.
 */
function showFormProblem(form, err) {
  if (!(err instanceof ApiError)) {
    showProblem(form, err);
    underHeading(form);
    return;
  }
  const merged = {};
  for (const e of err.problem.errors || []) {
    const field = String(e.field || "").replace(/\[\d+\]$/, "");
    merged[field] = merged[field] ? `${merged[field]}; ${e.detail}` : e.detail;
  }
  // A message naming no field has nowhere else to go than the summary.
  const loose = merged[""];
  delete merged[""];
  const fields = Object.keys(merged);
  const placed = fields.filter((f) => form.querySelector(`[name="${CSS.escape(f)}"], [data-field="${CSS.escape(f)}"]`));
  // The API's detail repeats every field's message: beside its field each is read once,
  // and the summary only says where to look (listing those with no field on this form).
  let detail = err.problem.detail || err.message;
  if (fields.length) {
    detail = [loose, placed.length === fields.length ? "Please correct the fields marked below."
      : placed.length ? "Please correct these, and the fields marked below:" : "Please correct these:"]
      .filter(Boolean).join(" ");
  }
  const mapped = new ApiError(err.status, { ...err.problem, detail,
    errors: fields.map((field) => ({ field, detail: merged[field] })) });
  showProblem(form, mapped);
  underHeading(form);
  form.querySelectorAll("[aria-invalid=true]").forEach((input) => {
    const details = input.closest("details");
    if (details) details.open = true;
  });
  const first = form.querySelector("[aria-invalid=true]");
  if (first && typeof first.focus === "function") first.focus();
}

// ---------------------------------------------------------------- #/jobs/:id

async function jobPage({ id }, main) {
  const who = await me();
  if (!isTeacher(who)) {
    notForStudents(main, "Job");
    return undefined;
  }
  const timers = { alive: true, interval: null };
  let job = await api(`/v1/jobs/${encodeURIComponent(id)}`);
  const body = h("div", { class: "job-detail" });
  const root = h("section", { class: "job", "data-page": "job", "data-job-id": job.id },
    h("p", { class: "breadcrumb" }, h("a", { href: "#/jobs" }, "Jobs"), " / ", job.id.slice(0, 8)),
    h("h1", { text: `${job.kind === "sweep" ? "Sweep" : "Library"} job ${job.id.slice(0, 8)}` }), body);
  const draw = (j) => {
    job = j;
    root.dataset.status = j.status;
    // Through h(), which skips the parts a job has not got: replaceChildren would write
    // a null as the text "null" and an array as "[object ...]".
    body.replaceChildren(h("div", {},
      h("dl", { class: "facts" },
        h("dt", { text: "Status" }), h("dd", {}, statusBadge(j), " ", cancelButton(j, draw)),
        h("dt", { text: "Progress" }), h("dd", {}, progressCell(j)),
        h("dt", { text: "Result" }), h("dd", {}, resultLink(j)),
        h("dt", { text: "Submitted" }), h("dd", { text: when(j.created_at) }),
        h("dt", { text: "Started" }), h("dd", { text: when(j.started_at) }),
        h("dt", { text: "Finished" }), h("dd", { text: when(j.finished_at) }),
        h("dt", { text: "Attempts" }), h("dd", { text: j.attempts }),
        h("dt", { text: "Ran on" }), h("dd", { text: [j.executor, j.node].filter(Boolean).join(", ") || "–" })),
      j.error ? h("p", { class: "problem-summary", role: "alert", text: j.error }) : null,
      h("h2", { text: "Parameters" }), keyValues(j.params),
      h("h2", { text: "Recordings used" }), keyValues(j.filter),
      j.grid ? [h("h2", { text: "Grid" }), keyValues(j.grid)] : null));
  };
  draw(job);
  main.append(root);
  timers.interval = setInterval(async () => {
    if (FINAL.has(job.status) || timers.busy) return;
    timers.busy = true;
    try {
      const next = await api(`/v1/jobs/${encodeURIComponent(id)}`);
      if (timers.alive) draw(next);
    } catch {
      // tried again at the next tick
    } finally {
      timers.busy = false;
    }
  }, POLL_MS);
  return () => {
    timers.alive = false;
    clearInterval(timers.interval);
  };
}

function keyValues(obj) {
  const entries = Object.entries(obj || {});
  if (!entries.length) return h("p", { text: "(defaults)" });
  return h("dl", { class: "facts" }, entries.map(([k, v]) => [h("dt", {}, h("code", { text: k })),
    h("dd", { text: Array.isArray(v) ? v.join(", ") : v === null ? "any" : String(v) })]));
}

// ---------------------------------------------------------------- #/sweeps/:id

async function sweepPage({ id }, main) {
  const sweep = await api(`/v1/sweeps/${encodeURIComponent(id)}`);
  const state = { alive: true, urls: [] };
  const num = (v, digits = 3) => (v === null || v === undefined ? "–" : Number(v).toPrecision(digits));
  const figure = h("figure", { class: "sweep-figure" }, h("p", { class: "loading", text: "Drawing the scores…" }));
  const root = h("section", { class: "sweep", "data-page": "sweep", "data-sweep-id": sweep.id },
    h("p", { class: "breadcrumb" }, "Sweep ", sweep.id.slice(0, 8)),
    h("h1", { text: `Sweep ${sweep.id.slice(0, 8)}` }),
    h("p", { class: "lead", text:
      `${sweep.rows.length} parameter combinations fitted on ${sweep.n_extractions} recordings (${when(sweep.created_at)}). ` +
      "Explained: the share of samples some primitive covers (higher is more of the motion described). " +
      "Compactness: how tight the clusters are, as a fraction of m_sim (lower is tighter). " +
      "Stability: how alike the labels stay when the recordings are resampled (1 is identical)." }),
    h("div", { class: "table-wrap", tabindex: 0, role: "region", "aria-label": "Table, scrolls sideways" }, h("table", { class: "data", id: "sweep-table" },
      h("caption", { text: "Every grid point and its scores" }),
      h("thead", {}, h("tr", {}, ["l_seg", "m_sim", "q", "representation", "m_sim used", "clusters",
        "primitives", "kinds", "explained", "compactness", "stability"].map((t) => h("th", { scope: "col", text: t })))),
      h("tbody", {}, sweep.rows.map((r) => h("tr", {},
        h("th", { scope: "row", class: "num", text: r.l_seg }),
        h("td", { class: "num", text: r.m_sim === "auto" ? "auto" : num(r.m_sim) }),
        h("td", { class: "num", text: r.q }),
        h("td", { text: r.representation }),
        h("td", { class: "num", text: num(r.m_sim_used) }),
        h("td", { class: "num", text: r.n_clusters }),
        h("td", { class: "num", text: r.n_primitives }),
        h("td", { text: summarizeKinds(r.kinds) }),
        h("td", { class: "num", text: pct(r.explained) }),
        h("td", { class: "num", text: num(r.compactness) }),
        h("td", { class: "num", text: num(r.stability) })))))),
    h("h2", { text: "Scores as heatmaps" }), figure);
  main.append(root);
  // Drawn by the service in a second or so: the table is readable meanwhile.
  figureImage(`/v1/sweeps/${encodeURIComponent(id)}/figures/scores.svg`,
    "Heatmaps of each score over segment length and m_sim, a row per q (and representation)", state)
    .then((img) => {
      if (state.alive) figure.replaceChildren(img, h("figcaption", { text: "Each panel: one score over l_seg (rows) and m_sim (columns)." }));
    })
    .catch((err) => {
      if (state.alive) figure.replaceChildren(h("p", { class: "problem-summary", role: "alert", text: `The figure could not be drawn: ${err.message}` }));
    })
    .finally(() => {
      if (state.alive) root.dataset.ready = "true";
    });
  return () => {
    state.alive = false;
    state.urls.forEach((u) => URL.revokeObjectURL(u));
  };
}

function summarizeKinds(kinds) {
  const counts = new Map();
  for (const k of kinds || []) counts.set(k, (counts.get(k) || 0) + 1);
  return [...counts].map(([k, n]) => `${n} ${k}`).join(", ") || "none";
}

route("/jobs", jobsPage);
route("/jobs/:id", jobPage);
route("/sweeps/:id", sweepPage);
