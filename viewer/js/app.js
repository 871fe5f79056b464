// app.js — boot and navigation.
//
// Boot order: the bodies with their models + take list → build the four views →
// show the first take in the play view (and the model view's leaf list) →
// body[data-ready="1"]. Failures go to #status.

import { api } from "./api.js";
import { loadBodies } from "./bodies.js";
import { setStatus, guarded } from "./ui.js";
import { createPlayView } from "./views/play.js";
import { createCompressView } from "./views/compress.js";
import { createSearchView } from "./views/search.js";
import { createModelView } from "./views/model.js";

const views = {};
let active = "play";

function switchView(name) {
  if (!document.getElementById(`view-${name}`)) return;
  for (const b of document.querySelectorAll("nav button[data-view]")) {
    const on = b.dataset.view === name;
    b.classList.toggle("active", on);
    b.setAttribute("aria-pressed", on ? "true" : "false");
  }
  for (const s of document.querySelectorAll("main > section.view")) {
    const on = s.id === `view-${name}`;
    s.classList.toggle("active", on);
    s.hidden = !on;
  }
  if (active !== name && views[active]) views[active].leave();
  active = name;
  if (views[name]) views[name].enter();
}

/** Shows what a `#play/<id>[@<frame>]`, `#model/<body>` or `#<view>` link names. */
async function followLink(ctx, hash) {
  const body = /^#model\/(.+)$/.exec(hash);
  if (body) {
    switchView("model");
    await views.model.selectBody(decodeURIComponent(body[1]));
    return;
  }
  const m = /^#play\/(\d+)(?:@(\d+))?$/.exec(hash);
  if (m) {
    const id = Number(m[1]);
    if (!ctx.takes.find((t) => t.id === id)) throw new Error(`no take ${id} in the store`);
    switchView("play");
    const frame = Number(m[2] || 0);
    if (Number(document.getElementById("take-select").value) === id) views.play.player.seek(frame);
    else await views.play.loadTake(id, frame);
    return;
  }
  const name = hash.replace(/^#/, "");
  if (views[name]) switchView(name);
}

async function boot() {
  for (const b of document.querySelectorAll("nav button[data-view]")) {
    b.addEventListener("click", () => {
      switchView(b.dataset.view);
      const view = views[b.dataset.view];
      const link = view && view.link ? view.link() : `#${b.dataset.view}`;
      history.replaceState(null, "", link || location.pathname);
    });
  }
  const initial = location.hash; // before the play view writes its own link
  setStatus("loading models and takes…", "busy");
  const [bodies, takes] = await Promise.all([loadBodies(), api.takes()]);
  // Each take is drawn with its own body's model: ctx.bodies.model(ctx.bodies.of(take)).
  const ctx = { bodies, takes: takes.takes || [] };
  for (const [name, e] of bodies.failed) setStatus(`model of body ${name}: ${e.message}`, "error");

  views.play = createPlayView(ctx);
  views.compress = createCompressView(ctx);
  views.search = createSearchView(ctx);
  views.model = createModelView(ctx);
  switchView("play");

  // The model view's leaf list loads alongside the first take (it reports its own errors).
  const modelReady = views.model.init();
  if (!ctx.takes.length) {
    setStatus("the store holds no takes: ingest some, then reload", "error");
  } else {
    // `#play/<take id>[@<frame>]` opens that take at that frame; otherwise the first take.
    const m = /^#play\/(\d+)(?:@(\d+))?$/.exec(initial);
    const linked = m && ctx.takes.find((t) => t.id === Number(m[1]));
    if (m && !linked) setStatus(`no take ${m[1]} in the store; showing the first take`, "error");
    if (linked) await views.play.loadTake(linked.id, Number(m[2] || 0));
    else await views.play.loadTake(ctx.takes[0].id);
  }
  await modelReady;
  // `#model/<body>` opens the model view on that body's model.
  const linkedBody = /^#model\/(.+)$/.exec(initial);
  if (linkedBody) await guarded("link", () => views.model.selectBody(decodeURIComponent(linkedBody[1])));
  document.body.dataset.ready = "1";
  // A link pasted into the address bar (or back/forward) changes only the hash: follow it.
  window.addEventListener("hashchange", () => guarded("link", () => followLink(ctx, location.hash)));
  // Deep link: /#search etc. opens that view once the page is ready.
  const wanted = initial.replace(/^#/, "").replace(/\/.*$/, "");
  if (wanted !== "play" && views[wanted]) {
    switchView(wanted);
    history.replaceState(null, "", views[wanted].link ? views[wanted].link() : initial);
  }
}

// Keyboard, for the active view's player: Space plays/pauses, ←/→ step a frame (Shift: 10),
// Home/End jump to the ends. Ignored while typing in a form field.
document.addEventListener("keydown", (e) => {
  const p = views[active] && views[active].player;
  const t = e.target;
  if (!p || e.ctrlKey || e.metaKey || e.altKey) return;
  if (t instanceof HTMLElement && (t.isContentEditable || /^(INPUT|SELECT|TEXTAREA|BUTTON)$/.test(t.tagName))) return;
  const step = e.shiftKey ? 10 : 1;
  switch (e.key) {
    case " ": p.toggle(); break;
    case "ArrowLeft": p.pause(); p.seek(p.frame - step); break;
    case "ArrowRight": p.pause(); p.seek(p.frame + step); break;
    case "Home": p.seek(0); break;
    case "End": p.seek(p.n - 1); break;
    default: return;
  }
  e.preventDefault();
});

// The service sends a strict Content-Security-Policy; anything it blocks is a bug worth seeing.
// Counted on <body data-csp-violations> for the browser test.
document.addEventListener("securitypolicyviolation", (e) => {
  document.body.dataset.cspViolations = String(Number(document.body.dataset.cspViolations || 0) + 1);
  setStatus(`blocked by the page's security policy: ${e.violatedDirective} ${e.blockedURI}`, "error");
});

guarded("startup failed", boot);
