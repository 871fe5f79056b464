// views/search.js — k nearest subsequences by cluster transition signature.
//
// Query = a frame range of a stored take, or an uploaded C3D/BVH file (which
// is imported by POST /v1/import onto the points of the body its labels name,
// then sent as frames). The search runs within the query's body (the take's,
// or the import's), and the answer's `body` is the model the hits are drawn
// with. Picking a hit plays query (gold, left) beside hit (cyan, right).
//
// By default the service re-ranks the index's candidates by DTW and returns
// each hit's warp path (`alignment.path`: [query frame, hit take frame] pairs);
// unticking "re-rank by DTW" asks for the index's ranking alone.
//
// Alignment in space: each segment is moved so its root starts at the origin
// and turned so its initial facing is the same (+X). In time: the clock runs
// over the query's frames; with a warp path the hit frame shown is the path's
// (linear between its points), so the hit speeds up and slows down where the
// match does; without one the hit is sampled at
// hitFrame = round(q · (hitLen − 1)/(queryLen − 1)), i.e. it plays at
// hitLen/queryLen times its own rate, so both segments end together.

import { api, formatOf } from "../api.js";
import { Viewport, COLORS, redrawer } from "../render.js";
import { Player, bindControls } from "../player.js";
import { toPoses, skeletonFor, rootOf, facingOf, alignTransform, minZ } from "../pose.js";
import { $, el, setStatus } from "../ui.js";

const SIDE_GAP_MM = 1200;
const DEFAULT_RANGE = 240;

/** The hit frame (relative to `from`, within 0..len-1) the warp path puts against
 * query frame `q`; linear between the path's points, clamped at its ends. */
export function warpedFrame(path, q, from, len) {
  let hf;
  if (q <= path[0][0]) hf = path[0][1];
  else if (q >= path[path.length - 1][0]) hf = path[path.length - 1][1];
  else {
    let i = 1;
    while (path[i][0] < q) i++;
    const [qa, ha] = path[i - 1], [qb, hb] = path[i];
    hf = qb > qa ? ha + ((q - qa) * (hb - ha)) / (qb - qa) : hb;
  }
  return Math.max(0, Math.min(len - 1, Math.round(hf - from)));
}

const SVG = "http://www.w3.org/2000/svg";
const svgEl = (name, attrs) => {
  const e = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  return e;
};

export function createSearchView(ctx) {
  const { bodies, takes } = ctx;
  const takeSel = $("search-take");
  const fromIn = $("search-from"), toIn = $("search-to"), kIn = $("search-k");
  const fileIn = $("search-file");
  const runBtn = $("search-run");
  const hitsEl = $("hits");
  const sourceEl = $("search-source");
  const canvas = $("search-canvas");
  const refineIn = $("search-refine");
  const warpFig = $("search-warp"), warpPlot = $("search-warp-plot");

  bodies.fillTakeSelect(takeSel, takes);
  if (takes.length) {
    fromIn.value = "0";
    toIn.value = String(Math.min(DEFAULT_RANGE, takes[0].frames));
  }
  kIn.value = "5";

  const redraw = redrawer(draw);
  const vp = new Viewport(canvas, { onChange: redraw });
  const player = new Player({ onFrame: (f) => { sync(f); redraw(); } });
  const sync = bindControls(player, {
    toggle: $("search-play"),
    scrub: $("search-scrub"),
    label: $("search-frame-label"),
    format: (f, n) => `query frame ${f} / ${n}`,
  });

  let query = null; // {name, body, hitBody, fps, labels, frames | take, from, to}
  let hits = [];
  let pair = null; // {q, h, skel, hskel, hit, floorZ, path (warp path or null)}
  // Bumped by every hit load and every search: an in-flight selectHit whose
  // token is no longer current drops its result.
  let pairToken = 0;

  const useFile = () => fileIn.files && fileIn.files[0];
  const describeSource = () => {
    const f = useFile();
    sourceEl.textContent = f
      ? `query: uploaded file ${f.name} (edit the range to search by take again)`
      : "query: frame range of a stored take";
  };
  fileIn.addEventListener("change", describeSource);
  // Editing the range switches the query back to the take range.
  for (const c of [takeSel, fromIn, toIn]) {
    c.addEventListener("input", () => { if (useFile()) { fileIn.value = ""; describeSource(); } });
  }
  takeSel.addEventListener("change", () => {
    const t = takes.find((t) => t.id === Number(takeSel.value));
    if (t && Number(toIn.value) > t.frames) toIn.value = String(t.frames);
  });
  runBtn.addEventListener("click", run);

  async function run() {
    const k = Math.max(1, Math.round(Number(kIn.value) || 5));
    // Blank: the service's default cap, half the query's signature length.
    const maxIn = $("search-max-distance").value.trim();
    const maxDistance = maxIn === "" ? undefined : Math.max(0, Math.round(Number(maxIn)));
    runBtn.disabled = true;
    player.pause();
    ++pairToken; // cancel a hit load still in flight
    delete canvas.dataset.pair; // readiness signal: set again once a hit of this search plays
    try {
      // The new query becomes `query` only together with its hits (below), so a
      // hit of the previous search clicked meanwhile still plays beside its own query.
      let qy, body;
      const file = useFile();
      if (file) {
        setStatus(`importing ${file.name}…`, "busy");
        const imp = await api.import(await file.arrayBuffer(), formatOf(file.name));
        const impBody = imp.body || bodies.default;
        qy = { name: file.name, body: impBody, fps: imp.fps, labels: imp.labels, frames: imp.frames };
        body = { frames: { labels: imp.labels, fps: imp.fps, frames: imp.frames }, k, max_distance: maxDistance, body: impBody };
      } else {
        const take = Number(takeSel.value);
        const from = Math.round(Number(fromIn.value)), to = Math.round(Number(toIn.value));
        const meta = takes.find((t) => t.id === take);
        if (!meta) throw new Error("choose a take");
        if (!(from >= 0 && to > from)) throw new Error(`bad frame range ${fromIn.value}..${toIn.value}: need 0 ≤ from < to`);
        if (to > meta.frames) throw new Error(`take ${meta.name} has only ${meta.frames} frames`);
        qy = { name: `${meta.name} [${from}–${to})`, body: bodies.of(meta), take, from, to };
        body = { take, from, to, k, max_distance: maxDistance, body: qy.body };
      }
      // Refined: hits ranked by DTW cost, each with its warp path. Index only: ranked by
      // edit distance over the signatures, aligned by their ends.
      const refined = refineIn.checked;
      body.refine = refined;
      if (refined) body.align = true;
      setStatus("searching…", "busy");
      const t0 = performance.now();
      const r = await api.search(body);
      const ms = performance.now() - t0;
      qy.hitBody = r.body || qy.body; // the body searched: the hits' takes are of it
      query = qy;
      hits = r.hits || [];
      hitsEl.dataset.ranking = refined ? "dtw" : "index";
      const sig = r.query_signature || [];
      $("query-info").textContent =
        `query ${query.name}${bodies.several ? ` (body ${query.hitBody})` : ""}: ${r.query_frames ?? "?"} frames, signature length ${sig.length}` +
        (sig.length ? ` [${sig.slice(0, 12).join(" ")}${sig.length > 12 ? " …" : ""}]` : "");
      $("query-info").dataset.signatureLength = String(sig.length);
      renderHits();
      // Search is thresholded: fewer than k hits means no other subsequence is that close.
      if (hits.length < k) {
        const cap = maxDistance ?? Math.floor(sig.length / 2);
        hitsEl.append(el("li", { class: "muted small", id: "hits-note" },
          `${hits.length} of k = ${k}: no other take (one hit per take) has a subsequence within edit distance ${cap}` +
          (maxDistance === undefined ? " (half the query's signature); raise the max edit distance to see more distant matches" : "")));
      }
      setStatus(`${hits.length} hit${hits.length === 1 ? "" : "s"} in ${ms.toFixed(0)} ms`, "ok");
      if (hits.length) await selectHit(0);
      else { pair = null; warpFig.hidden = true; $("search-empty").hidden = false; redraw(); }
    } catch (e) {
      setStatus(`search: ${e.message}`, "error");
    } finally {
      runBtn.disabled = false;
    }
  }

  function renderHits() {
    hitsEl.replaceChildren(
      ...hits.map((h, i) =>
        el(
          "li",
          {
            class: "hit",
            dataset: {
              take: h.take, from: h.from, to: h.to, distance: h.distance, cost: h.cost, index: i,
              ...(h.dtw_cost !== undefined ? { dtwCost: h.dtw_cost } : {}),
              ...(h.alignment ? { speed: h.alignment.speed_ratio } : {}),
            },
            title: "play the query beside this hit",
            onclick: () => selectHit(i),
          },
          el("span", { class: "name" }, `${i + 1}. ${h.name}`),
          el("button", { type: "button", "aria-label": `play hit ${i + 1}` }, "▶ play"),
          el(
            "span",
            { class: "meta" },
            (h.dtw_cost !== undefined
              ? `frames ${h.from}–${h.to} · DTW ${Number(h.dtw_cost).toFixed(1)}` +
                (h.alignment ? ` · speed ×${Number(h.alignment.speed_ratio).toFixed(2)}` : "") +
                ` · distance ${h.distance}`
              : `frames ${h.from}–${h.to} · distance ${h.distance} · cost ${Number(h.cost).toFixed(2)}` +
                (h.dtw_cost === undefined && hitsEl.dataset.ranking === "dtw" ? " · not refined (budget)" : "")) +
              (h.level !== undefined ? ` · ${h.level}` : "")
          )
        )
      )
    );
    if (!hits.length) hitsEl.append(el("li", { class: "muted small" }, "no hits"));
  }

  async function selectHit(i) {
    const my = ++pairToken;
    // The query this hit belongs to: `query` may be replaced by a new search
    // while the frames below load.
    const qy = query;
    const h = hits[i];
    hitsEl.querySelectorAll(".hit").forEach((li, j) => li.classList.toggle("selected", j === i));
    player.pause();
    try {
      setStatus(`loading hit ${h.name} ${h.from}–${h.to}…`, "busy");
      if (!qy.frames) {
        const q = await api.frames(qy.take, qy.from, qy.to);
        // Cached on qy itself, so this is right even if superseded meanwhile.
        qy.frames = q.frames; qy.labels = q.labels; qy.fps = q.fps;
        if (my !== pairToken) return;
      }
      const hf = await api.frames(h.take, h.from, h.to);
      if (my !== pairToken) return;
      const skel = skeletonFor(bodies.model(qy.body), qy.labels);
      const hskel = skeletonFor(bodies.model(qy.hitBody), hf.labels);
      const qp = toPoses(qy.frames), hp = toPoses(hf.frames);
      const q0 = qp.find(Boolean), h0 = hp.find(Boolean);
      const alignQ = alignTransform(rootOf(q0, skel), facingOf(q0, skel), 0);
      const alignH = alignTransform(rootOf(h0, hskel), facingOf(h0, hskel), 0);
      pair = { q: qp.map(alignQ), h: hp.map(alignH), skel, hskel, hit: h };
      pair.floorZ = minZ([...pair.q.filter((_, k) => k % 10 === 0), ...pair.h.filter((_, k) => k % 10 === 0)]) - 15;
      const qn = pair.q.length, hn = pair.h.length;
      const path = h.alignment && h.alignment.path && h.alignment.path.length ? h.alignment.path : null;
      pair.path = path;
      const rate = path ? Number(h.alignment.speed_ratio) : qn ? hn / qn : 1;
      $("search-ratio").textContent = path
        ? `hit ${hn} frames vs query ${qn}: timed by the warp path (×${rate.toFixed(2)} over the whole match)`
        : `hit ${hn} frames vs query ${qn}: hit plays at ×${rate.toFixed(2)} so both end together`;
      $("search-ratio").dataset.ratio = rate.toFixed(3);
      $("search-ratio").dataset.timing = path ? "warp" : "ends";
      drawWarp(qn, hn);
      $("search-empty").hidden = true;
      vp.follow(0, 0, pair.floorZ + 900);
      vp.frontView(0, { dist: 4600, pitch: 0.22 }); // both aligned to face heading 0
      player.load(qn, qy.fps || 120);
      player.play();
      // Draw now (not on the next animation frame) so the readiness signal
      // below, waited for by the browser test, holds when set.
      draw();
      canvas.dataset.pair = `${h.take}:${h.from}-${h.to}`;
      canvas.dataset.body = qy.hitBody;
      setStatus(`query ${qy.name} vs hit ${h.name} ${h.from}–${h.to} (distance ${h.distance})`, "ok");
    } catch (e) {
      if (my !== pairToken) return; // superseded: the newer load owns #status
      setStatus(`hit ${h.name}: ${e.message}`, "error");
    }
  }

  function draw() {
    if (!pair) return vp.draw({ figures: [] });
    const f = player.frame, qn = pair.q.length, hn = pair.h.length;
    const hf = pair.path
      ? warpedFrame(pair.path, f, pair.hit.from, hn)
      : qn > 1 ? Math.round((f * (hn - 1)) / (qn - 1)) : 0;
    canvas.dataset.queryFrame = String(f);
    canvas.dataset.hitFrame = String(pair.hit.from + hf);
    moveWarpCursor(f, qn);
    const qa = pair.q[f], ha = pair.h[Math.min(hn - 1, hf)];
    // Follow the midpoint of the two (aligned) roots.
    const rq = rootOf(qa, pair.skel), rh = rootOf(ha, pair.hskel);
    const pts = [rq, rh].filter(Boolean);
    if (pts.length) vp.follow(pts.reduce((s, p) => s + p[0], 0) / pts.length, pts.reduce((s, p) => s + p[1], 0) / pts.length);
    const r = vp.horizontalRight(), g = SIDE_GAP_MM / 2;
    vp.draw({
      floorZ: pair.floorZ,
      caption: `query frame ${f} ↔ hit frame ${pair.hit.from + hf}`,
      figures: [
        { pose: qa, skel: pair.skel, color: COLORS.actual, offset: [-r[0] * g, -r[1] * g, 0], label: "query" },
        { pose: ha, skel: pair.hskel, color: COLORS.estimate, offset: [r[0] * g, r[1] * g, 0], label: `${pair.hit.name}` },
      ],
    });
  }

  // The warp path as a plot: query frame across, hit frame up, the diagonal (constant
  // speed, ends together) dashed; a vertical line follows the clock.
  function drawWarp(qn, hn) {
    warpPlot.replaceChildren();
    const path = pair && pair.path;
    if (!path || qn < 2 || hn < 2) {
      warpFig.hidden = true;
      return;
    }
    const x = (q) => (100 * q) / (qn - 1);
    const y = (h) => 100 - (100 * (h - pair.hit.from)) / (hn - 1);
    warpPlot.append(
      svgEl("line", { class: "diag", x1: 0, y1: 100, x2: 100, y2: 0 }),
      svgEl("polyline", { class: "path", points: path.map(([q, h]) => `${x(q).toFixed(2)},${y(h).toFixed(2)}`).join(" ") }),
      svgEl("line", { class: "now", id: "search-warp-now", x1: 0, y1: 0, x2: 0, y2: 100 })
    );
    $("search-warp-caption").textContent =
      `warp path, ${path.length} points: query frames ${0}–${qn - 1} across, hit frames ${pair.hit.from}–${pair.hit.from + hn - 1} up (dashed: constant speed)`;
    warpFig.dataset.points = String(path.length);
    warpFig.hidden = false;
  }

  function moveWarpCursor(f, qn) {
    const now = document.getElementById("search-warp-now");
    if (!now || qn < 2) return;
    const x = ((100 * f) / (qn - 1)).toFixed(2);
    now.setAttribute("x1", x);
    now.setAttribute("x2", x);
  }

  return {
    player,
    enter() { redraw(); },
    leave() { player.pause(); },
  };
}
