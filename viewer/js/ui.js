// ui.js — the status line and small DOM helpers shared by the views.

const statusEl = () => document.getElementById("status");

// An error stays up for at least ERROR_HOLD_MS: a routine message arriving
// meanwhile (e.g. another view finishing its load) is shown after the hold,
// unless a new action starts ("busy").
const ERROR_HOLD_MS = 5000;
let errorUntil = 0;
let deferred = null;

/** Show a message in #status. kind: "info" | "ok" | "error" | "busy". */
export function setStatus(message, kind = "info") {
  const s = statusEl();
  if (!s) return;
  const now = Date.now();
  // "busy" marks the start of a new user action: it ends the hold.
  if (kind === "busy") { errorUntil = 0; deferred = null; }
  if (kind !== "error" && now < errorUntil) {
    if (!deferred) setTimeout(() => { const d = deferred; deferred = null; if (d) setStatus(d.message, d.kind); }, errorUntil - now + 10);
    deferred = { message, kind };
    return;
  }
  if (kind === "error") {
    errorUntil = now + ERROR_HOLD_MS;
    deferred = null;
    console.warn("[mocapdb]", message);
  }
  s.textContent = message;
  s.dataset.kind = kind;
}

/** Run an async action; on failure show its message in #status (never silent). */
export async function guarded(what, fn) {
  try {
    return await fn();
  } catch (e) {
    setStatus(`${what}: ${e && e.message ? e.message : e}`, "error");
    return undefined;
  }
}

export const $ = (id) => document.getElementById(id);

/** el("li", {class: "hit", dataset: {take: 1}}, "text", child...) */
export function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "dataset") Object.assign(e.dataset, v);
    else if (k === "class") e.className = v;
    // Through the CSSOM: the page's Content-Security-Policy refuses style attributes.
    else if (k === "style") e.style.cssText = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
}

export const mm = (v, digits = 1) => (Number.isFinite(v) ? `${v.toFixed(digits)} mm` : "–");

/** Read a File as an ArrayBuffer. */
export const readFile = (file) => file.arrayBuffer();
