// api.js — thin client for the mocapdb HTTP/JSON API (same origin).
//
// Every call resolves to parsed JSON or throws an ApiError whose message is the
// server's `{"error":{"code","message"}}` text (or a transport description), so
// callers can show it in #status.

export class ApiError extends Error {
  constructor(message, { status = 0, code = "network" } = {}) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

async function request(method, path, { json, bytes } = {}) {
  const init = { method, headers: { accept: "application/json" } };
  if (json !== undefined) {
    init.headers["content-type"] = "application/json";
    init.body = JSON.stringify(json);
  } else if (bytes !== undefined) {
    init.headers["content-type"] = "application/octet-stream";
    init.body = bytes;
  }
  let res;
  try {
    res = await fetch(path, init);
  } catch (e) {
    throw new ApiError(`${method} ${path}: ${e.message || "network error"}`);
  }
  const text = await res.text();
  let body = null;
  try {
    body = text ? JSON.parse(text) : null;
  } catch {
    /* not JSON */
  }
  if (!res.ok) {
    const err = body && body.error;
    const msg = err && err.message ? err.message : text.slice(0, 200) || res.statusText;
    throw new ApiError(`${msg} (${res.status}${err && err.code ? " " + err.code : ""})`, {
      status: res.status,
      code: (err && err.code) || "http",
    });
  }
  if (body === null) throw new ApiError(`${method} ${path}: response is not JSON`, { status: res.status });
  return body;
}

const q = (params) =>
  Object.entries(params)
    .filter(([, v]) => v !== undefined && v !== null && v !== "")
    .map(([k, v]) => `${encodeURIComponent(k)}=${encodeURIComponent(v)}`)
    .join("&");

/** File extension → the API's `format` parameter (undefined lets the server sniff). */
export function formatOf(fileName) {
  const m = /\.([a-z0-9]+)$/i.exec(fileName || "");
  const ext = m ? m[1].toLowerCase() : "";
  return ext === "c3d" || ext === "bvh" ? ext : undefined;
}

export const api = {
  /** The bodies the service holds (each with its own store and model), the default first. */
  bodies: () => request("GET", "/v1/bodies"),
  /** A body's model (default: the default body's). */
  model: (body) => request("GET", "/v1/model?" + q({ body })),
  /** Every stored take, page by page (the API pages at most 1000). */
  async takes() {
    const all = [];
    for (;;) {
      const page = await request("GET", "/v1/takes?" + q({ offset: all.length, limit: 1000 }));
      all.push(...page.takes);
      if (!page.takes.length || all.length >= page.total) return { ...page, takes: all, offset: 0 };
    }
  },
  frames: (id, from, to) => request("GET", `/v1/takes/${id}/frames?` + q({ from, to })),

  /**
   * A whole take's frames, fetched in ranges of `chunk` frames so that a long take never
   * becomes one huge JSON body to parse. `onProgress(done, total)` runs after each range;
   * returning false from it stops the fetch (the result is then null).
   */
  async allFrames(id, total, chunk = 2000, onProgress = () => {}) {
    if (!(total > chunk)) return api.frames(id);
    let first = null;
    const frames = [];
    for (let from = 0; from < total; from += chunk) {
      const r = await api.frames(id, from, Math.min(total, from + chunk));
      first = first || r;
      for (const f of r.frames) frames.push(f);
      if (onProgress(frames.length, total) === false) return null;
    }
    return { ...first, from: 0, to: total, frames };
  },
  signature: (id, level = "leaf") => request("GET", `/v1/takes/${id}/signature?` + q({ level })),
  leaves: (body) => request("GET", "/v1/model/leaves?" + q({ body })),
  leaf: (id, body) => request("GET", `/v1/model/leaves/${id}?` + q({ body })),
  /** `json.body` names the body searched (default: the query take's, or the frames' labels'). */
  search: (json) => request("POST", "/v1/search", { json }),
  // Without `body` the service reads the file with the body its labels name; the answer's
  // `body` says which.
  compress: (bytes, tolerance_mm, format, body) =>
    request("POST", "/v1/compress?" + q({ tolerance_mm, format, body }), { bytes }),
  import: (bytes, format, body) => request("POST", "/v1/import?" + q({ format, body }), { bytes }),

  /**
   * POST /v1/estimate?body= in chunks of ≤ 2000 frames; returns the concatenated
   * `frames` array ({leaf, method, pose}), the response labels and the body that estimated
   * (without `body`, the one the labels name).
   */
  async estimate(labels, fps, frames, { body, chunk = 2000 } = {}) {
    const out = [];
    let outLabels = null, outBody = body;
    for (let i = 0; i < frames.length; i += chunk) {
      const r = await request("POST", "/v1/estimate?" + q({ body }), {
        json: { labels, fps, frames: frames.slice(i, i + chunk) },
      });
      outLabels = r.labels;
      outBody = r.body ?? outBody;
      out.push(...r.frames);
    }
    return { body: outBody, labels: outLabels, frames: out };
  },
};
