// The class, live: a grid of the active sessions, and one session as it happens (its
// motion, its timeline, the feedback and how it compares with the experts).

import { ApiError, api, CHANNEL_LABELS, errorView, eventStream, h, lineChart, me, movementColor, pct, route, seconds, when } from "./core.js";
import { channelUnit, shortLabel } from "./library.js";

const TEACHERS = ["admin", "researcher"];
// Often enough to look live, rarely enough that a class of 100 costs one small
// request a teacher every 1.5 s (the listing carries each session's glance).
const POLL_MS = 1500;
// What the motion plot shows; older points are dropped, so memory stays flat however
// long the session runs.
const WINDOW_S = 10;
// A redraw rebuilds one SVG: a few a second is smooth and leaves the CPU to the rest.
const REDRAW_MS = 250;
// The timeline keeps this many windows (1 s each) and primitive names in the page; the
// counts above it cover the whole session.
const TIMELINE_WINDOWS = 120;
const TIMELINE_PRIMITIVES = 40;

// ---------------------------------------------------------------- the traffic light

/**
 * The light of a session against the experts, from a feedback's (or glance's)
 * `evidence`, `recommended` and `assessment`:
 * green: every movement within the experts' interval; amber: the tooth's recommended
 * movement is, another is not; red: the recommended movement is outside it (less or
 * more). Before there is enough motion to compare, no light; nor when the recommended
 * movement has no verdict, which `reason` says, and `detail` in words, from the
 * report's `movements` (the library's kinds; a glance's `assessment` has the same
 * keys), `experts` and `group`.
 */
export function light(report) {
  if (!report || !report.evidence || !report.assessment) {
    return { level: "none", reason: "early", text: "Not compared yet", detail: "Feedback starts after 10 s of motion." };
  }
  const rec = report.recommended;
  const kinds = report.movements || Object.keys(report.assessment);
  const verdicts = Object.entries(report.assessment).filter(([, v]) => v);
  // A verdict-less recommended movement leaves nothing to light: green would claim
  // the student moved like the experts when no one compared it.
  if (!kinds.includes(rec)) {
    return notCompared("no-primitive", `the library has no ${PRIMITIVE_WORDS[rec] || rec} primitive`);
  }
  if (!report.assessment[rec] || !verdicts.length) {
    const experts = report.experts || null;
    const e = experts ? experts[rec] : undefined;
    const of = report.group ? `${report.group}s` : "this tooth group";
    if (experts && e === null) return notCompared("no-experts", `no expert recordings of ${of}`);
    if (e && e.too_few) return notCompared("too-few", `too few expert recordings of ${of}`);
    return notCompared("no-verdict", `the experts' recordings give no verdict on ${words(rec)}`);
  }
  const off = verdicts.filter(([, v]) => v !== "as much");
  const key = report.assessment[rec];
  if (key !== "as much") {
    return { level: "red", text: "Red: off the experts", detail: `${words(report.recommended)}: ${key} than the experts` };
  }
  if (off.length) {
    return {
      level: "amber", text: "Amber: partly like the experts",
      detail: off.map(([k, v]) => `${words(k)}: ${v} than the experts`).join("; "),
    };
  }
  return { level: "green", text: "Green: like the experts", detail: "every movement within the experts' interval" };
}

function notCompared(reason, detail) {
  return { level: "none", reason, text: "Not compared", detail };
}

const KIND_WORDS = { twist: "twisting", rock: "rocking", compound: "rocking and twisting" };
const words = (kind) => KIND_WORDS[kind] || kind;
// Table I's name of the movement a compound primitive is of.
const PRIMITIVE_WORDS = { compound: "rock+twist" };

export function lightBadge(l) {
  return h("span", { class: ["light", `light-${l.level}`], "data-light": l.level, "data-reason": l.reason || null, title: l.detail },
    h("span", { class: "light-dot", "aria-hidden": "true" }), h("span", { class: "light-text", text: l.text }));
}

function lightWithReason(l) {
  return [lightBadge(l), h("p", { class: "light-detail muted", text: l.detail })];
}

// ---------------------------------------------------------------- #/class

function glanceOf(state) {
  // From GET /v1/sessions/{id}, for a session another instance labels.
  const f = state.feedback || {};
  const primitives = (state.labels && state.labels.primitives) || [];
  return {
    seconds: f.seconds ?? 0, segments: state.counts ? state.counts.segments : 0,
    movement: primitives.length ? primitives[primitives.length - 1].kind : null,
    recommended: f.recommended ?? null, evidence: Boolean(f.evidence),
    assessment: f.assessment ?? null, summary: f.summary ?? null,
    group: f.group ?? state.group, movements: f.movements, experts: f.experts,
  };
}

/** Whether the light of glance `g` needs the experts' table the glance does not carry. */
function needsExperts(g) {
  return Boolean(g.evidence && g.assessment && !g.experts && g.recommended in g.assessment
    && !g.assessment[g.recommended]);
}

function setText(el, text) {
  if (el.textContent !== text) el.textContent = text;
}

function sessionCard(item) {
  const refs = {
    seconds: h("dd", { class: "seconds" }),
    movement: h("dd", { class: "movement" }),
    light: h("div", { class: "light-slot" }),
  };
  const card = h("li", { class: "card session-card", "data-session-id": item.id, "data-group": item.group },
    h("h2", {}, h("a", { href: `#/sessions/${encodeURIComponent(item.id)}` },
      h("span", { class: "student", text: item.student }))),
    h("dl", { class: "facts" },
      h("dt", { text: "Tooth" }), h("dd", { class: "tooth", text: `${item.tooth} (${item.group})` }),
      h("dt", { text: "Motion so far" }), refs.seconds,
      h("dt", { text: "Movement now" }), refs.movement),
    refs.light);
  card.refs = refs;
  card.lastLight = null;
  // The experts' table of a session is fixed (its library and tooth are): read once.
  card.experts = null;
  return card;
}

function updateCard(card, g) {
  setText(card.refs.seconds, seconds(g.seconds));
  setText(card.refs.movement, g.movement ? words(g.movement) : "none yet");
  const l = light(g);
  if (card.lastLight !== `${l.level}|${l.detail}`) {
    card.lastLight = `${l.level}|${l.detail}`;
    card.refs.light.replaceChildren(...lightWithReason(l));
  }
}

async function renderClass(params, main) {
  const caller = await me();
  const teacher = TEACHERS.includes(caller.role);
  const status = h("p", { class: "muted", role: "status" }, "Loading the active sessions…");
  const grid = h("ul", { class: "cards class-grid", "aria-label": "Active sessions" });
  const empty = h("p", { class: "empty", hidden: true },
    teacher ? "No session is active now. Sessions appear here when a rig starts one." : "You have no active session now.");
  const endedBody = h("tbody");
  const ended = h("section", { "aria-labelledby": "ended-title" },
    h("h2", { id: "ended-title", text: teacher ? "Ended recently" : "Your ended sessions" }),
    h("div", { class: "table-wrap" }, h("table", {},
      h("caption", { class: "visually-hidden", text: "Ended sessions, newest first" }),
      h("thead", {}, h("tr", {}, ["Student", "Tooth", "Started", "Ended"].map((t) => h("th", { scope: "col", text: t })))),
      endedBody)));
  main.append(
    h("h1", { text: teacher ? "Class" : "My sessions" }),
    h("p", {}, teacher
      ? "Every active session, updated every second or two. The light compares the motion with the experts' for the same tooth: green, every movement within their interval; amber, the recommended movement is but another is not; red, the recommended movement is not."
      : "Your active sessions, updated every second or two, and the ones that ended."),
    status, grid, empty, ended);

  const cards = new Map();
  let timer = null;
  let stopped = false;

  const poll = async () => {
    try {
      const page = await api("/v1/sessions", { query: { state: "active", limit: 1000 } });
      const seen = new Set();
      for (const item of page.items) {
        seen.add(item.id);
        let card = cards.get(item.id);
        if (!card) {
          card = sessionCard(item);
          cards.set(item.id, card);
          grid.append(card);
        }
        let g = item.glance ? { ...item.glance, group: item.group } : null;
        if (!g) g = glanceOf(await api(`/v1/sessions/${encodeURIComponent(item.id)}`));
        if (g.experts) card.experts = g.experts;
        else if (card.experts) g.experts = card.experts;
        else if (needsExperts(g)) {
          const f = (await api(`/v1/sessions/${encodeURIComponent(item.id)}`)).feedback;
          if (f && f.experts) g.experts = card.experts = f.experts;
        }
        updateCard(card, g);
      }
      for (const [id, card] of cards) {
        if (!seen.has(id)) {
          card.remove();
          cards.delete(id);
        }
      }
      empty.hidden = cards.size > 0;
      setText(status, `${cards.size} active session${cards.size === 1 ? "" : "s"}; updated ${new Date().toLocaleTimeString()}.`);
      await refreshEnded();
    } catch (err) {
      // A refusal is not going to pass by itself: asking every 1.5 s would only repeat it.
      if (err instanceof ApiError && (err.status === 401 || err.status === 403)) {
        stopped = true;
        main.replaceChildren();
        errorView(main, err);
        return;
      }
      setText(status, `Could not update: ${err.message}. Trying again.`);
    }
    if (!stopped) timer = setTimeout(poll, POLL_MS);
  };

  let endedKey = null;
  const refreshEnded = async () => {
    const head = await api("/v1/sessions", { query: { state: "ended", limit: 1 } });
    const offset = Math.max(0, head.total - 20);
    const page = head.total ? await api("/v1/sessions", { query: { state: "ended", limit: 20, offset } }) : { items: [] };
    const items = page.items.slice().reverse();
    const key = items.map((s) => s.id).join(",");
    if (key === endedKey) return;
    endedKey = key;
    endedBody.replaceChildren(...(items.length ? items.map((s) => h("tr", { "data-session-id": s.id },
      h("td", {}, h("a", { href: `#/sessions/${encodeURIComponent(s.id)}`, text: s.student })),
      h("td", { text: `${s.tooth} (${s.group})` }),
      h("td", { text: when(s.created_at) }),
      h("td", { text: when(s.ended_at) }))) : [h("tr", {}, h("td", { colspan: 4, class: "muted", text: "None yet." }))]));
  };

  await poll();
  return () => {
    stopped = true;
    clearTimeout(timer);
  };
}

// ---------------------------------------------------------------- #/sessions/:id

function ownerlessView(main) {
  main.append(h("section", { class: "error-view", role: "alert", "data-status": 403 },
    h("h1", { text: "Not your session" }),
    h("p", { text: "This session belongs to someone else." }),
    h("p", {}, h("a", { href: "#/class", text: "Back to your sessions" }))));
}

/** Bars of the student's share per movement kind against the experts' interval. */
function comparison(feedback) {
  const kinds = feedback.movements || Object.keys(feedback.student || {});
  const rows = kinds.map((kind) => {
    const you = (feedback.student || {})[kind];
    const e = (feedback.experts || {})[kind];
    const verdict = (feedback.assessment || {})[kind];
    return barRow(words(kind), movementColor(kind), you, e ? e.ci_low : null, e ? e.ci_high : null,
      e ? `experts ${pct(e.ci_low)}–${pct(e.ci_high)}` : "no expert recordings", verdict, kind);
  });
  const u = feedback.unexplained || {};
  rows.push(barRow("unexplained", movementColor("unexplained"), u.student, u.experts, u.experts,
    u.experts === null || u.experts === undefined ? "no expert recordings" : `experts ${pct(u.experts)}`, null, "unexplained"));
  return h("ul", { class: "bars" }, rows);
}

function barRow(label, color, you, lo, hi, expertsText, verdict, kind) {
  const has = (v) => typeof v === "number" && Number.isFinite(v);
  const width = (v) => `${Math.max(0, Math.min(1, v)) * 100}%`;
  return h("li", { class: "bar-row", "data-kind": kind },
    h("span", { class: "bar-label", text: label }),
    h("span", { class: "bar-track", "aria-hidden": "true" },
      has(lo) && has(hi) ? h("span", { class: "bar-experts", style: { left: width(lo), width: `calc(${width(hi - lo)} + 2px)` } }) : null,
      has(you) ? h("span", { class: "bar-you", style: { width: width(you), background: color } }) : null),
    h("span", { class: "bar-text" },
      `you ${has(you) ? pct(you) : "–"}, ${expertsText}`, verdict ? ` (${verdict})` : ""));
}

async function renderSession(params, main) {
  const id = params.id;
  let state;
  try {
    state = await api(`/v1/sessions/${encodeURIComponent(id)}`);
  } catch (err) {
    if (err instanceof ApiError && err.status === 403) {
      ownerlessView(main);
      return undefined;
    }
    throw err;
  }
  const stateText = h("span", { class: "badge session-state", "data-state": state.state, text: state.state });
  const connection = h("span", { class: "connection muted", text: "" });
  const chartWrap = h("div", { class: "chart-wrap motion", "data-points": 0 }, h("p", { class: "muted", text: "The motion appears once the first window is labelled." }));
  const counts = h("p", { class: "timeline-counts", role: "status" });
  const strip = h("ol", { class: "timeline-strip", "aria-hidden": "true" });
  const primitiveList = h("ol", { class: "timeline-primitives", "aria-label": "Primitives found, newest last" });
  const timeline = h("section", { class: "timeline", "aria-labelledby": "timeline-title", "data-segments": 0, "data-duplicates": 0, "data-missing": 0, "data-primitives": 0 },
    h("h2", { id: "timeline-title", text: "Timeline" }),
    counts,
    h("p", { class: "hint", text: `Each block is one window of motion (the last ${TIMELINE_WINDOWS} s); its colour is the movement of the primitive that explains it, grey for none.` }),
    strip, primitiveList);
  const sentences = h("div", { class: "feedback-sentences" });
  // The shown sentences follow every feedback, their numbers too; a screen reader is
  // told only what changed in meaning (`new`), not each number that moved.
  const announcer = h("div", { class: "feedback-announce visually-hidden", "aria-live": "polite" });
  const bars = h("div", { class: "comparison" });
  const summary = h("section", { class: "final-summary", "aria-labelledby": "summary-title", hidden: true },
    h("h2", { id: "summary-title", text: "Summary" }), h("p", { class: "summary-text" }));

  main.append(
    h("h1", {}, `Session of ${state.student}`),
    h("p", { class: "session-facts" }, `Tooth ${state.tooth} (${state.group}) · started ${when(state.created_at)} · `, stateText, " ", connection),
    summary,
    h("section", { "aria-labelledby": "motion-title" },
      h("h2", { id: "motion-title", text: "Motion" }),
      h("p", { class: "hint", text: `The last ${WINDOW_S} s of the motion as it is labelled, about a second behind the hand.` }),
      chartWrap),
    timeline,
    h("section", { "aria-labelledby": "feedback-title" },
      h("h2", { id: "feedback-title", text: "Feedback" }), sentences, announcer),
    h("section", { "aria-labelledby": "comparison-title" },
      h("h2", { id: "comparison-title", text: "Against the experts" }),
      h("p", { class: "hint", text: "The share of the motion each movement explains; the shaded band is the experts' interval for this tooth group." }),
      bars));

  // ------------------------------------------------ motion
  // Each window's motion names its channels ({"rx": [...], ...}): whoever may read the
  // session can plot it, a session's own token included, which reads no library.
  let buffer = { t: [], values: new Map() };
  let dirty = false;
  const addMotion = (ev) => {
    const motion = ev.motion;
    if (!motion || typeof motion !== "object") return;
    const names = Object.keys(motion);
    if (!names.length) return;
    for (const c of names) {
      if (!buffer.values.has(c)) buffer.values.set(c, buffer.t.map(() => null));
    }
    const per = motion[names[0]].length;
    const dt = (ev.t_end - ev.t_start) / (ev.end - ev.start);
    for (let i = 0; i < per; i += 1) {
      buffer.t.push((ev.start + (i * (ev.end - ev.start)) / per) * dt);
      for (const [c, values] of buffer.values) values.push(c in motion ? motion[c][i] : null);
    }
    const newest = buffer.t[buffer.t.length - 1];
    let drop = 0;
    while (drop < buffer.t.length && buffer.t[drop] < newest - WINDOW_S) drop += 1;
    if (drop) {
      buffer.t = buffer.t.slice(drop);
      for (const [c, values] of buffer.values) buffer.values.set(c, values.slice(drop));
    }
    dirty = true;
  };
  const redraw = () => {
    if (!dirty) return;
    dirty = false;
    const names = [...buffer.values.keys()];
    const unit = channelUnit(names[0] || "r");
    const series = names.map((c) => ({ label: `${c} ${shortLabel(CHANNEL_LABELS[c] || c)}`,
      values: buffer.values.get(c).map((v) => (v === null ? null : v * unit.scale)) }));
    chartWrap.replaceChildren(lineChart({ t: buffer.t, series, height: 200, xLabel: "time (s)", yLabel: unit.unit }));
    chartWrap.dataset.points = String(buffer.t.length);
  };
  const drawTimer = setInterval(redraw, REDRAW_MS);

  // ------------------------------------------------ timeline
  const covered = new Map(); // window index -> kind, for the windows still shown
  let segments = 0;
  let duplicates = 0;
  let missing = 0;
  let primitives = 0;
  let last = -1;
  let lSeg = 100;
  const showCounts = () => {
    timeline.dataset.segments = String(segments);
    timeline.dataset.duplicates = String(duplicates);
    timeline.dataset.missing = String(missing);
    timeline.dataset.primitives = String(primitives);
    setText(counts, `${segments} window${segments === 1 ? "" : "s"} labelled, ${primitives} primitive instance${primitives === 1 ? "" : "s"} found.`);
  };
  const paint = (block, kind) => {
    block.style.background = movementColor(kind || "unexplained");
    block.dataset.kind = kind || "unexplained";
  };
  const addSegment = (ev) => {
    if (ev.segment <= last) {
      duplicates += 1;
      showCounts();
      return;
    }
    if (ev.segment > last + 1) missing += ev.segment - last - 1;
    last = ev.segment;
    segments += 1;
    lSeg = ev.end - ev.start;
    const block = h("li", { class: "seg", "data-segment": ev.segment, "data-label-key": `segment:${ev.segment}`, title: `window ${ev.segment}: cluster ${ev.cluster}` });
    paint(block, covered.get(ev.segment));
    strip.append(block);
    while (strip.childElementCount > TIMELINE_WINDOWS) {
      covered.delete(Number(strip.firstElementChild.dataset.segment));
      strip.firstElementChild.remove();
    }
    addMotion(ev);
    showCounts();
  };
  const addPrimitive = (ev) => {
    primitives += 1;
    const first = Math.floor(ev.start / lSeg);
    const end = Math.ceil(ev.end / lSeg);
    for (let k = first; k < end; k += 1) covered.set(k, ev.kind);
    for (const block of strip.children) {
      const k = Number(block.dataset.segment);
      if (k >= first && k < end) paint(block, ev.kind);
    }
    const dt = (ev.t_end - ev.t_start) / Math.max(ev.end - ev.start, 1);
    primitiveList.append(h("li", { class: "prim", "data-kind": ev.kind, "data-label-key": `primitive:${ev.start}:${ev.primitive}` },
      h("span", { class: "swatch", "aria-hidden": "true", style: { background: movementColor(ev.kind) } }),
      h("span", { class: "prim-name", text: ev.name }),
      h("span", { class: "muted", text: ` ${(ev.start * dt).toFixed(1)}–${(ev.end * dt).toFixed(1)} s` })));
    while (primitiveList.childElementCount > TIMELINE_PRIMITIVES) primitiveList.firstElementChild.remove();
    showCounts();
  };
  showCounts();

  // ------------------------------------------------ feedback
  let shownSentences = null;
  const showFeedback = (f, { announce }) => {
    if (!f) return;
    bars.replaceChildren(comparison(f));
    const said = f.sentences || [];
    if (said.join("\n") !== shownSentences) {
      shownSentences = said.join("\n");
      sentences.replaceChildren(...said.map((s) => h("p", { class: "sentence", text: s })));
    }
    if (announce) setText(announcer, said.join(" "));
    if (f.final) {
      summary.hidden = false;
      setText(summary.querySelector(".summary-text"), f.summary || "");
    }
  };
  const setState = (s) => {
    stateText.dataset.state = s;
    setText(stateText, s);
  };
  if (state.feedback) showFeedback(state.feedback, { announce: true });

  let stream = null;
  let closed = false;
  const finish = async () => {
    setState("ended");
    // The final feedback is stored as the session ends, maybe just after its `ended`.
    for (let attempt = 0; attempt < 20 && !closed; attempt += 1) {
      try {
        const now = await api(`/v1/sessions/${encodeURIComponent(id)}`);
        if (now.feedback && now.feedback.final) {
          showFeedback(now.feedback, { announce: true });
          return;
        }
      } catch {
        // tried again below
      }
      await new Promise((resolve) => setTimeout(resolve, 500));
    }
  };
  stream = eventStream(`/v1/sessions/${encodeURIComponent(id)}/events`, {
    onEvent(type, data) {
      if (type === "segment") addSegment(data);
      else if (type === "primitive") addPrimitive(data);
      else if (type === "feedback") showFeedback(data, { announce: Boolean(data.new) || Boolean(data.final) });
      else if (type === "ended") finish();
    },
    onState(s) {
      const text = { connecting: "connecting…", open: "following live", reconnecting: "reconnecting…", ended: "", closed: "" }[s] ?? "";
      setText(connection, text);
      connection.dataset.connection = s;
    },
  });
  if (state.state === "ended") setState("ended");

  return () => {
    closed = true;
    clearInterval(drawTimer);
    if (stream) stream.close();
    buffer = { t: [], values: new Map() };
  };
}

route("/class", renderClass);
route("/sessions/:id", renderSession);
