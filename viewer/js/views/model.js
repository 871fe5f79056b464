// views/model.js — the trained model: summary, principal markers, leaves, and
// an animation of a leaf's mean pose moving along its axes of variation
// (the paper's Figure 1):
//     pose(t) = mean + sin(2π t / 2 s) · 2 · stddev_mm[a] · axes[a]
// Leaf poses are in the model's LOCAL frame (root at the origin, Z up), so the
// camera looks at the origin rather than following anything. One body's model
// at a time: the body selector (shown when the service holds several) picks it,
// the default body first; its leaves come from /v1/model/leaves?body=.

import { api } from "../api.js";
import { Viewport, COLORS, redrawer } from "../render.js";
import { toPose, skeletonFor, facingOf, minZ } from "../pose.js";
import { $, el, setStatus, guarded } from "../ui.js";

const PERIOD_S = 2;

export function createModelView(ctx) {
  const { bodies } = ctx;
  const bodySel = $("model-body");
  const canvas = $("model-canvas");
  let body = bodies.default;
  let model = bodies.model(body);
  const axisSel = $("model-axis");
  const axisLabel = $("model-axis-label");
  const leafList = $("leaf-list");
  const redraw = redrawer(draw);
  const vp = new Viewport(canvas, { onChange: redraw, dist: 3600 });

  let leaf = null; // {id, body, mean, axes, sd, skel, floorZ}
  let active = false;
  let raf = 0, t0 = performance.now();
  let leafToken = 0;
  let listToken = 0; // bumped by every body switch: a leaf list still loading for another is dropped

  // ── body selector: every body listed, one whose model failed to load disabled ──
  bodySel.replaceChildren(
    ...bodies.list.map((b) =>
      el(
        "option",
        { value: b.name, ...(bodies.models.has(b.name) ? {} : { disabled: "" }) },
        `${b.name} (${b.kind}, ${b.takes} takes)`
      )
    )
  );
  bodySel.value = body;
  $("model-body-row").hidden = !bodies.several;
  bodySel.addEventListener("change", () => guarded(`body ${bodySel.value}`, () => selectBody(bodySel.value)));

  /** Show body `name`'s model: its summary, principal markers and leaves (the largest drawn). */
  async function selectBody(name) {
    let m;
    try {
      m = bodies.model(name);
    } catch (e) {
      bodySel.value = body; // back on the body still shown
      throw e;
    }
    body = name;
    model = m;
    bodySel.value = name;
    ++leafToken; // a leaf of the previous body still loading is dropped
    if (!$("view-model").hidden) history.replaceState(null, "", link());
    showSummary();
    leafList.replaceChildren(el("li", { class: "muted small" }, `loading the leaves of ${name}…`));
    await init();
  }

  axisSel.addEventListener("change", () => { t0 = performance.now(); redraw(); });
  showSummary();
  axisSel.value = "all";

  /** The shown model's summary, principal markers and axis choices. */
  function showSummary() {
    const t = model.trained_on || {};
    const rows = [
      ["body", model.body || body],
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
  }

  function setAxisOptions(d) {
    const keep = axisSel.value;
    axisSel.replaceChildren(el("option", { value: "all" }, "all (cycle)"));
    for (let a = 0; a < d; a++) axisSel.append(el("option", { value: String(a) }, `axis ${a}`));
    axisSel.value = [...axisSel.options].some((o) => o.value === keep) ? keep : "all";
  }

  /** The shown body's leaf list, and its largest leaf drawn. */
  async function init() {
    const my = ++listToken;
    try {
      const r = await api.leaves(body);
      if (my !== listToken) return;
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
      if (my !== listToken) return;
      leafList.replaceChildren(el("li", { class: "muted small" }, `leaves unavailable: ${e.message}`));
      setStatus(`model leaves: ${e.message}`, "error");
    }
  }

  async function selectLeaf(id) {
    const my = ++leafToken;
    const of = body, m = model; // the body this leaf is of, even if another is picked meanwhile
    leafList.querySelectorAll(".leaf").forEach((li) => {
      const on = li.dataset.leaf === String(id);
      li.classList.toggle("selected", on);
      li.setAttribute("aria-selected", on ? "true" : "false");
    });
    if (active) setStatus(`loading leaf ${id}…`, "busy");
    try {
      const r = await api.leaf(id, of);
      if (my !== leafToken) return;
      const mean = toPose(r.mean);
      const axes = (r.axes || []).map(toPose);
      const sd = r.stddev_mm || [];
      const skel = skeletonFor(m, r.labels || m.markers);
      // Floor under the lowest point any ±2σ excursion reaches, so it stays put.
      const extremes = [mean];
      axes.forEach((ax, a) => [-2, 2].forEach((s) => extremes.push(mean.map((m, i) => m + s * sd[a] * ax[i]))));
      const zs = [...mean].filter((_, i) => i % 3 === 2 && Number.isFinite(mean[i]));
      const floorZ = minZ(extremes) - 10;
      const midZ = zs.length ? (Math.min(...zs) + Math.max(...zs)) / 2 : 0;
      leaf = { id: r.id ?? id, body: of, mean, axes, sd, skel, floorZ, r };
      setAxisOptions(axes.length);
      vp.follow(0, 0, midZ);
      vp.frontView(facingOf(mean, skel) ?? 0, { dist: 3600, pitch: 0.18 });
      t0 = performance.now();
      draw(); // now, so the readiness marks below hold when set
      canvas.dataset.leaf = String(leaf.id);
      canvas.dataset.body = of;
      if (active) setStatus(`leaf ${leaf.id}: ${r.frames} frames, depth ${r.depth}, max error ${Number(r.max_error_mm).toFixed(1)} mm`, "ok");
    } catch (e) {
      if (my !== leafToken) return; // superseded: the newer load owns #status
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
    const of = bodies.several ? `${leaf.body} · ` : "";
    let caption = `${of}leaf ${leaf.id} · mean pose`;
    if (d && leaf.axes[a]) {
      const w = Math.sin((2 * Math.PI * t) / PERIOD_S) * 2 * (leaf.sd[a] || 0);
      const ax = leaf.axes[a];
      const pose = leaf.mean.map((m, i) => m + w * ax[i]);
      figures.push({ pose, skel: leaf.skel, color: COLORS.actual });
      caption = `${of}leaf ${leaf.id} · axis ${a} (of ${d}) · mean ± 2σ`;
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

  /** `#model`, or `#model/<body>` for a body other than the default: a link to what is shown. */
  const link = () => (body === bodies.default ? "#model" : `#model/${encodeURIComponent(body)}`);

  return {
    init,
    link,
    selectBody,
    selectLeaf,
    enter() { active = true; cancelAnimationFrame(raf); raf = requestAnimationFrame(loop); },
    leave() { active = false; cancelAnimationFrame(raf); },
  };
}
