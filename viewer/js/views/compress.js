// views/compress.js — upload a C3D/BVH file, compress it with the model at a
// tolerance, and play the original (gold) beside the decoded motion (cyan),
// with a per-frame error chart against the tolerance line. The service reads the
// file with the body its labels name; the answer's `body` picks the model drawn.

import { api, formatOf } from "../api.js";
import { Viewport, COLORS, redrawer } from "../render.js";
import { Player, bindControls } from "../player.js";
import { toPoses, skeletonFor, rootOf, facingOf, minZ } from "../pose.js";
import { $, setStatus, mm } from "../ui.js";

const SIDE_GAP_MM = 1100;
const MIN_TOLERANCE_MM = 0.01; // the server refuses less

export function createCompressView(ctx) {
  const { bodies } = ctx;
  const fileInput = $("compress-file");
  const tolInput = $("compress-tolerance");
  const runBtn = $("compress-run");
  const chart = $("compress-chart");
  const frameErr = $("compress-frame-error");
  const canvas = $("compress-canvas");
  tolInput.value = String(bodies.model().tolerance_mm ?? 10);
  // The server refuses more than the body's model's tolerance (which body: the file's labels).
  const maxTol = bodies.maxTolerance();
  if (maxTol) tolInput.max = String(maxTol);

  const redraw = redrawer(draw);
  const vp = new Viewport(canvas, { onChange: redraw });
  const player = new Player({ onFrame: showFrame });
  const sync = bindControls(player, {
    toggle: $("compress-play"),
    scrub: $("compress-scrub"),
    label: $("compress-frame-label"),
  });
  let data = null;
  // The chart without its playhead, rendered once per result and size (see
  // renderChart); every displayed frame only blits it and adds the playhead.
  let chartCache = null;
  if (typeof ResizeObserver !== "undefined") {
    new ResizeObserver(() => { chartCache = null; drawChart(); }).observe(chart);
  }

  const stat = (name, text) => {
    const e = document.querySelector(`#compress-stats [data-stat="${name}"]`);
    if (e) e.textContent = text;
  };

  runBtn.addEventListener("click", run);
  fileInput.addEventListener("change", () => {
    const f = fileInput.files[0];
    if (f) setStatus(`${f.name} selected (${(f.size / 1024).toFixed(0)} kB): press Compress`, "info");
  });

  async function run() {
    const file = fileInput.files[0];
    if (!file) return setStatus("compress: choose a C3D or BVH file first", "error");
    const raw = tolInput.value.trim();
    const tol = Number(raw);
    if (raw === "" || !Number.isFinite(tol)) return setStatus("compress: tolerance must be a number of mm", "error");
    if (tol < MIN_TOLERANCE_MM) {
      return setStatus(`compress: tolerance ${raw} mm is below the minimum of ${MIN_TOLERANCE_MM} mm`, "error");
    }
    runBtn.disabled = true;
    player.pause();
    delete canvas.dataset.loaded; // readiness signal: set again once this run's result is drawn
    setStatus(`compressing ${file.name} at ${tol} mm…`, "busy");
    try {
      const bytes = await file.arrayBuffer();
      const r = await api.compress(bytes, tol, formatOf(file.name));
      const orig = toPoses(r.original), dec = toPoses(r.decoded);
      const body = r.body || bodies.default;
      const skel = skeletonFor(bodies.model(body), r.labels);
      const sample = orig.filter((_, i) => i % 10 === 0);
      data = { r, body, name: file.name, orig, dec, skel, n: orig.length, tol: r.tolerance_mm ?? tol, floorZ: minZ(sample) - 15 };
      stat("body", body);
      stat("ratio", `${Number(r.ratio).toFixed(1)}×`);
      stat("max-error", mm(r.max_error_mm, 2));
      stat("rms-error", mm(r.rms_error_mm, 2));
      stat("bytes", `${r.compressed_bytes} B / ${r.raw_bytes} B`);
      stat("frames", `${r.frames ?? orig.length} @ ${r.fps} fps`);
      $("compress-empty").hidden = true;
      const p0 = orig.find(Boolean);
      const root0 = rootOf(p0, skel);
      if (root0) vp.follow(root0[0], root0[1], data.floorZ + 900);
      vp.frontView(facingOf(p0, skel), { dist: 4600, pitch: 0.22 });
      chartCache = null;
      player.load(data.n, r.fps); // draws the chart (showFrame)
      // Draw the first frame now rather than on the next animation frame, so
      // the readiness signal below (waited for by the browser test) holds when set.
      draw();
      canvas.dataset.loaded = "1";
      canvas.dataset.body = body;
      setStatus(
        `${file.name}: ${data.n} frames, ratio ${Number(r.ratio).toFixed(1)}×, max error ${mm(r.max_error_mm, 2)}`,
        "ok"
      );
    } catch (e) {
      setStatus(`compress ${file.name}: ${e.message}`, "error");
    } finally {
      runBtn.disabled = false;
    }
  }

  function showFrame(f) {
    sync(f);
    if (!data) return;
    const e = data.r.frame_error_mm ? data.r.frame_error_mm[f] : NaN;
    frameErr.textContent = mm(e, 2);
    if (Number.isFinite(e)) frameErr.dataset.errorMm = e.toFixed(2);
    else delete frameErr.dataset.errorMm;
    frameErr.classList.toggle("over", Number.isFinite(e) && e > data.tol);
    redraw();
    drawChart();
  }

  function draw() {
    if (!data) return vp.draw({ figures: [] });
    const f = player.frame;
    const a = data.orig[f], d = data.dec[f];
    const root = rootOf(a, data.skel) || rootOf(d, data.skel);
    if (root) vp.follow(root[0], root[1]);
    const r = vp.horizontalRight(), h = SIDE_GAP_MM / 2;
    vp.draw({
      floorZ: data.floorZ,
      caption: `${data.name}${bodies.several ? ` · ${data.body}` : ""} · tolerance ${data.tol} mm`,
      figures: [
        { pose: a, skel: data.skel, color: COLORS.actual, offset: [-r[0] * h, -r[1] * h, 0], label: "original" },
        { pose: d, skel: data.skel, color: COLORS.estimate, offset: [r[0] * h, r[1] * h, 0], label: "decoded" },
      ],
    });
  }

  // Per-frame max marker error with the tolerance line, without the playhead,
  // into an offscreen canvas of the chart's device-pixel size. Returns the
  // cache entry, or null while the chart has no size (its view is hidden).
  function renderChart() {
    const dpr = window.devicePixelRatio || 1;
    const w = chart.clientWidth, h = chart.clientHeight;
    if (!w || !h) return null;
    const off = document.createElement("canvas");
    off.width = Math.round(w * dpr);
    off.height = Math.round(h * dpr);
    const g = off.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.font = "11px system-ui, sans-serif";
    const cache = { canvas: off, data, dpr, w, h, X: null };
    if (!data || !data.r.frame_error_mm) {
      g.fillStyle = "#5d6877";
      g.fillText("per-frame RMS error (mm) appears here", 10, h / 2 + 4);
      return cache;
    }
    const err = data.r.frame_error_mm, n = err.length;
    // A loop, not Math.max(...err): spreading a long take's errors exceeds the
    // engine's argument limit (RangeError).
    let peak = data.tol * 1.5;
    for (let i = 0; i < n; i++) if (Number.isFinite(err[i]) && err[i] > peak) peak = err[i];
    const top = peak * 1.08;
    const pad = 6;
    const X = (i) => (n > 1 ? (i / (n - 1)) * w : 0);
    const Y = (v) => h - pad - (v / top) * (h - 2 * pad);
    g.beginPath();
    g.moveTo(0, Y(0));
    err.forEach((v, i) => g.lineTo(X(i), Y(Number.isFinite(v) ? v : 0)));
    g.lineTo(w, Y(0));
    g.closePath();
    g.fillStyle = "rgba(34,211,238,0.18)";
    g.fill();
    g.beginPath();
    err.forEach((v, i) => (i ? g.lineTo(X(i), Y(v || 0)) : g.moveTo(X(i), Y(v || 0))));
    g.strokeStyle = COLORS.estimate;
    g.lineWidth = 1.2;
    g.stroke();
    g.setLineDash([5, 4]);
    g.strokeStyle = "#f87171";
    g.beginPath();
    g.moveTo(0, Y(data.tol));
    g.lineTo(w, Y(data.tol));
    g.stroke();
    g.setLineDash([]);
    g.fillStyle = "#f87171";
    g.fillText(`tolerance ${data.tol} mm`, 8, Y(data.tol) - 4);
    cache.X = X;
    return cache;
  }

  // Show the cached chart plus the playhead; re-render the cache only for a
  // new result or size (or device pixel ratio).
  function drawChart() {
    const dpr = window.devicePixelRatio || 1;
    if (!chartCache || chartCache.data !== data || chartCache.dpr !== dpr) chartCache = renderChart();
    if (!chartCache) return;
    const { canvas: off, h, X } = chartCache;
    // Resizing the backing store clears it, so only do it when the size changed.
    if (chart.width !== off.width || chart.height !== off.height) {
      chart.width = off.width;
      chart.height = off.height;
    }
    const g = chart.getContext("2d");
    g.setTransform(1, 0, 0, 1, 0, 0);
    g.clearRect(0, 0, chart.width, chart.height);
    g.drawImage(off, 0, 0);
    if (!X) return;
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    const x = X(player.frame);
    g.fillStyle = "#fff";
    g.fillRect(x - 1, 0, 2, h);
  }
  const seekChart = (e) => {
    if (!data) return;
    const r = chart.getBoundingClientRect();
    player.seek(((e.clientX - r.left) / r.width) * (data.n - 1));
  };
  let down = false;
  chart.addEventListener("pointerdown", (e) => { down = true; chart.setPointerCapture(e.pointerId); seekChart(e); });
  chart.addEventListener("pointermove", (e) => down && seekChart(e));
  chart.addEventListener("pointerup", () => (down = false));

  return {
    player,
    enter() { redraw(); drawChart(); },
    leave() { player.pause(); },
  };
}
