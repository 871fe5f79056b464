// views/model.js — the trained model: summary, principal markers, leaves, and
// an animation of a leaf's mean pose moving along its axes of variation
// (the paper's Figure 1):
//     pose(t) = mean + sin(2π t / 2 s) · 2 · stddev_mm[a] · axes[a]
// Leaf poses are in the model's LOCAL frame (root at the origin, Z up), so the
// camera looks at the origin rather than following anything.

import { api } from "../api.js";
import { Viewport, COLORS, redrawer } from "../render.js";
import { toPose, skeletonFor, facingOf, minZ } from "../pose.js";
import { $, el, setStatus } from "../ui.js";

const PERIOD_S = 2;

export function createModelView(ctx) {
  const { model } = ctx;
  const axisSel = $("model-axis");
  const axisLabel = $("model-axis-label");
  const leafList = $("leaf-list");
  const redraw = redrawer(draw);
  const vp = new Viewport($("model-canvas"), { onChange: redraw, dist: 3600 });

  let leaf = null; // {id, mean, axes, sd, skel, floorZ}
  let active = false;
  let raf = 0, t0 = performance.now();
  let leafToken = 0;

  // ── summary ──
  const t = model.trained_on || {};
  const rows = [
    ["markers", model.markers.length],
    ["principal markers", model.principal_markers.length],
    ["root markers", (model.root_markers || []).join(" ")],
    ["leaves", model.leaves],
    ["depth", model.depth],
    ["tolerance", `${model.tolerance_mm} mm`],
    ["dim (d)", model.dim],
    ["trained on", `${t.takes ?? "?"} takes, ${t.frames ?? "?"} frames`],
  ];
  $("model-summary").replaceChildren(
    ...rows.flatMap(([k, v]) => [el("dt", {}, k), el("dd", { dataset: { stat: k.split(" ")[0] } }, v)])
  );
  if (t.names && t.names.length) {
    $("model-summary").append(el("dt", {}, "takes"), el("dd", { class: "small" }, t.names.join(", ")));
  }
  const roots = new Set(model.root_markers || []);
  $("principal-list").replaceChildren(...model.principal_markers.map((m) => el("li", { class: roots.has(m) ? "root" : "" }, m)));
  setAxisOptions(model.dim);
  axisSel.value = "all";
  axisSel.addEventListener("change", () => { t0 = performance.now(); redraw(); });

  function setAxisOptions(d) {
    const keep = axisSel.value;
    axisSel.replaceChildren(el("option", { value: "all" }, "all (cycle)"));
    for (let a = 0; a < d; a++) axisSel.append(el("option", { value: String(a) }, `axis ${a}`));
    axisSel.value = [...axisSel.options].some((o) => o.value === keep) ? keep : "all";
  }

  async function init() {
    try {
      const r = await api.leaves();
      const leaves = [...(r.leaves || [])].sort((a, b) => b.frames - a.frames || a.id - b.id);
      leafList.replaceChildren(
        ...leaves.map((l) =>
          el(
            "li",
            {
              class: "leaf",
              dataset: { leaf: l.id },
              title: `leaf ${l.id}: ${l.frames} frames, depth ${l.depth}, max error ${Number(l.max_error_mm).toFixed(2)} mm`,
              onclick: () => selectLeaf(l.id),
            },
            el("span", { class: "id" }, `#${l.id}`),
            el("span", { class: "meta" }, `${l.frames} fr · depth ${l.depth} · ${Number(l.max_error_mm).toFixed(1)} mm`)
          )
        )
      );
      if (leaves.length) await selectLeaf(leaves[0].id); // the largest leaf
    } catch (e) {
      leafList.replaceChildren(el("li", { class: "muted small" }, `leaves unavailable: ${e.message}`));
      setStatus(`model leaves: ${e.message}`, "error");
    }
  }

  async function selectLeaf(id) {
    const my = ++leafToken;
    leafList.querySelectorAll(".leaf").forEach((li) => {
      const on = li.dataset.leaf === String(id);
      li.classList.toggle("selected", on);
      li.setAttribute("aria-selected", on ? "true" : "false");
    });
    if (active) setStatus(`loading leaf ${id}…`, "busy");
    try {
      const r = await api.leaf(id);
      if (my !== leafToken) return;
      const mean = toPose(r.mean);
      const axes = (r.axes || []).map(toPose);
      const sd = r.stddev_mm || [];
      const skel = skeletonFor(model, r.labels || model.markers);
      // Floor under the lowest point any ±2σ excursion reaches, so it stays put.
      const extremes = [mean];
      axes.forEach((ax, a) => [-2, 2].forEach((s) => extremes.push(mean.map((m, i) => m + s * sd[a] * ax[i]))));
      const zs = [...mean].filter((_, i) => i % 3 === 2 && Number.isFinite(mean[i]));
      const floorZ = minZ(extremes) - 10;
      const midZ = zs.length ? (Math.min(...zs) + Math.max(...zs)) / 2 : 0;
      leaf = { id: r.id ?? id, mean, axes, sd, skel, floorZ, r };
      setAxisOptions(axes.length);
      vp.follow(0, 0, midZ);
      vp.frontView(facingOf(mean, skel) ?? 0, { dist: 3600, pitch: 0.18 });
      t0 = performance.now();
      redraw();
      if (active) setStatus(`leaf ${leaf.id}: ${r.frames} frames, depth ${r.depth}, max error ${Number(r.max_error_mm).toFixed(1)} mm`, "ok");
    } catch (e) {
      setStatus(`leaf ${id}: ${e.message}`, "error");
    }
  }

  function draw() {
    if (!leaf) return vp.draw({ figures: [] });
    const d = leaf.axes.length;
    const t = (performance.now() - t0) / 1000;
    const sel = axisSel.value;
    const a = sel === "all" ? Math.floor(t / PERIOD_S) % Math.max(1, d) : Number(sel);
    const figures = [{ pose: leaf.mean, skel: leaf.skel, color: COLORS.ghost, alpha: 0.45, ghost: true }];
    let caption = `leaf ${leaf.id} · mean pose`;
    if (d && leaf.axes[a]) {
      const w = Math.sin((2 * Math.PI * t) / PERIOD_S) * 2 * (leaf.sd[a] || 0);
      const ax = leaf.axes[a];
      const pose = leaf.mean.map((m, i) => m + w * ax[i]);
      figures.push({ pose, skel: leaf.skel, color: COLORS.actual });
      caption = `leaf ${leaf.id} · axis ${a} (of ${d}) · mean ± 2σ`;
      axisLabel.textContent = `axis ${a} (0–${d - 1}) · σ = ${(leaf.sd[a] || 0).toFixed(1)} mm · now ${w >= 0 ? "+" : ""}${w.toFixed(1)} mm`;
    } else {
      axisLabel.textContent = "this leaf has no axes";
    }
    vp.draw({ floorZ: leaf.floorZ, figures, caption });
  }

  function loop() {
    if (!active) return;
    draw();
    raf = requestAnimationFrame(loop);
  }

  return {
    init,
    selectLeaf,
    enter() { active = true; cancelAnimationFrame(raf); raf = requestAnimationFrame(loop); },
    leave() { active = false; cancelAnimationFrame(raf); },
  };
}
