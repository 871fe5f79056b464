// views/play.js — a stored take: actual pose (gold) vs the model's estimate
// from the principal markers (cyan), RMS meter, leaf label and a timeline
// with a tick at every cluster transition (the paper's Figure 2). Each take is
// drawn and estimated with its own body's model.

import { api } from "../api.js";
import { Viewport, COLORS, redrawer } from "../render.js";
import { Player, bindControls } from "../player.js";
import { toPoses, skeletonFor, rootOf, facingOf, rmsError, minZ } from "../pose.js";
import { $, el, setStatus, guarded } from "../ui.js";

const FULL_SCALE_MM = 50; // RMS meter full scale, per marker (paper Fig. 2)
const SIDE_GAP_MM = 1100; // separation of the two figures in side-by-side mode

export function createPlayView(ctx) {
  const { bodies } = ctx;
  const select = $("take-select");
  const rmsValue = $("rms-value");
  const meterFill = document.querySelector("#rms-meter .meter-fill");
  const timeline = $("timeline");
  const playhead = timeline.querySelector(".playhead");
  const leafLabel = $("leaf-label");
  const mode = $("overlay-mode");
  const showActual = $("show-actual");
  const showEstimate = $("show-estimate");
  const canvas = $("play-canvas");

  // The meter's tolerance mark: the shown take's model's (the default body's until one is shown).
  let tol = 10;
  const setTolerance = (model) => {
    tol = model.tolerance_mm || 10;
    document.querySelector("#rms-meter .meter-tol").style.left = `${Math.min(100, (tol / FULL_SCALE_MM) * 100)}%`;
  };
  setTolerance(bodies.model());

  const redraw = redrawer(draw);
  const vp = new Viewport(canvas, { onChange: redraw });
  const player = new Player({ onFrame: showFrame });
  const sync = bindControls(player, {
    toggle: $("play-toggle"),
    scrub: $("scrub"),
    speed: $("speed"),
    label: $("frame-label"),
  });

  /** The loaded take: poses, estimate, per-frame RMS, signature runs. */
  let take = null;
  let loadToken = 0;

  bodies.fillTakeSelect(select, ctx.takes);
  // A failed load is shown in #status; loadTake puts the select back on the
  // take still displayed.
  select.addEventListener("change", () => {
    const id = Number(select.value);
    const meta = ctx.takes.find((t) => t.id === id);
    guarded(`take ${meta ? meta.name : id}`, async () => {
      await loadTake(id);
      updateLink();
    });
  });
  for (const c of [mode, showActual, showEstimate]) c.addEventListener("change", redraw);

  // Timeline: click or drag to scrub.
  let scrubbing = false;
  const seekAt = (e) => {
    if (!take) return;
    const r = timeline.getBoundingClientRect();
    const u = Math.min(1, Math.max(0, (e.clientX - r.left) / r.width));
    player.seek(Math.min(take.n - 1, Math.floor(u * take.n)));
  };
  timeline.addEventListener("pointerdown", (e) => {
    scrubbing = true;
    timeline.setPointerCapture(e.pointerId);
    seekAt(e);
  });
  timeline.addEventListener("pointermove", (e) => scrubbing && seekAt(e));
  timeline.addEventListener("pointerup", () => (scrubbing = false));
  timeline.addEventListener("pointercancel", () => (scrubbing = false));

  /**
   * Load take `id` and show its first frame. Resolves false if a newer load
   * superseded this one. On failure the select goes back to the take still
   * displayed and the error is rethrown (callers show it).
   */
  async function loadTake(id) {
    const my = ++loadToken;
    const meta = ctx.takes.find((t) => t.id === id);
    player.pause();
    select.value = String(id);
    setStatus(`loading take ${meta ? meta.name : id}…`, "busy");
    try {
      return await fetchAndShow(id, my);
    } catch (e) {
      // A superseded load's failure is moot: the newer load owns #status and the select.
      if (my !== loadToken) return false;
      // take is still the previously shown one (or null: the select goes blank).
      select.value = take ? String(take.id) : "";
      throw e;
    }
  }

  /** The body of loadTake; `my` is its load token. */
  async function fetchAndShow(id, my) {
    const meta = ctx.takes.find((t) => t.id === id);
    const body = bodies.of(meta);
    const model = bodies.model(body); // the take's body's: its bones, principal and root markers
    const sigP = api.signature(id, "leaf").catch((e) => ({ failed: e }));
    // Long takes arrive in ranges (progress in the status line; a newer load stops the rest).
    const fr = await api.allFrames(id, meta ? meta.frames : 0, 2000, (done, total) => {
      if (my !== loadToken) return false;
      setStatus(`loading take ${meta.name}: ${done} / ${total} frames…`, "busy");
    });
    if (my !== loadToken) return false;
    const actual = toPoses(fr.frames);
    const skel = skeletonFor(model, fr.labels);

    // Estimate from the principal + root markers only (what a reduced-marker
    // capture would deliver); the server completes the other markers.
    const sub = [...new Set([...model.principal_markers, ...model.root_markers])].filter((l) =>
      fr.labels.includes(l)
    );
    const subIdx = sub.map((l) => fr.labels.indexOf(l));
    const input = fr.frames.map((f) => subIdx.flatMap((i) => [f[3 * i], f[3 * i + 1], f[3 * i + 2]]));
    let est = null, estLeaf = [], estError = null;
    try {
      const r = await api.estimate(sub, fr.fps, input, { body });
      est = reorder(r.labels, fr.labels, r.frames.map((f) => f.pose));
      estLeaf = r.frames.map((f) => f.leaf);
    } catch (e) {
      estError = e;
    }
    const sig = await sigP;
    if (my !== loadToken) return false;

    const n = actual.length;
    const rms = new Float32Array(n);
    for (let i = 0; i < n; i++) rms[i] = est ? rmsError(actual[i], est[i]) : NaN;

    // Cluster transitions: the stored signature's (none, and an error shown, if it failed).
    const runs = sig.failed ? [] : sig.runs;
    const transitions = sig.failed ? [] : sig.transitions;

    const sample = actual.filter((_, i) => i % 10 === 0);
    const floorZ = minZ(sample) - 15;
    take = { id, body, name: fr.name, fps: fr.fps, n, labels: fr.labels, skel, actual, est, estLeaf, rms, runs, transitions, floorZ };

    // Timeline ticks at the transition frames.
    timeline.querySelectorAll(".tick").forEach((t) => t.remove());
    const frag = document.createDocumentFragment();
    for (const t of transitions) {
      frag.append(el("div", { class: "tick", style: `left:${(t / n) * 100}%`, dataset: { frame: t } }));
    }
    timeline.append(frag);

    const valid = Array.from(rms).filter(Number.isFinite);
    const meanRms = valid.length ? valid.reduce((a, b) => a + b, 0) / valid.length : NaN;
    $("take-info").textContent =
      (bodies.several ? `body ${body} · ` : "") +
      `${fr.fps} fps · ${n} frames · ${transitions.length} transitions · ` +
      `${sub.length} markers sent to the model` +
      (Number.isFinite(meanRms) ? ` · mean RMS ${meanRms.toFixed(1)} mm` : "");

    const p0 = actual.find(Boolean);
    const root0 = rootOf(p0, skel);
    if (root0) vp.follow(root0[0], root0[1], floorZ + 900);
    vp.frontView(facingOf(p0, skel), { dist: 3600, pitch: 0.2 });
    setTolerance(model);
    player.load(n, fr.fps);
    // Draw the first frame now rather than on the next animation frame, so the
    // readiness signal below (waited for by the browser test) holds when set.
    draw();
    canvas.dataset.take = String(id);
    canvas.dataset.body = body;

    if (estError) setStatus(`estimate failed for ${fr.name}: ${estError.message}`, "error");
    else if (sig.failed) setStatus(`signature of ${fr.name}: ${sig.failed.message}`, "error");
    else setStatus(`${fr.name}: ${n} frames, ${transitions.length} cluster transitions`, "ok");
    return true;
  }

  function showFrame(f) {
    sync(f);
    if (!take) return;
    const e = take.rms[f];
    if (Number.isFinite(e)) {
      const v = e.toFixed(1);
      rmsValue.textContent = `${v} mm`;
      rmsValue.dataset.rmsMm = v;
      meterFill.style.width = `${Math.min(1, e / FULL_SCALE_MM) * 100}%`;
      meterFill.className = "meter-fill" + (e > 2 * tol ? " bad" : e > tol ? " warn" : "");
      $("rms-meter").setAttribute("aria-valuenow", v);
    } else {
      rmsValue.textContent = "–";
      delete rmsValue.dataset.rmsMm;
      meterFill.style.width = "0";
      $("rms-meter").removeAttribute("aria-valuenow");
    }
    const leaf = leafAt(take.runs, f) ?? take.estLeaf[f] ?? null;
    leafLabel.textContent = `leaf ${leaf ?? "–"}`;
    if (leaf === null) delete leafLabel.dataset.leaf;
    else leafLabel.dataset.leaf = String(leaf);
    const estL = take.estLeaf[f];
    leafLabel.title =
      `cluster (leaf) of frame ${f}` +
      (estL !== undefined && estL !== leaf ? `; the estimate classified it as leaf ${estL ?? "none"}` : "");
    playhead.style.left = `${(f / take.n) * 100}%`;
    redraw();
  }

  function draw() {
    if (!take) return vp.draw({ figures: [] });
    const f = player.frame;
    const a = take.actual[f], e = take.est ? take.est[f] : null;
    const root = rootOf(a, take.skel) || rootOf(e, take.skel);
    if (root) vp.follow(root[0], root[1]); // follow horizontally; height stays fixed
    const side = mode.value === "side-by-side";
    const r = vp.horizontalRight();
    const off = (s) => (side ? [r[0] * s * SIDE_GAP_MM / 2, r[1] * s * SIDE_GAP_MM / 2, 0] : [0, 0, 0]);
    const figures = [];
    if (showActual.checked) figures.push({ pose: a, skel: take.skel, color: COLORS.actual, offset: off(-1), label: side ? "actual" : null });
    if (showEstimate.checked && e) figures.push({ pose: e, skel: take.skel, color: COLORS.estimate, offset: off(1), label: side ? "estimate" : null, alpha: side ? 1 : 0.9 });
    vp.draw({ floorZ: take.floorZ, figures, caption: `${take.name} · ${take.fps} fps` });
  }

  /** `#play/<take id>` (and `@<frame>` when not at the start): a link to what is shown. */
  const link = () => (take ? `#play/${take.id}${player.frame ? `@${player.frame}` : ""}` : "");
  // Keep the address bar on what is shown while this view is active, so it can be shared.
  const updateLink = () => {
    if (take && !$("view-play").hidden) history.replaceState(null, "", link());
  };
  player.onState = ((prev) => (playing) => { prev(playing); if (!playing) updateLink(); })(player.onState);

  return {
    player,
    link,
    updateLink,
    async loadTake(id, frame = 0) {
      const shown = await loadTake(id);
      if (shown !== false && frame > 0) player.seek(frame);
      updateLink();
      return shown;
    },
    enter() { redraw(); },
    leave() { player.pause(); },
  };
}

/** Map poses given in `from` label order onto `to` label order (missing → NaN). */
function reorder(from, to, poses) {
  const out = toPoses(poses); // undecided frames stay null
  const same = !from || (from.length === to.length && from.every((l, i) => l === to[i]));
  if (same) return out;
  const idx = to.map((l) => from.indexOf(l));
  return out.map((p) => {
    if (!p) return null;
    const q = new Float32Array(3 * to.length).fill(NaN);
    idx.forEach((j, i) => { if (j >= 0) q.set(p.subarray(3 * j, 3 * j + 3), 3 * i); });
    return q;
  });
}

/** Symbol of the run containing frame f (binary search), or undefined. */
function leafAt(runs, f) {
  let lo = 0, hi = runs.length - 1;
  while (lo <= hi) {
    const m = (lo + hi) >> 1;
    if (f < runs[m].from) hi = m - 1;
    else if (f >= runs[m].to) lo = m + 1;
    else return runs[m].symbol;
  }
  return undefined;
}
