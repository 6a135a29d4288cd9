// The page's platform: the API client, the session's token, a DOM builder, the hash
// router, problem display, charts, live event streams and formatting. Every page module
// imports from here and from nowhere else.

const TOKEN_KEY = "mdssb.token";

/**
 * What each channel means anatomically, in the tooth frame (z the long axis, x
 * mesio-distal, y bucco-lingual): mdssb.CHANNEL_LABELS, which a test keeps this equal to.
 * Code keeps the channel names; what a person reads says this.
 */
export const CHANNEL_LABELS = {
  rx: "rocking bucco-lingually (about the mesio-distal axis)",
  ry: "rocking mesio-distally (about the bucco-lingual axis)",
  rz: "twisting (about the long axis)",
  px: "moving mesio-distally",
  py: "moving bucco-lingually",
  pz: "moving along the long axis",
  fx: "force, mesio-distal",
  fy: "force, bucco-lingual",
  fz: "force along the long axis",
  tx: "torque about the mesio-distal axis",
  ty: "torque about the bucco-lingual axis",
  tz: "torque about the long axis",
};
const SVG_NS = "http://www.w3.org/2000/svg";

// ---------------------------------------------------------------- the API

/** A non-2xx answer of the API, with its problem+json body. */
export class ApiError extends Error {
  constructor(status, problem) {
    const body = problem && typeof problem === "object" ? problem : {};
    super(body.detail || body.title || `the service answered ${status}`);
    this.name = "ApiError";
    this.status = status;
    this.problem = body;
    // Keyed by the API's field names ("params.m_sim"), so a form can place each message
    // beside its input (showProblem).
    this.fields = {};
    for (const e of Array.isArray(body.errors) ? body.errors : []) {
      if (e && e.field) this.fields[e.field] = e.detail || "invalid";
    }
  }
}

function withQuery(path, query) {
  if (!query) return path;
  const params = new URLSearchParams();
  for (const [k, v] of Object.entries(query)) {
    if (v === undefined || v === null || v === "") continue;
    if (Array.isArray(v)) v.forEach((item) => params.append(k, String(item)));
    else params.append(k, String(v));
  }
  const text = params.toString();
  if (!text) return path;
  return path + (path.includes("?") ? "&" : "?") + text;
}

async function problemOf(response) {
  const type = response.headers.get("content-type") || "";
  try {
    if (type.includes("json")) return await response.json();
    const text = await response.text();
    return { title: response.statusText, status: response.status, detail: text.trim() || undefined };
  } catch {
    return { title: response.statusText, status: response.status };
  }
}

/**
 * Call the API.
 *
 * A plain object `body` goes as JSON; with `raw` a File/Blob goes as is, with its own
 * Content-Type; `form` sends a FormData. Returns the parsed JSON, null on 204, or the
 * Response itself for a raw GET (for figures, CSV and other bytes). Throws ApiError on
 * any non-2xx answer; a 401 also fires "mdssb:unauthorized" on window, so the app can
 * ask for a token again.
 */
export async function api(path, { method = "GET", body, query, headers, raw = false, form } = {}) {
  const sent = new Headers(headers || {});
  const t = token();
  if (t && !sent.has("Authorization")) sent.set("Authorization", `Bearer ${t}`);
  let payload;
  if (form !== undefined) {
    payload = form;
  } else if (body !== undefined && body !== null) {
    if (raw) {
      payload = body;
      if (!sent.has("Content-Type") && body.type) sent.set("Content-Type", body.type);
    } else {
      payload = JSON.stringify(body);
      sent.set("Content-Type", "application/json");
    }
  }
  if (!sent.has("Accept") && !raw) sent.set("Accept", "application/json, application/problem+json");
  const response = await fetch(withQuery(path, query), { method, headers: sent, body: payload });
  if (!response.ok) {
    const error = new ApiError(response.status, await problemOf(response));
    if (response.status === 401) window.dispatchEvent(new CustomEvent("mdssb:unauthorized", { detail: error }));
    throw error;
  }
  if (raw && (method === "GET" || method === "HEAD")) return response;
  if (response.status === 204) return null;
  const type = response.headers.get("content-type") || "";
  if (type.includes("json")) return response.json();
  const text = await response.text();
  return text === "" ? null : text;
}

// ---------------------------------------------------------------- the token

// sessionStorage, not localStorage: closing the tab forgets the token.
export function token() {
  try {
    return sessionStorage.getItem(TOKEN_KEY) || "";
  } catch {
    return "";
  }
}

export function setToken(t) {
  sessionStorage.setItem(TOKEN_KEY, t);
  meCache = null;
}

export function signOut() {
  sessionStorage.removeItem(TOKEN_KEY);
  meCache = null;
}

let meCache = null;

/** Who the token is: `{role, name, session_id, auth}`, asked once per token. */
export async function me() {
  if (!meCache) {
    meCache = api("/v1/me").catch((e) => {
      meCache = null; // a refusal is not remembered: the next token gets asked anew
      throw e;
    });
  }
  return meCache;
}

// ---------------------------------------------------------------- DOM

// Set as properties: as attributes they would only be the initial state.
const PROPERTIES = new Set(["value", "checked", "selected", "indeterminate"]);

/**
 * Build an element: `h("button", {class: "primary", on: {click}}, "Save")`.
 *
 * `text` sets the text content; `html` is refused (no markup from strings, so no API
 * value can inject any); `true` sets an empty attribute, `false`/null/undefined none.
 * Children: nodes, strings, numbers, arrays; null/false/undefined skipped. A tag
 * starting with "svg:" is made in the SVG namespace.
 */
export function h(tag, attrs = {}, ...children) {
  const svg = tag.startsWith("svg:");
  const el = svg ? document.createElementNS(SVG_NS, tag.slice(4)) : document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === "html") throw new Error("h(): html is not supported, build nodes instead");
    if (k === "on") {
      for (const [event, fn] of Object.entries(v || {})) if (fn) el.addEventListener(event, fn);
    } else if (k === "text") {
      if (v !== undefined && v !== null) el.textContent = String(v);
    } else if (k === "class") {
      const names = Array.isArray(v) ? v.filter(Boolean).join(" ") : v;
      if (names) el.setAttribute("class", names);
    } else if (k === "style" && v && typeof v === "object") {
      for (const [p, value] of Object.entries(v)) el.style.setProperty(p, value);
    } else if (!svg && PROPERTIES.has(k)) {
      el[k] = v;
    } else if (v === true) {
      el.setAttribute(k, "");
    } else if (v !== false && v !== null && v !== undefined) {
      el.setAttribute(k, String(v));
    }
  }
  append(el, children);
  return el;
}

function append(el, children) {
  for (const child of children) {
    if (child === null || child === undefined || child === false) continue;
    if (Array.isArray(child)) append(el, child);
    else if (child instanceof Node) el.appendChild(child);
    else el.appendChild(document.createTextNode(String(child)));
  }
}

// ---------------------------------------------------------------- the router

const routes = [];
const routeListeners = [];
let mainEl = null;
let notFoundView = null;
let leave = null;
let generation = 0;
let access = null;

function compile(pattern) {
  const names = [];
  const source = pattern
    .split("/")
    .map((part) => {
      if (part.startsWith(":")) {
        names.push(part.slice(1));
        return "([^/]+)";
      }
      return part.replace(/[.*+?^${}()|[\]\\]/g, "\\$&");
    })
    .join("/");
  return { regex: new RegExp(`^${source}/?$`), names };
}

/**
 * Register a view for hash routes like "/libraries/:id".
 *
 * `render(params, main, query)` fills `main` (emptied before); it may be async, and may
 * return (or resolve to) a cleanup function, called when the view is left. An ApiError
 * it throws (or rejects with) becomes an error view saying what happened (errorView).
 */
export function route(pattern, render) {
  routes.push({ pattern, render, ...compile(pattern) });
}

/**
 * What the signed-in role may open, set by app.js (null: everything).
 *
 * `allows(pattern, path)` false for a route the API would refuse the role: `refused(main,
 * path)` is shown instead and the route's view is never run, so the page asks the API
 * nothing it knows will be refused. With `refuses401`, a 401 a view meets is shown the
 * same way (errorView): a session's token is unknown outside its session, which says
 * nothing about whether the token still works.
 */
export function restrictRoutes(rules) {
  access = rules || null;
}

/** Go to `hash` ("#/jobs" or "/jobs"); rendered again when it is the current one. */
export function navigate(hash) {
  const target = hash.startsWith("#") ? hash : `#${hash}`;
  if (location.hash === target) renderCurrent();
  else location.hash = target;
}

/** The current hash path ("/jobs/1") and query ({status: "failed"}). */
export function currentRoute() {
  const raw = location.hash.replace(/^#/, "") || "/";
  const [path, search = ""] = raw.split("?");
  return { path: path || "/", query: Object.fromEntries(new URLSearchParams(search)) };
}

/** Called with the current path after each navigation (the nav's aria-current). */
export function onRoute(listener) {
  routeListeners.push(listener);
}

/**
 * Start routing into `main`. `notFound(main, path)` renders a path no route matches.
 * Called once by app.js after sign-in; navigation before that renders nothing.
 */
export function startRouter(main, { notFound } = {}) {
  mainEl = main;
  notFoundView = notFound || defaultNotFound;
  if (!startRouter.listening) {
    window.addEventListener("hashchange", () => renderCurrent({ focus: true }));
    startRouter.listening = true;
  }
  renderCurrent();
}

/** Stop routing, leave the current view and forget what the role may open (on sign-out). */
export function stopRouter() {
  generation += 1;
  runLeave();
  mainEl = null;
  access = null;
}

function runLeave() {
  const fn = leave;
  leave = null;
  if (typeof fn === "function") {
    try {
      fn();
    } catch (e) {
      console.warn("a view's cleanup failed", e);
    }
  }
}

async function renderCurrent({ focus = false } = {}) {
  if (!mainEl) return;
  const main = mainEl;
  const mine = ++generation;
  runLeave();
  main.replaceChildren();
  main.setAttribute("aria-busy", "true");
  const { path, query } = currentRoute();
  for (const listener of routeListeners) listener(path);
  let matched = null;
  const params = {};
  for (const r of routes) {
    const m = r.regex.exec(path);
    if (m) {
      matched = r;
      r.names.forEach((name, i) => {
        params[name] = decodeURIComponent(m[i + 1]);
      });
      break;
    }
  }
  try {
    if (!matched) {
      notFoundView(main, path);
      return;
    }
    if (access && !access.allows(matched.pattern, path)) {
      access.refused(main, path);
      return;
    }
    const cleanup = await matched.render(params, main, query);
    if (mine !== generation) {
      // Left while it was still loading: its cleanup is due at once.
      if (typeof cleanup === "function") cleanup();
      return;
    }
    leave = cleanup;
  } catch (err) {
    if (mine !== generation) return;
    main.replaceChildren();
    errorView(main, err);
    if (!(err instanceof ApiError)) console.warn(err);
  } finally {
    if (mine === generation) {
      main.removeAttribute("aria-busy");
      // Moving focus to the new view tells a screen reader the page changed.
      if (focus) {
        const heading = main.querySelector("h1");
        (heading || main).setAttribute("tabindex", "-1");
        (heading || main).focus({ preventScroll: false });
      }
    }
  }
}

function defaultNotFound(main, path) {
  main.append(
    h("h1", { text: "Page not found" }),
    h("p", {}, "There is no page at ", h("code", { text: path }), "."),
    h("p", {}, h("a", { href: "#/" }, "Back to the start")),
  );
}

/**
 * Show what went wrong in `main`, in plain words: a 403 says the role may not see it,
 * a 404 that it does not exist (any more), anything else the service's own detail.
 */
export function errorView(main, err) {
  const status = err instanceof ApiError ? err.status : 0;
  if (status === 401 && access && access.refuses401) {
    access.refused(main, currentRoute().path);
    return;
  }
  const detail = err instanceof ApiError ? err.problem.detail : err && err.message;
  let title;
  let words;
  if (status === 403) {
    title = "Not allowed";
    words = "Your role may not see or do this. Sign in with another token if you should.";
  } else if (status === 404) {
    title = "Not found";
    words = "This does not exist, or no longer exists. It may have been deleted.";
  } else if (status === 401) {
    title = "Signed out";
    words = "The service no longer accepts this token. Sign in again.";
  } else if (status >= 500) {
    title = "The service failed";
    words = "The service could not answer. Try again in a moment.";
  } else if (status === 0) {
    title = "Could not reach the service";
    words = "The service did not answer. Is `mdssb serve` still running?";
  } else {
    title = "Something went wrong";
    words = "The service refused this request.";
  }
  main.append(
    h("section", { class: "error-view", role: "alert", "data-status": status || null },
      h("h1", { text: title }),
      h("p", { text: words }),
      detail ? h("p", { class: "detail" }, "The service said: ", h("q", { text: detail })) : null,
      h("p", {}, h("a", { href: "#/" }, "Back to the start"))),
  );
}

// ---------------------------------------------------------------- problems in forms

let errorIds = 0;

function slug(text) {
  return String(text).replace(/[^A-Za-z0-9_-]+/g, "-");
}

/**
 * Show `err` in `container`: each field's message beside its input, the rest on top.
 *
 * Messages from an earlier call are removed first. An input matches a field by
 * `name=` or `data-field=`; it gets aria-invalid and aria-describedby pointing at its
 * message.
 */
export function showProblem(container, err) {
  clearProblem(container);
  const fields = err instanceof ApiError ? err.fields : {};
  const unmatched = [];
  for (const [field, detail] of Object.entries(fields)) {
    const selector = `[name="${CSS.escape(field)}"], [data-field="${CSS.escape(field)}"]`;
    const input = container.querySelector(selector);
    if (!input) {
      unmatched.push([field, detail]);
      continue;
    }
    let id = `${slug(input.id || `field-${field}`)}-error`;
    if (document.getElementById(id)) id = `${id}-${++errorIds}`;
    const message = h("p", { class: "field-error", role: "alert", id, text: detail });
    input.after(message);
    input.setAttribute("aria-invalid", "true");
    const before = input.getAttribute("aria-describedby");
    input.dataset.describedbyBefore = before === null ? "" : before;
    input.setAttribute("aria-describedby", before ? `${before} ${id}` : id);
  }
  const detail = err instanceof ApiError ? err.problem.detail || err.message : err && err.message;
  if (detail || unmatched.length) {
    const summary = h("div", { class: "problem-summary", role: "alert" },
      detail ? h("p", { text: detail }) : null,
      unmatched.length
        ? h("ul", {}, unmatched.map(([f, d]) => h("li", {}, h("code", { text: f }), `: ${d}`)))
        : null);
    container.prepend(summary);
  }
}

/** Remove what showProblem put in `container`. */
export function clearProblem(container) {
  container.querySelectorAll(".field-error, .problem-summary").forEach((n) => n.remove());
  container.querySelectorAll("[aria-invalid]").forEach((input) => {
    input.removeAttribute("aria-invalid");
    if ("describedbyBefore" in input.dataset) {
      const before = input.dataset.describedbyBefore;
      if (before) input.setAttribute("aria-describedby", before);
      else input.removeAttribute("aria-describedby");
      delete input.dataset.describedbyBefore;
    }
  });
}

// ---------------------------------------------------------------- charts

// Okabe-Ito: told apart with the common colour-vision deficiencies.
const PALETTE = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#8C6D00", "#000000"];
const KIND_COLORS = {
  twist: "#0072B2",
  rock: "#D55E00",
  compound: "#009E73",
  translation: "#CC79A7",
  force: "#E69F00",
  torque: "#56B4E9",
  unexplained: "#8a8a8a",
};

/** One colour per movement kind (twist, rock, compound, ...); "unexplained" is grey. */
export function movementColor(kind) {
  if (kind in KIND_COLORS) return KIND_COLORS[kind];
  let hash = 0;
  for (const c of String(kind)) hash = (hash * 31 + c.charCodeAt(0)) >>> 0;
  return PALETTE[hash % PALETTE.length];
}

function niceTicks(lo, hi, count = 5, integer = false) {
  if (!Number.isFinite(lo) || !Number.isFinite(hi)) return [];
  if (lo === hi) return [lo];
  const raw = (hi - lo) / count;
  const magnitude = 10 ** Math.floor(Math.log10(raw));
  // Counts take whole steps only: 2.5 of a magnitude of 1 would not be one.
  const multiples = integer ? [1, 2, 5, 10] : [1, 2, 2.5, 5, 10];
  let step = multiples.map((m) => m * magnitude).find((s) => s >= raw) || raw;
  if (integer) step = Math.max(1, Math.round(step));
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) {
    out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  }
  return out;
}

function tickText(v) {
  if (v === 0) return "0";
  const a = Math.abs(v);
  if (a >= 1e4 || a < 1e-3) return v.toExponential(1);
  return String(Number(v.toPrecision(4)));
}

/**
 * A line chart as an <svg> (viewBox, so it scales to its container's width).
 *
 * `t` is the shared x, each series' `values` its y (null/NaN: a gap in the line);
 * `bands` shade x ranges (a primitive's span, a gap in the stream). Each series has a
 * <title> and a legend entry. `integerX`: x counts something (sessions), so its ticks
 * are whole numbers only, and a single x is centred rather than put at the left edge.
 */
export function lineChart({ t = [], series = [], height = 160, width = 640, xLabel, yLabel, bands = [], integerX = false } = {}) {
  const legendH = series.length > 0 ? 18 : 0;
  const m = { left: 52, right: 12, top: 8 + legendH, bottom: xLabel ? 38 : 24 };
  const plotW = Math.max(10, width - m.left - m.right);
  const plotH = Math.max(10, height - m.top - m.bottom);
  const finite = (v) => typeof v === "number" && Number.isFinite(v);
  const xs = t.filter(finite);
  let x0 = xs.length ? Math.min(...xs) : 0;
  let x1 = xs.length ? Math.max(...xs) : 1;
  if (x0 === x1 && integerX) {
    x0 -= 0.5;
    x1 += 0.5;
  } else if (x0 === x1) {
    x1 = x0 + 1;
  }
  const ys = series.flatMap((s) => (s.values || []).filter(finite));
  let y0 = ys.length ? Math.min(...ys) : 0;
  let y1 = ys.length ? Math.max(...ys) : 1;
  if (y0 === y1) {
    y0 -= 1;
    y1 += 1;
  }
  const pad = (y1 - y0) * 0.05;
  y0 -= pad;
  y1 += pad;
  const X = (v) => m.left + ((v - x0) / (x1 - x0)) * plotW;
  const Y = (v) => m.top + plotH - ((v - y0) / (y1 - y0)) * plotH;
  const label = [yLabel, xLabel && `over ${xLabel}`].filter(Boolean).join(" ");
  const svg = h("svg:svg", {
    viewBox: `0 0 ${width} ${height}`,
    width: "100%",
    preserveAspectRatio: "xMidYMid meet",
    class: "chart",
    role: "img",
    "aria-label": `${label || "Chart"}: ${series.map((s) => s.label).join(", ") || "no data"}`,
  });
  for (const band of bands) {
    const a = X(Math.max(x0, band.from));
    const b = X(Math.min(x1, band.to));
    if (!(b > a)) continue;
    svg.append(h("svg:rect", {
      class: "band", x: a.toFixed(1), y: m.top, width: (b - a).toFixed(1), height: plotH,
      fill: band.color || "#8a8a8a", "fill-opacity": 0.15,
    }, band.label ? h("svg:title", { text: band.label }) : null));
  }
  const axes = h("svg:g", { class: "axes", "font-size": 11, fill: "currentColor" });
  axes.append(h("svg:line", { x1: m.left, x2: m.left, y1: m.top, y2: m.top + plotH, stroke: "currentColor" }));
  axes.append(h("svg:line", { x1: m.left, x2: m.left + plotW, y1: m.top + plotH, y2: m.top + plotH, stroke: "currentColor" }));
  for (const v of niceTicks(y0, y1, Math.max(2, Math.round(plotH / 30)))) {
    const y = Y(v).toFixed(1);
    axes.append(h("svg:line", { x1: m.left - 4, x2: m.left, y1: y, y2: y, stroke: "currentColor" }));
    axes.append(h("svg:line", { class: "grid", x1: m.left, x2: m.left + plotW, y1: y, y2: y, stroke: "currentColor", "stroke-opacity": 0.12 }));
    axes.append(h("svg:text", { class: "y-tick", x: m.left - 6, y, "text-anchor": "end", "dominant-baseline": "middle", text: tickText(v) }));
  }
  for (const v of niceTicks(x0, x1, Math.max(2, Math.round(plotW / 80)), integerX)) {
    const x = X(v).toFixed(1);
    axes.append(h("svg:line", { x1: x, x2: x, y1: m.top + plotH, y2: m.top + plotH + 4, stroke: "currentColor" }));
    axes.append(h("svg:text", { class: "x-tick", x, y: m.top + plotH + 15, "text-anchor": "middle", text: tickText(v) }));
  }
  if (xLabel) axes.append(h("svg:text", { x: m.left + plotW / 2, y: height - 4, "text-anchor": "middle", text: xLabel }));
  if (yLabel) {
    axes.append(h("svg:text", {
      x: 12, y: m.top + plotH / 2, "text-anchor": "middle",
      transform: `rotate(-90 12 ${m.top + plotH / 2})`, text: yLabel,
    }));
  }
  svg.append(axes);
  const legend = h("svg:g", { class: "legend", "font-size": 11, fill: "currentColor" });
  let lx = m.left;
  series.forEach((s, i) => {
    const color = s.color || PALETTE[i % PALETTE.length];
    let d = "";
    let pen = false;
    (s.values || []).forEach((v, j) => {
      if (!finite(v) || !finite(t[j])) {
        pen = false;
        return;
      }
      d += `${pen ? "L" : "M"}${X(t[j]).toFixed(1)},${Y(v).toFixed(1)}`;
      pen = true;
    });
    svg.append(h("svg:path", { class: "series", d, fill: "none", stroke: color, "stroke-width": 1.5 },
      h("svg:title", { text: s.label })));
    legend.append(
      h("svg:line", { x1: lx, x2: lx + 14, y1: 9, y2: 9, stroke: color, "stroke-width": 3 }),
      h("svg:text", { x: lx + 18, y: 9, "dominant-baseline": "middle", text: s.label }),
    );
    lx += 28 + String(s.label).length * 6.5;
  });
  svg.append(legend);
  return svg;
}

// ---------------------------------------------------------------- live events

const EVENT_TYPES = ["segment", "primitive", "gap", "duplicate", "rejected", "feedback", "ended"];

/**
 * Follow a session's event stream (server-sent events).
 *
 * `onEvent(type, data, id)` gets each event with its JSON parsed; `onState(state)` is
 * told "connecting", "open", "reconnecting", "ended" or "closed". The browser's own
 * reconnect resends Last-Event-ID; when it gives up, a new EventSource is opened with
 * `last_event_id` in the query, since a new one cannot set that header. After "ended"
 * the stream is closed: nothing more will come. Returns `{close()}`.
 */
export function eventStream(path, { onEvent = () => {}, onState = () => {} } = {}, { lastEventId } = {}) {
  let lastId = lastEventId === undefined || lastEventId === null ? null : String(lastEventId);
  let source = null;
  let closed = false;
  let timer = null;
  let delay = 1000;

  const open = () => {
    if (closed) return;
    const query = { access_token: token() || undefined, last_event_id: lastId ?? undefined };
    onState(lastId === null ? "connecting" : "reconnecting");
    source = new EventSource(withQuery(path, query));
    source.onopen = () => {
      delay = 1000;
      onState("open");
    };
    source.onerror = () => {
      if (closed) return;
      if (source.readyState === EventSource.CLOSED) {
        source.close();
        onState("reconnecting");
        timer = setTimeout(open, delay);
        delay = Math.min(delay * 2, 15000);
      } else {
        onState("reconnecting");
      }
    };
    for (const type of EVENT_TYPES) {
      source.addEventListener(type, (e) => {
        if (e.lastEventId) lastId = e.lastEventId;
        let data = e.data;
        try {
          data = JSON.parse(e.data);
        } catch {
          // not JSON: handed over as text
        }
        onEvent(type, data, e.lastEventId || null);
        if (type === "ended") {
          stop();
          onState("ended");
        }
      });
    }
  };

  const stop = () => {
    closed = true;
    clearTimeout(timer);
    if (source) source.close();
  };

  open();
  return {
    close() {
      if (closed) return;
      stop();
      onState("closed");
    },
  };
}

// ---------------------------------------------------------------- formatting

const DASH = "–";

/** 0.123 -> "12.3%"; null -> "–". */
export const pct = (x) => (x === null || x === undefined || Number.isNaN(x) ? DASH : `${(x * 100).toFixed(1)}%`);

/** 1.234 -> "1.23 s", 75 -> "1 min 15 s"; null -> "–". */
export const seconds = (s) => {
  if (s === null || s === undefined || Number.isNaN(s)) return DASH;
  if (Math.abs(s) < 60) return `${s.toFixed(Math.abs(s) < 10 ? 2 : 1)} s`;
  const whole = Math.round(s);
  return `${Math.floor(whole / 60)} min ${String(whole % 60).padStart(2, "0")} s`;
};

/** An ISO time as the reader's local date and time; null -> "–". */
export const when = (iso) => {
  if (!iso) return DASH;
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return String(iso);
  return d.toLocaleString(undefined, { dateStyle: "medium", timeStyle: "short" });
};
