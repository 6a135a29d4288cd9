// The shell: sign-in, the nav a role gets, sign-out, and the page modules' routes.

import {
  ApiError, errorView, h, me, navigate, onRoute, restrictRoutes, route, setToken, showProblem,
  signOut, startRouter, stopRouter, token,
} from "./core.js";

// Each module registers its routes with route() as it is imported. Loaded side by side
// and each on its own, so one failing module leaves the others (and sign-in) working.
const MODULES = ["./library.js", "./jobs.js", "./recordings.js", "./live.js", "./progress.js"];

const main = document.getElementById("main");
const nav = document.getElementById("nav");
const who = document.getElementById("who");

const TEACHERS = ["admin", "researcher"];

/** The links a caller gets: never one to what the API would refuse it. */
function links(caller) {
  if (caller.role === "session") {
    return [{ href: `#/sessions/${encodeURIComponent(caller.session_id)}`, text: "This session" }];
  }
  const teacher = TEACHERS.includes(caller.role);
  return [
    { href: "#/libraries", text: "Libraries" },
    teacher ? { href: "#/jobs", text: "Jobs" } : null,
    { href: "#/recordings", text: "Recordings" },
    { href: "#/class", text: teacher ? "Class" : "My sessions" },
    { href: "#/progress", text: "Progress" },
  ].filter(Boolean);
}

function roleWords(caller) {
  if (caller.role === "session") return "session token";
  return caller.role;
}

// The routes a role may open, where it may not open them all: a session's token reads
// its one session and nothing else, so every other view would only meet refusals.
const OPEN_ROUTES = { session: ["/", "/sessions/:id"] };
const SCOPE = { session: "it reads only the session it was started with" };

function routeRules(caller) {
  const open = OPEN_ROUTES[caller.role];
  if (!open) return null;
  return {
    allows: (pattern) => open.includes(pattern),
    refused: (view) => notAvailable(view, caller),
    refuses401: caller.role === "session",
  };
}

function notAvailable(view, caller) {
  const back = caller.role === "session"
    ? h("a", { href: `#/sessions/${encodeURIComponent(caller.session_id)}`, text: "Back to this session" })
    : h("a", { href: "#/", text: "Back to the start" });
  view.append(
    h("section", { class: "error-view not-available", "data-role": caller.role },
      h("h1", { text: `Not available to a ${roleWords(caller)}` }),
      h("p", { text: `This page is not available to a ${roleWords(caller)}: ${SCOPE[caller.role] || "the service would refuse it"}.` }),
      h("p", {}, back)),
  );
}

function showNav(caller) {
  nav.replaceChildren(h("ul", {}, links(caller).map((l) => h("li", {}, h("a", { href: l.href, text: l.text })))));
  nav.hidden = false;
  const parts = [];
  if (caller.name) parts.push(h("span", { class: "name", text: caller.name }));
  parts.push(h("span", { class: "role", text: roleWords(caller) }));
  if (caller.auth) {
    parts.push(h("button", { type: "button", id: "sign-out", on: { click: doSignOut } }, "Sign out"));
  }
  who.replaceChildren(...parts);
  who.hidden = false;
}

function markCurrent(path) {
  for (const a of nav.querySelectorAll("a")) {
    const target = a.getAttribute("href").slice(1);
    const current = path === target || path.startsWith(`${target}/`);
    if (current) a.setAttribute("aria-current", "page");
    else a.removeAttribute("aria-current");
  }
}

function hideNav() {
  nav.hidden = true;
  nav.replaceChildren();
  who.hidden = true;
  who.replaceChildren();
}

function doSignOut() {
  signOut();
  stopRouter();
  hideNav();
  history.replaceState(null, "", location.pathname + location.search);
  showSignIn();
}

function showSignIn(message) {
  main.replaceChildren();
  const input = h("input", {
    id: "token", name: "token", type: "password", required: true,
    autocomplete: "off", spellcheck: "false", "aria-describedby": "token-hint",
  });
  const form = h("form", { class: "sign-in", "aria-labelledby": "sign-in-title", novalidate: true },
    h("h1", { id: "sign-in-title", text: "Sign in" }),
    message ? h("p", { class: "notice", role: "status", text: message }) : null,
    h("label", { for: "token", text: "Access token" }),
    input,
    h("p", { id: "token-hint", class: "hint" },
      "A teacher's or student's token from MDSSB_TOKENS, or the token a live session was started with."),
    h("div", { class: "actions" }, h("button", { type: "submit", class: "primary", text: "Sign in" })));
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    const value = input.value.trim();
    if (!value) {
      showProblem(form, new ApiError(400, {
        detail: "Enter a token.", errors: [{ field: "token", detail: "a token is required" }],
      }));
      input.focus();
      return;
    }
    setToken(value);
    try {
      const caller = await me();
      if (!caller.role) throw new ApiError(401, { detail: "unknown token" });
      signedIn(caller, { fresh: true });
    } catch (err) {
      signOut();
      showProblem(form, err instanceof ApiError && err.status === 401
        ? new ApiError(401, { ...err.problem, detail: `This token was refused: ${err.problem.detail || "unknown token"}.` })
        : err);
      input.focus();
      input.select();
    }
  });
  main.append(form);
  input.focus();
}

function home(caller) {
  return (params, view) => {
    if (caller.role === "session") {
      navigate(`#/sessions/${encodeURIComponent(caller.session_id)}`);
      return;
    }
    const teacher = TEACHERS.includes(caller.role);
    view.append(
      h("h1", { text: caller.name ? `Welcome, ${caller.name}` : "MDSSB" }),
      h("p", {}, teacher
        ? "Movement primitives of tooth extraction: the expert library, the jobs that build it, recordings, your class live and each student's progress."
        : "Movement primitives of tooth extraction: the expert library, your recordings, your sessions and your progress."),
      h("ul", { class: "cards" }, links(caller).map((l) => h("li", { class: "card" },
        h("h2", {}, h("a", { href: l.href, text: l.text })),
        h("p", { class: "muted", text: DESCRIPTIONS[l.text] || "" })))),
    );
  };
}

const DESCRIPTIONS = {
  Libraries: "The expert libraries: their primitives, their movement kinds and the extractions behind them.",
  Jobs: "The jobs that build libraries and sweeps: queued, running, done or failed.",
  Recordings: "The stored extractions, their channels and the primitives found in them.",
  Class: "Every live session now: who is extracting which tooth, and how it goes.",
  "My sessions": "Your live sessions and what the feedback said.",
  Progress: "How a student's extractions come closer to the experts' over time.",
};

let homeRegistered = false;
let currentCaller = null;

function signedIn(caller, { fresh = false } = {}) {
  currentCaller = caller;
  showNav(caller);
  if (!homeRegistered) {
    // One route for "/", reading the caller of the moment.
    route("/", (params, view, query) => home(currentCaller)(params, view, query));
    homeRegistered = true;
  }
  if (caller.role === "session" && (fresh || !location.hash || location.hash === "#/")) {
    history.replaceState(null, "", `#/sessions/${encodeURIComponent(caller.session_id)}`);
  }
  restrictRoutes(routeRules(caller));
  startRouter(main, { notFound });
}

function notFound(view, path) {
  view.append(
    h("section", { class: "error-view", "data-status": 404 },
      h("h1", { text: "Page not found" }),
      h("p", {}, "There is no page at ", h("code", { text: path }), " in this view."),
      h("p", {}, h("a", { href: "#/" }, "Back to the start"))),
  );
}

// The skip link's "#main" would be taken for a route: it moves focus instead.
document.querySelector(".skip-link")?.addEventListener("click", (event) => {
  event.preventDefault();
  const heading = main.querySelector("h1");
  const target = heading || main;
  if (target !== main) target.setAttribute("tabindex", "-1");
  target.focus();
});

onRoute(markCurrent);

let checking = false;

window.addEventListener("mdssb:unauthorized", async () => {
  // A session's token is unknown outside the session routes, so a 401 alone does not
  // mean the token stopped working: /v1/me, which takes every token, decides.
  if (!currentCaller || !currentCaller.auth || !token() || checking) return;
  checking = true;
  try {
    const answer = await fetch("/v1/me", { headers: { Authorization: `Bearer ${token()}` } });
    if (answer.status === 401 && currentCaller) {
      currentCaller = null;
      signOut();
      stopRouter();
      hideNav();
      showSignIn("The service no longer accepts your token. Sign in again.");
    }
  } catch {
    // the service is unreachable: the view says so, the token may still be good
  } finally {
    checking = false;
  }
});

async function boot() {
  const loaded = await Promise.allSettled(MODULES.map((m) => import(m)));
  loaded.forEach((result, i) => {
    if (result.status === "rejected") console.error(`could not load ${MODULES[i]}:`, result.reason);
  });
  try {
    // Without a token the service answers who is asking with no role: sign in first.
    const caller = await me();
    if (caller.role) signedIn(caller);
    else {
      signOut();
      showSignIn();
    }
  } catch (err) {
    if (err instanceof ApiError && err.status === 401) {
      signOut();
      showSignIn();
    } else {
      main.replaceChildren();
      errorView(main, err);
    }
  }
}

boot();
