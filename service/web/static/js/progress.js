// A student's progress: their ended sessions over time, per tooth group, and whether
// their movement shares come closer to the experts'.

import { api, h, lineChart, me, movementColor, navigate, pct, route, seconds, when } from "./core.js";
import { light, lightBadge } from "./live.js";

const TEACHERS = ["admin", "researcher"];
// Each session's final feedback is one request: the newest ones are what a trend needs.
const MAX_SESSIONS = 60;
const KIND_WORDS = { twist: "twisting", rock: "rocking", compound: "rocking and twisting" };
const words = (kind) => KIND_WORDS[kind] || kind;

/** How far a share lies outside the experts' interval (0 inside it). */
function offBy(share, experts) {
  if (typeof share !== "number" || !experts) return null;
  return Math.max(experts.ci_low - share, share - experts.ci_high, 0);
}

async function students() {
  const page = await api("/v1/sessions", { query: { limit: 1000 } });
  return [...new Set(page.items.map((s) => s.student))].sort((a, b) => a.localeCompare(b));
}

async function endedSessions(student) {
  const head = await api("/v1/sessions", { query: { student, state: "ended", limit: 1 } });
  const offset = Math.max(0, head.total - MAX_SESSIONS);
  const page = head.total
    ? await api("/v1/sessions", { query: { student, state: "ended", limit: MAX_SESSIONS, offset } })
    : { items: [], total: 0 };
  const full = await Promise.all(page.items.map((s) => api(`/v1/sessions/${encodeURIComponent(s.id)}`)));
  return { sessions: full, total: head.total };
}

function trendTable(group, sessions) {
  const first = sessions[0].feedback;
  const lastF = sessions[sessions.length - 1].feedback;
  const kinds = lastF.movements || Object.keys(lastF.student || {});
  return h("table", { class: "trend", "data-group": group },
    h("caption", { text: `Movement shares in ${group} sessions: the first against the latest` }),
    h("thead", {}, h("tr", {}, ["Movement", "First session", "Latest session", "Experts", "Trend"].map((t) => h("th", { scope: "col", text: t })))),
    h("tbody", {}, kinds.map((kind) => {
      const e = (lastF.experts || {})[kind];
      const a = offBy((first.student || {})[kind], e);
      const b = offBy((lastF.student || {})[kind], e);
      let trend = "not compared";
      if (sessions.length < 2) trend = "one session so far";
      else if (a !== null && b !== null) {
        if (b === 0 && a === 0) trend = "within the experts' interval throughout";
        else if (b < a - 0.005) trend = b === 0 ? "now within the experts' interval" : "closer to the experts";
        else if (b > a + 0.005) trend = "further from the experts";
        else trend = "about the same";
      }
      return h("tr", { "data-kind": kind },
        h("th", { scope: "row" }, h("span", { class: "swatch", "aria-hidden": "true", style: { background: movementColor(kind) } }), words(kind)),
        h("td", { class: "num", text: pct((first.student || {})[kind]) }),
        h("td", { class: "num", text: pct((lastF.student || {})[kind]) }),
        h("td", { class: "num", text: e ? `${pct(e.ci_low)}–${pct(e.ci_high)}` : "–" }),
        h("td", { class: "trend-word", text: trend }));
    })));
}

function groupSection(group, sessions) {
  const withFeedback = sessions.filter((s) => s.feedback && s.feedback.evidence);
  const rows = sessions.map((s, i) => {
    const l = light(s.feedback);
    return h("tr", { "data-session-id": s.id },
      h("td", { class: "num", text: String(i + 1) }),
      h("td", {}, h("a", { href: `#/sessions/${encodeURIComponent(s.id)}`, text: when(s.ended_at || s.created_at) })),
      h("td", { text: String(s.tooth) }),
      h("td", { class: "num", text: seconds(s.feedback ? s.feedback.seconds : null) }),
      h("td", {}, lightBadge(l),
        l.reason && l.reason !== "early" ? h("span", { class: "light-reason muted", text: l.detail }) : null));
  });
  const parts = [
    h("h2", { id: `group-${group}`, text: `${group[0].toUpperCase()}${group.slice(1)} teeth` }),
    h("div", { class: "table-wrap" }, h("table", { class: "sessions" },
      h("caption", { text: `${sessions.length} ended session${sessions.length === 1 ? "" : "s"}, oldest first` }),
      h("thead", {}, h("tr", {}, ["#", "Ended", "Tooth", "Motion", "Against the experts"].map((t) => h("th", { scope: "col", text: t })))),
      h("tbody", {}, rows))),
  ];
  if (withFeedback.length) {
    const last = withFeedback[withFeedback.length - 1].feedback;
    const kinds = last.movements || Object.keys(last.student || {});
    const t = withFeedback.map((_, i) => i + 1);
    const series = [];
    // The experts' lines first, so the student's are drawn over them where they meet.
    for (const kind of kinds) {
      const e = (last.experts || {})[kind];
      if (e) series.push({ label: `experts: ${words(kind)}`, color: "#4a5563", values: t.map(() => e.value) });
    }
    for (const kind of kinds) {
      series.push({ label: `you: ${words(kind)}`, color: movementColor(kind), values: withFeedback.map((s) => (s.feedback.student || {})[kind] ?? null) });
    }
    parts.push(
      h("div", { class: "chart-wrap trend-chart" }, lineChart({ t, series, height: 220, xLabel: "session (oldest first)", yLabel: "share of motion", integerX: true })),
      h("div", { class: "table-wrap" }, trendTable(group, withFeedback)));
  } else {
    parts.push(h("p", { class: "muted", text: "No session of this group was long enough to compare with the experts." }));
  }
  return h("section", { class: "progress-group", "data-group": group, "aria-labelledby": `group-${group}` }, parts);
}

async function renderProgress(params, main, query) {
  const caller = await me();
  const teacher = TEACHERS.includes(caller.role);
  main.append(h("h1", { text: teacher ? "Progress" : "My progress" }));
  let student = query.student || null;
  if (teacher) {
    const names = await students();
    const select = h("select", { id: "student", name: "student" },
      h("option", { value: "", text: "Choose a student" }),
      names.map((n) => h("option", { value: n, text: n, selected: n === student })));
    const form = h("form", { class: "pick-student", on: { submit: (e) => { e.preventDefault(); navigate(`#/progress?student=${encodeURIComponent(select.value)}`); } } },
      h("label", { for: "student", text: "Student" }), select,
      h("div", { class: "actions" }, h("button", { type: "submit", class: "primary", text: "Show" })));
    select.addEventListener("change", () => {
      if (select.value) navigate(`#/progress?student=${encodeURIComponent(select.value)}`);
    });
    main.append(form);
    if (!names.length) {
      main.append(h("p", { class: "muted", text: "No student has had a session yet." }));
      return;
    }
    if (!student) {
      main.append(h("p", { class: "muted", text: "Choose a student to see their sessions and how they compare with the experts over time." }));
      return;
    }
  } else {
    student = caller.name;
  }
  const { sessions, total } = await endedSessions(student);
  main.append(h("p", { class: "progress-intro" },
    total ? `${student}: ${total} ended session${total === 1 ? "" : "s"}${total > sessions.length ? ` (the latest ${sessions.length} shown)` : ""}. A trend compares each movement's share with the experts' interval for the tooth group, the first session against the latest.`
      : `${student} has no ended session yet.`));
  const groups = new Map();
  for (const s of sessions) {
    if (!groups.has(s.group)) groups.set(s.group, []);
    groups.get(s.group).push(s);
  }
  for (const [group, list] of groups) main.append(groupSection(group, list));
  return undefined;
}

route("/progress", renderProgress);
