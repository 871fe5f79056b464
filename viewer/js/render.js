// render.js — a tiny Canvas-2D 3-D renderer for marker figures.
//
// World: millimetres, right-handed, Z up (the API's convention). The camera
// orbits a target point: it sits at target + dist·(cos p·cos y, cos p·sin y,
// sin p) for yaw y and pitch p, looking at the target. Projection is a plain
// pinhole: for a point d = p − eye in camera axes (right r, up u, forward f),
// screen = centre + focal · (d·r, −d·u) / (d·f). Depth ordering is the
// painter's algorithm: every bone (by its midpoint) and marker is sorted by
// camera depth and drawn far to near. No WebGL: this has to run in a headless
// browser with the GPU disabled.

export const COLORS = {
  actual: "#e6b422", // gold: the actual (captured / original / query) pose
  estimate: "#22d3ee", // cyan: the model's estimate (decoded / hit)
  principal: "#ffffff", // white disks: principal markers
  root: "#22c55e", // green: root marker(s)
  ghost: "#8a94a6",
};

const NEAR = 50; // mm; geometry closer to the camera than this is clipped

export class Viewport {
  /**
   * @param {HTMLCanvasElement} canvas
   * @param {{onChange?: () => void, dist?: number, pitch?: number}} opts
   */
  constructor(canvas, opts = {}) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.onChange = opts.onChange || (() => {});
    this.cam = { target: [0, 0, 900], yaw: -Math.PI / 2, pitch: 0.22, dist: opts.dist || 4200, fov: 0.75 };
    this.defaults = { ...this.cam, target: [...this.cam.target] };
    this._bindInput();
    if (typeof ResizeObserver !== "undefined") {
      new ResizeObserver(() => this.onChange()).observe(canvas);
    }
  }

  /** Reset yaw so the camera looks at a figure facing `facing` (radians), 3/4 view. */
  frontView(facing, { dist, pitch } = {}) {
    if (facing !== null && facing !== undefined) this.cam.yaw = facing + 0.6;
    if (dist) this.cam.dist = dist;
    if (pitch !== undefined) this.cam.pitch = pitch;
    this.defaults = { ...this.cam, target: [...this.cam.target] };
  }

  /** Follow a point horizontally (the figure's root); height stays fixed. */
  follow(x, y, z) {
    this.cam.target[0] = x;
    this.cam.target[1] = y;
    if (z !== undefined) this.cam.target[2] = z;
  }

  /** Unit vector along the screen's right, flattened onto the floor (for side-by-side). */
  horizontalRight() {
    const y = this.cam.yaw;
    return [-Math.sin(y), Math.cos(y), 0]; // = normalize(f × z), see _basis
  }

  _bindInput() {
    const c = this.canvas;
    let drag = null;
    c.addEventListener("pointerdown", (e) => {
      drag = { x: e.clientX, y: e.clientY };
      c.setPointerCapture(e.pointerId);
      c.classList.add("dragging");
    });
    c.addEventListener("pointermove", (e) => {
      if (!drag) return;
      const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
      drag = { x: e.clientX, y: e.clientY };
      this.cam.yaw -= dx * 0.008;
      this.cam.pitch = Math.min(1.45, Math.max(-0.15, this.cam.pitch + dy * 0.006));
      this.onChange();
    });
    const end = () => { drag = null; c.classList.remove("dragging"); };
    c.addEventListener("pointerup", end);
    c.addEventListener("pointercancel", end);
    c.addEventListener("wheel", (e) => {
      e.preventDefault();
      this.cam.dist = Math.min(30000, Math.max(600, this.cam.dist * Math.exp(e.deltaY * 0.0012)));
      this.onChange();
    }, { passive: false });
    c.addEventListener("dblclick", () => {
      const t = this.cam.target;
      this.cam = { ...this.defaults, target: t };
      this.onChange();
    });
  }

  /** Size the backing store to the element (× devicePixelRatio); returns CSS size. */
  _resize() {
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(this.canvas.clientWidth));
    const h = Math.max(1, Math.round(this.canvas.clientHeight));
    if (this.canvas.width !== Math.round(w * dpr) || this.canvas.height !== Math.round(h * dpr)) {
      this.canvas.width = Math.round(w * dpr);
      this.canvas.height = Math.round(h * dpr);
    }
    this.ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    return [w, h];
  }

  /** Camera basis for the current frame. */
  _basis(w, h) {
    const { target, yaw, pitch, dist, fov } = this.cam;
    const cp = Math.cos(pitch), sp = Math.sin(pitch);
    const dir = [cp * Math.cos(yaw), cp * Math.sin(yaw), sp]; // target → eye
    const eye = [target[0] + dist * dir[0], target[1] + dist * dir[1], target[2] + dist * dir[2]];
    const f = [-dir[0], -dir[1], -dir[2]];
    // r = normalize(f × z); u = r × f
    let r = [f[1], -f[0], 0];
    const rl = Math.hypot(r[0], r[1]) || 1;
    r = [r[0] / rl, r[1] / rl, 0];
    const u = [r[1] * f[2] - r[2] * f[1], r[2] * f[0] - r[0] * f[2], r[0] * f[1] - r[1] * f[0]];
    const focal = h / 2 / Math.tan(fov / 2);
    return { eye, f, r, u, focal, cx: w / 2, cy: h / 2 };
  }

  /** Camera-space (x right, y up, z depth) of a world point. */
  static toCam(B, x, y, z) {
    const dx = x - B.eye[0], dy = y - B.eye[1], dz = z - B.eye[2];
    return [
      dx * B.r[0] + dy * B.r[1] + dz * B.r[2],
      dx * B.u[0] + dy * B.u[1] + dz * B.u[2],
      dx * B.f[0] + dy * B.f[1] + dz * B.f[2],
    ];
  }
  static toScreen(B, c) {
    return [B.cx + (B.focal * c[0]) / c[2], B.cy - (B.focal * c[1]) / c[2]];
  }

  /**
   * Draw a scene.
   * scene = {
   *   floorZ: number,                 // floor height (mm)
   *   figures: [{ pose: Float32Array, skel, color, offset?: [x,y,z],
   *               alpha?: number, label?: string, ghost?: boolean }],
   *   caption?: string,               // text top-left
   * }
   * What was drawn is left on the canvas as `data-figures`: "points:bones" per figure
   * with a pose (its present points and the bones between them), space-separated.
   */
  draw(scene) {
    const [w, h] = this._resize();
    const ctx = this.ctx;
    ctx.clearRect(0, 0, w, h);
    const bg = ctx.createLinearGradient(0, 0, 0, h);
    bg.addColorStop(0, "#151b24");
    bg.addColorStop(1, "#0b0f15");
    ctx.fillStyle = bg;
    ctx.fillRect(0, 0, w, h);
    const B = this._basis(w, h);
    const floorZ = scene.floorZ ?? 0;
    this._grid(B, floorZ);

    const prims = [];
    const labels = [];
    const drawn = [];
    for (const fig of scene.figures) {
      if (!fig.pose) continue;
      const off = fig.offset || [0, 0, 0];
      const P = fig.pose;
      const n = P.length / 3;
      const cam = new Array(n);
      let top = null, points = 0;
      for (let i = 0; i < n; i++) {
        const x = P[3 * i];
        if (Number.isNaN(x)) { cam[i] = null; continue; }
        cam[i] = Viewport.toCam(B, x + off[0], P[3 * i + 1] + off[1], P[3 * i + 2] + off[2]);
        points++;
        if (!top || P[3 * i + 2] > top.z) top = { z: P[3 * i + 2], i };
      }
      drawn.push(`${points}:${fig.skel.bones.filter(([a, b]) => cam[a] && cam[b]).length}`);
      // Shadow: bones flattened onto the floor, drawn first (under everything).
      ctx.strokeStyle = "rgba(0,0,0,0.35)";
      ctx.lineWidth = 3;
      ctx.beginPath();
      for (const [a, b] of fig.skel.bones) {
        if (!cam[a] || !cam[b]) continue;
        const s = [a, b].map((k) => Viewport.toCam(B, P[3 * k] + off[0], P[3 * k + 1] + off[1], floorZ));
        this._segment(B, s[0], s[1], ctx);
      }
      ctx.stroke();

      const alpha = fig.alpha ?? 1;
      for (const [a, b] of fig.skel.bones) {
        const ca = cam[a], cb = cam[b];
        if (!ca || !cb) continue;
        prims.push({ depth: (ca[2] + cb[2]) / 2, kind: 0, ca, cb, color: fig.color, alpha });
      }
      if (!fig.ghost) {
        for (let i = 0; i < n; i++) {
          const c = cam[i];
          if (!c || c[2] < NEAR) continue;
          const special = fig.skel.root.has(i) ? 2 : fig.skel.principal.has(i) ? 1 : 0;
          // nudge special markers slightly forward so they win ties with their bones
          prims.push({ depth: c[2] - (special ? 30 : 5), kind: 1, c, special, color: fig.color, alpha });
        }
      }
      if (fig.label && top && cam[top.i] && cam[top.i][2] > NEAR) {
        const c = cam[top.i];
        labels.push({ text: fig.label, color: fig.color, c: [c[0], c[1] + 180, c[2]] });
      }
    }
    prims.sort((p, q) => q.depth - p.depth);
    ctx.lineCap = "round";
    for (const p of prims) {
      ctx.globalAlpha = p.alpha;
      if (p.kind === 0) {
        ctx.strokeStyle = p.color;
        ctx.lineWidth = Math.max(1, Math.min(7, (B.focal * 22) / p.depth));
        ctx.beginPath();
        this._segment(B, p.ca, p.cb, ctx);
        ctx.stroke();
      } else {
        const [sx, sy] = Viewport.toScreen(B, p.c);
        const base = (B.focal * (p.special ? 32 : 20)) / p.c[2];
        const r = Math.max(p.special ? 2.5 : 1.5, Math.min(p.special ? 9 : 6, base));
        ctx.beginPath();
        ctx.arc(sx, sy, r, 0, Math.PI * 2);
        if (p.special) {
          ctx.fillStyle = p.special === 2 ? COLORS.root : COLORS.principal;
          ctx.fill();
          ctx.lineWidth = 1;
          ctx.strokeStyle = "rgba(0,0,0,0.6)";
          ctx.stroke();
        } else {
          ctx.fillStyle = p.color;
          ctx.fill();
        }
      }
    }
    this.canvas.dataset.figures = drawn.join(" ");
    ctx.globalAlpha = 1;
    ctx.font = "600 12px system-ui, sans-serif";
    ctx.textAlign = "center";
    for (const l of labels) {
      const [sx, sy] = Viewport.toScreen(B, l.c);
      ctx.fillStyle = l.color;
      ctx.fillText(l.text, sx, sy);
    }
    if (scene.caption) {
      ctx.textAlign = "left";
      ctx.font = "12px system-ui, sans-serif";
      ctx.fillStyle = "#9aa4b2";
      ctx.fillText(scene.caption, 12, 20);
    }
  }

  /** Add a camera-space segment to the current path, clipped at the near plane. */
  _segment(B, a, b, ctx) {
    if (a[2] < NEAR && b[2] < NEAR) return;
    if (a[2] < NEAR || b[2] < NEAR) {
      const t = (NEAR - a[2]) / (b[2] - a[2]);
      const m = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), NEAR];
      if (a[2] < NEAR) a = m; else b = m;
    }
    const [x0, y0] = Viewport.toScreen(B, a), [x1, y1] = Viewport.toScreen(B, b);
    ctx.moveTo(x0, y0);
    ctx.lineTo(x1, y1);
  }

  /** Floor grid: 500 mm cells, ±5 m around the target, fading with distance. */
  _grid(B, z) {
    const ctx = this.ctx;
    const step = 500, half = 5000;
    const cx = Math.round(this.cam.target[0] / step) * step;
    const cy = Math.round(this.cam.target[1] / step) * step;
    ctx.lineWidth = 1;
    for (let k = -half; k <= half; k += step) {
      const major = ((k + cx) / step) % 2 === 0;
      ctx.strokeStyle = major ? "rgba(148,163,184,0.22)" : "rgba(148,163,184,0.11)";
      ctx.beginPath();
      this._segment(B, Viewport.toCam(B, cx + k, cy - half, z), Viewport.toCam(B, cx + k, cy + half, z), ctx);
      ctx.stroke();
      const majorY = ((k + cy) / step) % 2 === 0;
      ctx.strokeStyle = majorY ? "rgba(148,163,184,0.22)" : "rgba(148,163,184,0.11)";
      ctx.beginPath();
      this._segment(B, Viewport.toCam(B, cx - half, cy + k, z), Viewport.toCam(B, cx + half, cy + k, z), ctx);
      ctx.stroke();
    }
  }
}

/** Coalesce redraw requests into one per animation frame. */
export function redrawer(fn) {
  let pending = false;
  return () => {
    if (pending) return;
    pending = true;
    requestAnimationFrame(() => {
      pending = false;
      fn();
    });
  };
}
