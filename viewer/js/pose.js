// pose.js — pose arrays and skeleton helpers.
//
// A pose is a Float32Array of 3·M numbers (x, y, z per marker, millimetres,
// Z up); a missing marker is NaN in all three slots (the API sends null).
// Labels tie everything together: bones, principal and root markers come from
// GET /v1/model?body= (the model of the take's / upload's body) as indices into
// that model's marker list, and are re-mapped by label onto whatever label list
// a take / upload arrives with.

/** JSON frame ([numbers|null]) → Float32Array with NaN for missing. */
export function toPose(arr) {
  const p = new Float32Array(arr.length);
  for (let i = 0; i < arr.length; i++) p[i] = arr[i] === null ? NaN : arr[i];
  return p;
}
export const toPoses = (frames) => frames.map((f) => (f ? toPose(f) : null));

/**
 * Build the skeleton description the renderer needs for a label list:
 * { bones: [[i,j]], principal: Set<i>, root: Set<i>, left: [i], right: [i] }.
 */
export function skeletonFor(model, labels) {
  const at = new Map(labels.map((l, i) => [l, i]));
  const M = model.markers;
  // The service's bones (GET /v1/model) index its markers; map them onto `labels`.
  const bones = [];
  for (const [a, b] of model.bones.map(([i, j]) => [M[i], M[j]])) {
    if (at.has(a) && at.has(b)) bones.push([at.get(a), at.get(b)]);
  }
  const idxSet = (names) => new Set(names.filter((l) => at.has(l)).map((l) => at.get(l)));
  const principal = idxSet(model.principal_markers || []);
  const root = idxSet(model.root_markers || []);
  // Left/right marker groups for the heading: root markers first, else all.
  // (CMU `LFWT`, Plug-in Gait `LASI`, `LeftUpLeg`, the canonical `left_hip`, `UpperLeg_L`).
  const isLeft = (l) => /^(Left|left_|L(?=[A-Z])|l(?=hip))|_L$/.test(l);
  const isRight = (l) => /^(Right|right_|R(?=[A-Z])|r(?=hip))|_R$/.test(l);
  const pick = (pred, pool) => pool.filter((l) => at.has(l) && pred(l)).map((l) => at.get(l));
  let left = pick(isLeft, model.root_markers || []);
  let right = pick(isRight, model.root_markers || []);
  if (!left.length || !right.length) {
    left = pick(isLeft, labels);
    right = pick(isRight, labels);
  }
  return { bones, principal, root, left, right };
}

/** Mean of the given marker indices (ignoring missing); null if none present. */
export function centroid(pose, indices) {
  let x = 0, y = 0, z = 0, n = 0;
  for (const i of indices) {
    const px = pose[3 * i];
    if (Number.isNaN(px)) continue;
    x += px; y += pose[3 * i + 1]; z += pose[3 * i + 2]; n++;
  }
  return n ? [x / n, y / n, z / n] : null;
}

/** Root point of a pose: centroid of the root markers, else of all markers. */
export function rootOf(pose, skel) {
  if (!pose) return null;
  return centroid(pose, skel.root.size ? skel.root : allIndices(pose)) || centroid(pose, allIndices(pose));
}
const allIndices = (pose) => Array.from({ length: pose.length / 3 }, (_, i) => i);

/**
 * Facing angle (radians, about +Z) of a pose. The left-to-right vector r runs
 * from the left markers' mean to the right markers' mean; with Z up, a person
 * whose right hand points along r faces f = z × r = (−r_y, r_x).
 * Returns null when it cannot be determined.
 */
export function facingOf(pose, skel) {
  if (!pose) return null;
  const l = centroid(pose, skel.left), r = centroid(pose, skel.right);
  if (!l || !r) return null;
  const rx = r[0] - l[0], ry = r[1] - l[1];
  if (Math.hypot(rx, ry) < 1e-6) return null;
  return Math.atan2(rx, -ry);
}

/**
 * Rigid transform about Z that moves `origin` to (0,0,·) and turns heading
 * `from` into heading `to`: used to align two motions at their start.
 */
export function alignTransform(origin, from, to) {
  const a = (to ?? 0) - (from ?? 0);
  const c = Math.cos(a), s = Math.sin(a);
  const ox = origin ? origin[0] : 0, oy = origin ? origin[1] : 0;
  return (pose) => {
    if (!pose) return null;
    const out = new Float32Array(pose.length);
    for (let i = 0; i < pose.length; i += 3) {
      const x = pose[i] - ox, y = pose[i + 1] - oy;
      out[i] = c * x - s * y;
      out[i + 1] = s * x + c * y;
      out[i + 2] = pose[i + 2];
    }
    return out;
  };
}

/** RMS over markers present in both: sqrt(mean ‖a_i − b_i‖²), mm; NaN if none. */
export function rmsError(a, b) {
  if (!a || !b) return NaN;
  let s = 0, n = 0;
  for (let i = 0; i < a.length; i += 3) {
    const dx = a[i] - b[i], dy = a[i + 1] - b[i + 1], dz = a[i + 2] - b[i + 2];
    const d2 = dx * dx + dy * dy + dz * dz;
    if (Number.isNaN(d2)) continue;
    s += d2; n++;
  }
  return n ? Math.sqrt(s / n) : NaN;
}

/** Lowest z among present markers of a list of poses (for placing the floor). */
export function minZ(poses) {
  let m = Infinity;
  for (const p of poses) {
    if (!p) continue;
    for (let i = 2; i < p.length; i += 3) if (p[i] < m) m = p[i];
  }
  return Number.isFinite(m) ? m : 0;
}
