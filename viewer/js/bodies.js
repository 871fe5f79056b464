// bodies.js — the service's bodies (GET /v1/bodies), each with its own model.
//
// A body is what a model is trained on: an optical marker set (`cmu-41`) or the canonical
// humanoid every skeleton rig is read onto (`canonical-humanoid`). Every take belongs to one
// (its summary's `body`), and is drawn with that body's model: its bones, principal and root
// markers. The first body is the default, as in the API.

import { api } from "./api.js";
import { el } from "./ui.js";

export class Bodies {
  /**
   * @param {Array<object>} list GET /v1/bodies' `bodies`, the default first
   * @param {Map<string, object>} models GET /v1/model?body= by body name
   * @param {Map<string, Error>} failed why a body's model could not be had
   */
  constructor(list, models, failed = new Map()) {
    this.list = list;
    this.models = models;
    this.failed = failed;
    this.names = list.map((b) => b.name);
    this.default = (list.find((b) => b.default) || list[0] || {}).name;
  }

  /** Whether there is more than one body (the page then says which body a take is of). */
  get several() {
    return this.list.length > 1;
  }

  /** The body a take summary names (the default for a service that names none). */
  of(take) {
    return (take && take.body) || this.default;
  }

  /** The model of body `name` (default: the default body); throws when it is not loaded. */
  model(name) {
    const body = name || this.default;
    const m = this.models.get(body);
    if (m) return m;
    const why = this.failed.get(body);
    throw new Error(`no model of body ${body}${why ? `: ${why.message}` : ""}`);
  }

  /** The largest tolerance among the bodies' models (the compress view's upper bound). */
  maxTolerance() {
    const t = [...this.models.values()].map((m) => m.tolerance_mm).filter(Number.isFinite);
    return t.length ? Math.max(...t) : undefined;
  }

  /**
   * Fill a take <select>: one <option> per take, grouped in an <optgroup> per body when there
   * are several bodies (the bodies' order, then any other body a take names).
   */
  fillTakeSelect(select, takes) {
    const option = (t) => el("option", { value: t.id, dataset: { body: this.of(t) } }, `${t.name} (${t.frames} frames)`);
    if (!this.several) return select.replaceChildren(...takes.map(option));
    const groups = new Map(this.names.map((n) => [n, []]));
    for (const t of takes) {
      const b = this.of(t);
      if (!groups.has(b)) groups.set(b, []);
      groups.get(b).push(t);
    }
    select.replaceChildren(
      ...[...groups]
        .filter(([, ts]) => ts.length)
        .map(([name, ts]) => el("optgroup", { label: name, dataset: { body: name } }, ...ts.map(option)))
    );
  }
}

/**
 * GET /v1/bodies and every body's model. A body whose model fails to load is left out of
 * `models` (its takes then fail to load with that reason); the default body's failure fails.
 */
export async function loadBodies() {
  const list = (await api.bodies()).bodies || [];
  if (!list.length) throw new Error("the service lists no bodies");
  const models = new Map(), failed = new Map();
  await Promise.all(
    list.map(async (b) => {
      if (b.model === false) {
        // Its takes wait for its first retrain: nothing to draw them with yet.
        failed.set(b.name, new Error(`it has no model yet (${b.takes} takes): POST /v1/model/retrain?body=${b.name} trains one`));
        return;
      }
      try {
        models.set(b.name, await api.model(b.name));
      } catch (e) {
        failed.set(b.name, e);
      }
    })
  );
  const bodies = new Bodies(list, models, failed);
  bodies.model(bodies.default); // throws when the default body has no model
  return bodies;
}
