openapi: 3.0.3
info:
  title: mocapdb
  version: "1"
  description: |
    Motion-capture database service: a trained model of poses (principal markers and a
    hierarchical piecewise-linear model), takes stored compressed within the model's error
    tolerance, and an index of cluster transition signatures for similar-motion search.

    A motion viewer (an HTML page over this same API) is served at `/`.

    Coordinates are millimetres in a right-handed, Z-up world frame. Errors are
    `{"error": {"code", "message"}}` with a 4xx status for bad input. Write endpoints
    (POST /v1/takes, PATCH and DELETE /v1/takes/{id}, ...) need `Authorization: Bearer <token>` when the
    service has tokens configured.

    Limits, on every path: a `Host` the service does not answer is 421 `host_not_allowed`
    (loopback names, the bind address and `server.allowed_hosts`); a write, or a request that
    takes a heavy slot (import, compress, estimate, search, frames with `fill`), whose `Origin` is
    another site or whose `Sec-Fetch-Site` is not `same-origin`/`none` is 403 `cross_site`; a
    request body with a `Content-Encoding` (other than `identity`) is 415 `unsupported_encoding`;
    a body over `server.body_limit_bytes` is 413 `body_too_large` (answered from its
    `Content-Length` before any of it is read, when it has one), and one whose take would need
    more than `server.max_request_memory_bytes` to process (JSON frames counted as they are
    parsed, C3D/BVH/AMC sizes from their headers) is 413 `over_memory_budget`, before that
    memory is used. `fps` (and a BVH Frame Time, a C3D point rate) must be within 1-10000 Hz
    (422 `invalid_fps`, or `malformed_file` for a file). A BVH whose length unit cannot be
    decided is 422 `undecided_unit`; a given `unit` that makes the performer no human
    (outside 1.0-2.3 m) is 422 `implausible_unit` unless `unit_force=true`. Requests the HTTP layer cannot parse
    have the error body too: a malformed request line or header is 400 `bad_request`, a URI over
    65,534 bytes 414 `uri_too_long`, a head over 128 KiB 431 `headers_too_large`. An answer
    given before the request's body was read (such as a 404, 405, 413 or 415) carries
    `Connection: close`: the connection ends after it, and the next request goes on a new one.
    A write the store's disk cannot hold (what it needs, counted twice, would leave less than
    `store.min_free_bytes` free) is 507 `insufficient_storage`, naming the bytes free and needed,
    before anything is written: reads go on, and once space is freed the next write succeeds.
    `GET /readyz` says `read_only` meanwhile, and the gauge `mocapdb_store_writable` is 0.
servers:
  - url: http://127.0.0.1:8080
paths:
  /:
    get:
      summary: The motion viewer (an HTML page; its scripts are under /assets)
      description: |
        Plays stored takes in 3-D with the model's estimate from principal markers, the error
        meter and the signature's transitions; compresses an uploaded file; searches by a frame
        range or an upload; shows the model's leaves. Compiled into the binary; works offline.
      responses:
        "200":
          description: The page.
          content:
            text/html:
              schema: {type: string}
        "304": {description: "Not modified: `If-None-Match` named this answer's `ETag`."}
        "421": {$ref: "#/components/responses/Error"}
  /assets/{path}:
    parameters:
      - {name: path, in: path, required: true, schema: {type: string}, description: "e.g. js/app.js"}
    get:
      summary: A file of the viewer (scripts, styles, icon)
      description: With an `ETag` of the file's contents; a request whose `If-None-Match` names it is answered 304.
      responses:
        "200":
          description: The file, with its content type (by extension; others are text/plain).
          content:
            text/javascript:
              schema: {type: string}
            text/css:
              schema: {type: string}
            text/html:
              schema: {type: string}
            image/svg+xml:
              schema: {type: string}
        "304": {description: "Not modified: `If-None-Match` named this answer's `ETag`."}
        "404": {$ref: "#/components/responses/Error"}
        "421": {$ref: "#/components/responses/Error"}
  /healthz:
    get:
      summary: Liveness
      responses:
        "200":
          description: The process is up.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Health"}
        "421": {$ref: "#/components/responses/Error"}
  /readyz:
    get:
      summary: Readiness (model loaded, store open at the current schema version)
      responses:
        "200":
          description: Ready.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Ready"}
        "421": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /openapi.yaml:
    get:
      summary: This API description (the document you are reading), as YAML
      responses:
        "200":
          description: The OpenAPI 3 document the service was built with.
          content:
            application/yaml:
              schema: {type: string}
        "421": {$ref: "#/components/responses/Error"}
  /openapi.json:
    get:
      summary: This API description as JSON
      responses:
        "200":
          description: The same document as `/openapi.yaml`, as JSON.
          content:
            application/json:
              schema: {type: object}
        "421": {$ref: "#/components/responses/Error"}
  /metrics:
    get:
      summary: Prometheus metrics (request counts and latency by route; in flight, heavy-slot queue and free slots; takes, frames, index size; mocapdb_build_info; process_resident_memory_bytes)
      responses:
        "200":
          description: Prometheus text exposition format.
          content:
            text/plain:
              schema: {type: string}
        "421": {$ref: "#/components/responses/Error"}
  /v1/bodies:
    get:
      summary: The bodies the service holds, each with its own store and model
      description: |
        A body is what a model is trained on: an optical marker set (`cmu-41`, `plug-in-gait`,
        a profile file's set) or the canonical humanoid every skeleton rig (BVH, ASF/AMC) is
        read onto (`canonical-humanoid`). An upload goes to the body its labels name; search,
        estimate, fill, compress, calibrations and the model endpoints answer within one body
        (`?body=`, or the take's or the frames' body) and say which. Take ids are one space
        across bodies; take names are unique within a body. The first body is the default.
      responses:
        "200":
          description: The bodies, the default first.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/BodyList"}
  /v1/model:
    get:
      summary: The loaded model of a body
      description: With an `ETag` of the answer; a request whose `If-None-Match` names it is answered 304.
      parameters:
        - {$ref: "#/components/parameters/Body"}
      responses:
        "200":
          description: Markers, principal markers, leaves, depth, tolerance, dimension, training summary.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Model"}
        "304": {description: "Not modified: `If-None-Match` named this answer's `ETag`."}
        "421": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
  /v1/model/retrain:
    post:
      summary: Train a new model generation on the stored takes and switch to it (a job)
      description: |
        Starts a background job and answers 202 with it; follow it at `GET /v1/jobs/{id}`. The
        job trains a model on the store's takes (each read from its original where one is
        kept, else from its decoded frames), writes every take's signatures and compressed
        frames into a new generation beside the served one, carries over takes uploaded
        meanwhile, and switches in one store batch. Until the switch every request answers
        from the served generation; after it, `GET /v1/model` shows the new `generation` and
        `fingerprint`. The generation replaced is kept for `POST /v1/model/rollback`. One model
        job runs at a time. Unset parameters keep the served model's tolerance and dimension.
        Needs the bearer token when tokens are configured.

        Without `body`, every body holding at least 3 takes (one per fold of the
        cross-validation that fits a model) is retrained, one after the other; the others are
        listed in the result's `skipped`. With `body`, only that one (409 `too_few_takes` when
        it holds fewer than 3). Nothing stored moves between bodies.
      security: [{bearer: []}]
      parameters:
        - name: body
          in: query
          required: false
          description: "Retrain only this body (default: every body with enough takes)."
          schema: {type: string}
      requestBody:
        required: false
        content:
          application/json:
            schema: {$ref: "#/components/schemas/RetrainRequest"}
      responses:
        "202":
          description: The job, running.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Job"}
        "400": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
  /v1/model/rollback:
    post:
      summary: Serve the generation kept from before the last retrain again (a job)
      description: |
        Takes stored since that generation was replaced are first encoded with its model. 409
        `no_previous_generation` when none is kept. Needs the bearer token when tokens are
        configured.
      security: [{bearer: []}]
      parameters:
        - {$ref: "#/components/parameters/Body"}
      responses:
        "202":
          description: The job, running.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Job"}
        "401": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
  /v1/jobs:
    get:
      summary: The model jobs kept (the newest 100, finished or not), newest first
      description: Jobs are recorded in the first body's store, so a restart keeps them; a job that was running when the service stopped is `interrupted`.
      responses:
        "200":
          description: The jobs.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/JobList"}
  /v1/jobs/{id}:
    parameters:
      - {name: id, in: path, required: true, schema: {type: integer, minimum: 1}}
    get:
      summary: A model job's state, progress and result
      description: The newest 100 jobs are kept, in the first body's store (a restart keeps them); one that was running when the service stopped is `interrupted`.
      responses:
        "200":
          description: The job.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Job"}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
  /v1/model/leaves:
    get:
      summary: Every leaf of the model's tree (id, depth, training frames, largest error)
      parameters:
        - {$ref: "#/components/parameters/Body"}
      responses:
        "200":
          description: The leaves, by id.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/LeafList"}
        "421": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
  /v1/model/leaves/{id}:
    parameters:
      - {name: id, in: path, required: true, schema: {type: integer, minimum: 0}}
    get:
      summary: One leaf's linear model (mean pose, axes of variation, spread along each)
      description: |
        Coordinates are the model's local frame: the root at the origin, facing +X, Z up, mm.
        `mean + c·axes[k]` for c in ±2·stddev_mm[k] sweeps the leaf's k-th mode (the paper's
        Figure 1).
      parameters:
        - {$ref: "#/components/parameters/Body"}
      responses:
        "200":
          description: The leaf.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/LeafDetail"}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "421": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
  /v1/estimate:
    post:
      summary: Full poses from principal-marker frames (or frames with gaps, filled); JSON, binary f32 or C3D
      description: |
        Each frame is classified by the model's tree from its principal markers and completed by
        the leaf's linear map (§5.2); frames missing some principal markers are completed by a
        least-squares fit in the best leaf's subspace. The root markers must be among the given
        markers. Given markers are returned as measured.

        **Gaps** (a marker missing in some frames, with measured frames before or after) are
        filled from the whole request, not frame by frame: from the marker's own trajectory
        across the gap, from the request's other markers (the correlations its frames show
        where the marker is seen) and from the model, each weighed by the error it makes when
        samples of the same marker, as many frames long, are hidden where they were measured,
        so a short gap follows the trajectory and a long one leans on the model; the fill meets
        the measured samples at both edges without a step. A gap in a root marker is filled
        from its trajectory. A marker the request never gives is estimated by the model alone,
        as above. Such frames have `method` `filled`. Every sample says how it came to be
        (JSON: `expected_error_mm`, `mix`, `low_confidence` per frame and `gaps`; binary: the
        error block; C3D: the residual). A given sample no body marker can have (a marker
        moving over 40 m/s, and over 1 m, since its last given sample) is 422
        `impossible_samples`, naming the marker and frames, unless `allow_jumps=true` (the
        sample is then used as given). Send the frames around a gap with it: the fill, its
        weights and its expected errors come from the frames of the request alone. With `calibration`, the estimates from the
        principal markers are corrected by that performer's stored calibration (404 when there
        is none, 409 `calibration_model_mismatch` when it was fitted with another model).
        With `bone_lengths=take` (the default) every estimate is held to the performer's bone
        lengths (the model's bones that its training set holds rigid): a calibration's, measured
        on its segment, or else each bone's median over this request's estimated frames, so a
        frame's estimate depends on the frames sent with it (send a whole take, or calibrate,
        for lengths that do not change between requests); before they are held, the estimates
        of consecutive frames with every principal marker are smoothed where the model's leaf
        changes from frame to frame (σ 0.08 s at the request's `fps`; nothing is smoothed across
        a frame missing a principal marker or a principal marker moving over 20 m/s).
        `bone_lengths=off` estimates each frame alone. Models trained before format 3 have no
        bones to hold.

        **Encodings.** The body is JSON (`Content-Type: application/json`), binary frames
        (`application/octet-stream`) or a C3D file of the given markers (`?format=c3d` or
        `Content-Type: application/vnd.c3d`; read as uploads are, through the service's import
        profile); `?format=json|f32|c3d` overrides the content type. All three go through the
        same checks and estimate the same numbers. The answer to a C3D body is a C3D file of the
        model's full marker set (`application/octet-stream`, `estimate.c3d`; undecided samples
        are missing, residual -1; an estimated sample's residual is its expected error in mm, a
        measured one's 0, as is an estimated one's whose error is unknown). Otherwise it is binary when `Accept` names
        `application/octet-stream` before `application/json`, JSON when it names JSON first, and
        in the body's own encoding when it names neither.

        **Binary layout** (version 1; every field little-endian; units mm, world frame, Z up;
        per marker x, y, z):

        | offset | type | field |
        |---|---|---|
        | 0 | 4 bytes | magic `MCPF` |
        | 4 | u16 | version, 1 |
        | 6 | u16 | kind: 1 = frames (request), 2 = estimated poses (answer) |
        | 8 | u32 | frames N |
        | 12 | u32 | markers L (request: at most the model's markers) |
        | 16 | f64 | fps, 1-10,000 (0: 120, JSON's default) |
        | 24 | u32 | data_offset: where the coordinates start, a multiple of 4 |
        | 28 | u32 | flags: 0 in a request; in an answer, bit 0 = the error block follows the methods |
        | 32 | | L labels, each a u8 byte length and that many UTF-8 bytes, then zeros up to data_offset |
        | data_offset | f32 × N·L·3 | frame-major coordinates; NaN marks a missing marker (any of its three) |

        The body is exactly `data_offset + 12·N·L` bytes. An answer (kind 2) names the model's
        markers in its order (L = the model's markers) and its coordinates (not rounded; JSON
        rounds to 0.01 mm; NaN where a sample stays missing: undecided frames) are followed by
        N i32 leaves (-1: none) and N u8 methods (0 measured, 1 principal_map, 2 subspace_fit,
        3 undecided, 4 filled). With flags bit 0 (set in every answer now; an answer without it
        ends after the methods, at `data_offset + 12·N·L + 5·N` bytes) the per-sample error
        block follows, each part frame-major, per marker:

        | offset | type | field |
        |---|---|---|
        | `data_offset + 12·N·L + 5·N` | 0-3 bytes | zeros, up to a multiple of 4: `E` |
        | E | f32 × N·L | expected error, mm: 0 measured, NaN unknown or missing |
        | E + 4·N·L | u8 × N·L·3 | shares of time, take and model, 0-255 each (0, 0, 0: measured or missing) |
        | E + 7·N·L | u8 × N·L | flags: bit 0 low confidence, bit 1 estimated (absent from the request) |

        so an answer is `E + 8·N·L` bytes. A reader of the older answer reads up to the methods
        and may ignore the rest.

        **Bounds.** A binary body's size is read from its header and checked before the rest
        is read: against `Content-Length` (400 `invalid_binary` when they differ), the body
        limit (413 `body_too_large`) and the request memory budget (413 `over_memory_budget`,
        naming the frames that fit; the same charge per frame as JSON frames). A body that ends
        early, does not end on a whole frame or runs past the declared size is 400
        `invalid_binary` saying which; a bad magic, version, kind, flags or data_offset too.
        Unknown labels (422 `unknown_markers`), duplicates, absent root markers, infinite
        values or values beyond 1e7 mm (422 `invalid_value`, naming the marker) and a bad fps
        are refused as for JSON. C3D bodies are sized from their header before they are parsed.
        Every encoding takes a heavy-request slot for its work.
      parameters:
        - {name: calibration, in: query, schema: {type: string, pattern: "^[A-Za-z0-9._-]{1,64}$"}}
        - {name: bone_lengths, in: query, schema: {type: string, enum: [take, off], default: take}, description: "hold estimates to the performer's bone lengths (see above)"}
        - {name: allow_jumps, in: query, schema: {type: boolean, default: false}, description: "fill even where a given sample jumps impossibly far (default: 422 `impossible_samples`)"}
        - {name: format, in: query, schema: {type: string, enum: [json, f32, c3d]}, description: "the body's encoding (default: from Content-Type)"}
        - {name: body, in: query, schema: {type: string}, description: "The body whose model estimates (`GET /v1/bodies`); default: the one the frames' labels name."}
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: "#/components/schemas/Frames"}
          application/octet-stream:
            schema: {type: string, format: binary, description: "binary frames (kind 1), layout above"}
          application/vnd.c3d:
            schema: {type: string, format: binary, description: "a C3D file of the given markers"}
      responses:
        "200":
          description: One completed pose per frame.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/EstimateResponse"}
            application/octet-stream:
              schema: {type: string, format: binary, description: "binary poses (kind 2), or a C3D file for a C3D body"}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "421": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /v1/takes:
    get:
      summary: List stored takes (paginated, filtered by tags and name prefix)
      description: |
        Takes in id order. Pass a page's `next` as `cursor` for the page after it (with the same
        filters): ids only grow and are never reused, so paging by cursor is stable under
        concurrent inserts (they come on later pages) and deletes (no take is skipped or
        repeated). `offset` (not with `cursor`) is kept for older clients and is not stable.
        Unknown parameters are 400. `total` counts the takes the filter admits.
      parameters:
        - {name: tag, in: query, style: form, explode: true, schema: {type: array, maxItems: 8, items: {$ref: "#/components/schemas/Tag"}}, description: "Only takes carrying all of these (repeat the parameter, or separate with commas; at most 8; `tags` is the same). A malformed tag or more than 8 is 422 `invalid_tags`."}
        - {name: name_prefix, in: query, schema: {type: string, maxLength: 256}, description: "Only takes whose name starts with this (longer: 422 `invalid_parameter`)."}
        - {name: cursor, in: query, schema: {type: string}, description: "Opaque: a page's `next`. One this service did not give is 400."}
        - {name: offset, in: query, schema: {type: integer, minimum: 0, default: 0}}
        - {name: limit, in: query, schema: {type: integer, minimum: 1, maximum: 1000, default: 50}}
        - {name: body, in: query, schema: {type: string}, description: "Only this body's takes."}
      responses:
        "200":
          description: A page of takes.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/TakeList"}
        "400": {$ref: "#/components/responses/Error"}
        "421": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
    post:
      summary: Ingest a take (normalised, classified, compressed and indexed in one atomic write)
      description: |
        The body is C3D or BVH bytes (`?format=c3d|bvh`, or recognised from the bytes), JSON
        frames (`Content-Type: application/json`, the `Frames` schema), or an ASF/AMC pair as
        `multipart/form-data` parts `asf` and `amc`. The take must carry the
        model's markers (a missing one is named in a 422). Needs the bearer token when tokens
        are configured.

        Retry-safe: every take keeps the SHA-256 of its upload (`content_sha256`, of the file
        itself for a one-file upload, as `sha256sum` prints it; kept whether or not
        `store.keep_originals` is). An upload under an existing name with the same bytes answers
        200 with the existing take (its `TakeDetail`; nothing is written, tags and options of
        the retry are not applied); other bytes are 409 `exists` unless `replace=true`. An
        `Idempotency-Key` makes an unnamed upload retry-safe too: a key a stored take carries
        answers that take (200) when the bytes (and the name, when one is given) are the same,
        else 422 `idempotency_key_reused`. The key is stored with the take in its commit
        (durable when the 201 is sent) and dropped with it (deleted, or replaced by name);
        there is at most one take per key, also for retries that race (they are serialised).

        A file whose labels read as a marker set (or skeleton) no body with a model holds goes
        to a body of that name without a model (`model: false` in the answer; made on its first
        upload, at most 16 bodies in all): the take is kept with its original, and its frames,
        original and tags are served; `POST /v1/model/retrain` trains that body's first model
        once it holds 2 takes. A file whose labels read as no body at all is 422 `unknown_body`.
      security: [{bearer: []}]
      parameters:
        - {name: Idempotency-Key, in: header, schema: {type: string, pattern: "^[A-Za-z0-9._:-]{1,128}$"}, description: "Malformed: 422 `invalid_idempotency_key`."}
        - {name: tags, in: query, schema: {type: string}, description: "Tags, comma-separated (a query parameter like the other upload options, so an ASF/AMC form upload takes them the same way): each a `Tag`, at most 32 per take after duplicates are dropped; 422 `invalid_tags` otherwise, before the body is parsed."}
        - {name: name, in: query, schema: {type: string}, description: "The take's name, unique in the store. Without one, the first free `take-<n>` from n = the next take id + 1."}
        - {name: format, in: query, schema: {type: string, enum: [c3d, bvh, json]}}
        - {name: replace, in: query, schema: {type: boolean, default: false}}
        - {name: unit, in: query, schema: {type: string, enum: [cmu, mm, cm, m, inch]}, description: "BVH length unit; default: decided from the skeleton's size (`import.unit` of the take or of the import says which and why). A unit (this one, or the service's `import.unit`) that makes the performer shorter than 1.0 m or taller than 2.3 m, measured as the automatic decision measures it, is 422 `implausible_unit`, naming the height it implies and the unit that would make the performer human; nothing is stored."}
        - {name: unit_force, in: query, schema: {type: boolean, default: false}, description: "Take `unit` even when it makes the performer implausibly tall or short (the import report's `unit.reason` then says `forced`)."}
        - {name: profile, in: query, schema: {type: string}, description: "How joint or marker names are read: `auto` (default), `raw`, or a built-in profile (cmu-bvh, cmu-asf, bandai, mixamo, unity-humanoid, xsens-mvn, smpl, canonical, cmu-41, plug-in-gait) or the service's configured one"}
        - {name: body, in: query, schema: {type: string}, description: "The body the file goes to (`GET /v1/bodies`); default: the one its labels name (a skeleton rig: `canonical-humanoid`; a marker set: its own; a set a few points short of a body's model: that body, the points estimated). None fits: 422 `unknown_body`, naming what the labels read as and what the nearest body lacks; several: 422 `ambiguous_body`."}
        - {name: suggest, in: query, schema: {type: boolean, default: false}, description: "Answer `suggestions`, the tags of the stored take's 5 nearest tagged takes (as `GET /v1/takes/{id}/suggestions`); none is applied. When none can be made (the take's body has no model yet), `suggestions_error` says why; the upload is stored either way."}
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema: {type: string, format: binary}
          application/json:
            schema: {$ref: "#/components/schemas/Frames"}
          multipart/form-data:
            schema:
              type: object
              required: [asf, amc]
              properties:
                asf: {type: string, format: binary, description: The ASF skeleton.}
                amc: {type: string, format: binary, description: The AMC motion.}
      responses:
        "200":
          description: A retry of a stored upload (same name and bytes, or same `Idempotency-Key` and bytes); the stored take.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/TakeDetail"}
        "201":
          description: Stored and durable.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Ingested"}
        "400": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "421": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "507": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /v1/takes/{id}:
    parameters:
      - {name: id, in: path, required: true, schema: {type: integer}}
    get:
      summary: One take's metadata
      responses:
        "200":
          description: The take.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/TakeDetail"}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "421": {$ref: "#/components/responses/Error"}
    patch:
      summary: Set or edit a take's tags
      description: |
        `{"tags": [...]}` replaces the take's tags; `{"add": [...], "remove": [...]}` edits them
        (removals win over additions of the same tag). Not both, not neither (422
        `invalid_body`). A take carries at most 32 tags (422 `invalid_tags`, nothing changed).
        The body is at most 16 KiB (413 `body_too_large`). Durable when it answers. Needs the
        bearer token when tokens are configured. Tags are the take's own, not a model
        generation's: a retrain or rollback keeps them.
      security: [{bearer: []}]
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: "#/components/schemas/TagsPatch"}
      responses:
        "200":
          description: The take, with its tags.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/TakeSummary"}
        "400": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "421": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "507": {$ref: "#/components/responses/Error"}
    delete:
      summary: Delete a take and every part of it (frames, signatures, postings)
      security: [{bearer: []}]
      responses:
        "204": {description: Deleted.}
        "400": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "421": {$ref: "#/components/responses/Error"}
  /v1/takes/{id}/frames:
    parameters:
      - {name: id, in: path, required: true, schema: {type: integer}}
    get:
      summary: Decoded poses in world coordinates (within the model's tolerance of the original)
      description: >-
        The take, or a range of it (in frames with `from`/`to`, or in seconds with
        `from_s`/`to_s`: the frames at or after `from_s` and before `to_s`; one of each pair),
        as JSON, C3D, CSV or TRC, at the take's rate or resampled to `fps` (linear
        interpolation of each marker between the neighbouring frames; a marker missing in
        either neighbour stays missing, so gaps stay gaps). Resampled frames are numbered from
        the take's start at the new rate (frame k at k/fps s), so a range's export is part of
        the whole take's; JSON `from`/`to` are frames at the answer's `fps`.
        CSV: a header `frame,time_s,<marker>_x,<marker>_y,<marker>_z,...`, mm with two
        decimals, empty cells where a marker is missing. TRC as OpenSim reads it
        (`PathFileType 4`, DataRate, CameraRate, NumFrames, NumMarkers, Units mm, OrigDataRate
        (the take's), OrigDataStartFrame (the range's first frame, from 1), OrigNumFrames (the
        range's frames); `Frame#` from 1 and `Time` columns; tab-separated, every field followed
        by a tab; missing markers as empty fields). Coordinates are the service's world frame
        (Z up). An answer that would make the request hold more than
        `server.max_request_memory_bytes`, or have over 2^26 coordinates, is refused before it
        is made (422 `export_too_large`, naming the highest fps that fits). Answers carry a
        weak `ETag` (from the model, the stored frames and the resolved request); a request
        whose `If-None-Match` names it is answered 304 without a body, before anything is
        decoded.
        With `exact=true` the frames come from the take's original (the uploaded capture,
        parsed again with the unit and profile recorded at its import, over the model's
        markers) instead of its compressed frames, which are within the model's tolerance of
        it; every other parameter works the same. A take without an original is 404
        `no_original` (see `/v1/takes/{id}/original`); an original whose recorded size, or
        what parsing it declares, would exceed the request memory budget is 422
        `original_too_large`, before it is decompressed.
        With `fill=true` the take's gaps (its original's, which its stored frames keep) are
        filled as `POST /v1/estimate` fills them, from the whole take (the range and rate
        come after), on a heavy-request slot; nothing stored changes. JSON adds, per frame,
        `expected_error_mm`, `mix` and `low_confidence` (as an estimate's frames have them) and
        `gaps` (the take's gaps with a frame in the range, frames at the take's rate); C3D
        carries each filled sample's expected error as its residual; CSV and TRC the filled
        values. Resampled, a sample between a measured and a filled frame is filled, its
        expected error and shares interpolated as its position is. `allow_jumps`,
        `bone_lengths` and `calibration` are as the estimate's (422 `invalid_parameter` without
        `fill=true`; a calibration of another model is 409 `calibration_model_mismatch`); a
        take with impossible samples is 422 `impossible_samples`. The bound on the answer
        counts the fill's work (422 `export_too_large`); waiting for a heavy-request slot past
        the request timeout is 503 `timeout`.
        `format=bvh` answers a skeleton take as BVH, with the same range and `fps`. A take
        uploaded as BVH comes from its original (whatever `exact` says): the hierarchy text
        as uploaded, byte for byte, and the motion rows of the range at the rate asked; an
        output frame on a source frame is that row, one between two rows interpolates
        position channels linearly and each joint's three rotation channels as one rotation
        (slerp of the two rows' rotations, written back in the joint's own Euler order,
        continuous across ±180°). Any other skeleton take (ASF/AMC, JSON joints, no original)
        comes as the canonical humanoid (its joints the take has, named as in the take; `ROOT
        pelvis`; lengths in cm, Y up): the OFFSETs from the take's first frame with every
        joint (each bone at its median length over the take), each joint's rotation solved
        per frame from the direction to its child (the swing: no twist about the bone) or, at
        a joint with several children (pelvis, chest), the rotation best fitting all of them,
        those children carrying position channels that put them where they are (Xposition
        Yposition Zposition Zrotation Xrotation Yrotation on the root and on them, Zrotation
        Xrotation Yrotation elsewhere, an End Site at each leaf). From the stored frames (or
        with `exact=true` the original's) of the range and rate. A take of a marker body is
        422 `not_a_skeleton`; `fill=true` with `format=bvh` is 422 `invalid_parameter`.
      parameters:
        - {name: exact, in: query, schema: {type: boolean, default: false}, description: "the take parsed from its original instead of its compressed frames"}
        - {name: fill, in: query, schema: {type: boolean, default: false}, description: "fill the take's gaps first (see above)"}
        - {name: allow_jumps, in: query, schema: {type: boolean, default: false}, description: "with fill: fill even where a measured sample jumps impossibly far"}
        - {name: bone_lengths, in: query, schema: {type: string, enum: [take, off], default: take}, description: "with fill: hold the model's estimates to the performer's bone lengths"}
        - {name: calibration, in: query, schema: {type: string, pattern: "^[A-Za-z0-9._-]{1,64}$"}, description: "with fill: a stored calibration correcting the model's estimates"}
        - {name: from, in: query, schema: {type: integer, minimum: 0}, description: "first frame (default 0)"}
        - {name: to, in: query, schema: {type: integer, minimum: 0}, description: "end frame, exclusive (default: the take's frames)"}
        - {name: from_s, in: query, schema: {type: number, minimum: 0}, description: "range start in seconds (instead of from)"}
        - {name: to_s, in: query, schema: {type: number, minimum: 0}, description: "range end in seconds, exclusive (instead of to; at most the take's duration)"}
        - {name: fps, in: query, schema: {type: number, minimum: 1, maximum: 10000}, description: "resample to this rate (default: the take's)"}
        - {name: format, in: query, schema: {type: string, enum: [json, c3d, csv, trc, bvh], default: json}, description: "`bvh`: a skeleton take's joint rotations (see above)"}
      responses:
        "200":
          description: JSON frames, or a C3D, CSV, TRC or BVH file (`Content-Disposition` names it).
          content:
            application/json:
              schema: {$ref: "#/components/schemas/TakeFrames"}
            application/octet-stream:
              schema: {type: string, format: binary}
            text/csv:
              schema: {type: string}
            text/plain:
              schema: {type: string, description: "TRC or BVH"}
        "304": {description: "Not modified: `If-None-Match` named this answer's `ETag`."}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "421": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /v1/takes/{id}/original:
    parameters:
      - {name: id, in: path, required: true, schema: {type: integer}}
    get:
      summary: The take's bytes exactly as uploaded
      description: >-
        The original (kept when `store.keep_originals` is on, the default) with its content
        type (C3D `application/octet-stream`, BVH `text/plain`, JSON frames
        `application/json`), `Content-Disposition: attachment; filename="<take>.<ext>"` and
        `X-Content-SHA256`: the hex SHA-256 of the file, as `sha256sum` prints it. An ASF/AMC
        take (two files) is answered as `multipart/mixed` with the parts `asf` and `amc`, each
        with its own `Content-Disposition` (file name `<take>.asf`, `<take>.amc`) and
        `X-Content-SHA256`; the answer's `X-Content-SHA256` is then the SHA-256 over each
        part's name, a zero byte and the part's SHA-256 (32 bytes), in that order (the take
        summary's `original.sha256`). `?part=asf` or `?part=amc` answers that file alone.
        404 `no_original` for a take stored without one, the message saying why: uploaded
        before this store kept originals, or stored while `store.keep_originals` was off (or
        indexed with `mocapdb index --no-originals`). 422 `original_too_large` when the
        original's recorded size would make the request hold more than
        `server.max_request_memory_bytes` (checked before it is decompressed).
      parameters:
        - {name: part, in: query, schema: {type: string, enum: [asf, amc, file]}, description: "one part of the original (ASF/AMC: asf or amc; other formats: file)"}
      responses:
        "200":
          description: The uploaded bytes.
          headers:
            X-Content-SHA256: {schema: {type: string, pattern: "^[0-9a-f]{64}$"}, description: "SHA-256 of what is answered (see above)"}
            Content-Disposition: {schema: {type: string}}
          content:
            application/octet-stream:
              schema: {type: string, format: binary, description: C3D}
            text/plain:
              schema: {type: string, description: "BVH, or one part of an ASF/AMC take"}
            application/json:
              schema: {type: object, description: "JSON frames as uploaded (not re-serialised)"}
            multipart/mixed:
              schema: {type: string, description: "ASF/AMC: parts asf and amc"}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "421": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
  /v1/takes/{id}/signature:
    parameters:
      - {name: id, in: path, required: true, schema: {type: integer}}
    get:
      summary: The take's cluster transition signature (runs of frames per symbol)
      parameters:
        - {name: level, in: query, schema: {type: string, default: leaf}, description: "`leaf` or a tree depth the index was built with"}
      responses:
        "200":
          description: |
            Runs in frame order; `transitions` are the first frames of every run after the first.
            `level` is the token `?level=` takes (`leaf` or a depth).
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Signature"}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "421": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
  /v1/takes/{id}/suggestions:
    parameters:
      - {name: id, in: path, required: true, schema: {type: integer}}
    get:
      summary: Tags suggested for the take by its nearest tagged takes
      description: |
        The take (whole, or its middle 2,048 feature rows when longer) is searched against the
        takes of its body that carry a tag (refined search, one hit per take, the take itself
        excluded); the `k` nearest vote with weights 1, 1/2, 1/3, ... by rank, and each of their
        tags is suggested with its share of the vote as `confidence` and the takes that carry it.
        Tags the take carries already are not suggested. Nothing is applied: `PATCH
        /v1/takes/{id}` applies a tag. No tagged take: no suggestion (200).
      parameters:
        - {name: k, in: query, schema: {type: integer, minimum: 1, maximum: 50, default: 5}, description: Nearest tagged takes that vote.}
      responses:
        "200":
          description: The suggestions, best first.
          content:
            application/json:
              schema:
                allOf:
                  - type: object
                    required: [take, body]
                    properties:
                      take: {type: integer}
                      body: {type: string, description: The body searched.}
                  - {$ref: "#/components/schemas/Suggested"}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "421": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
  /v1/import:
    post:
      summary: A motion file as JSON frames over the model's markers (nothing is stored)
      description: At most 50,000 frames (413 `too_many_frames` beyond; ingest longer takes).
      parameters:
        - {name: format, in: query, schema: {type: string, enum: [c3d, bvh, json]}}
        - {name: name, in: query, schema: {type: string}}
        - {name: unit, in: query, schema: {type: string, enum: [cmu, mm, cm, m, inch]}, description: "BVH length unit; default: decided from the skeleton's size (`import.unit` of the take or of the import says which and why). A unit (this one, or the service's `import.unit`) that makes the performer shorter than 1.0 m or taller than 2.3 m, measured as the automatic decision measures it, is 422 `implausible_unit`, naming the height it implies and the unit that would make the performer human; nothing is stored."}
        - {name: unit_force, in: query, schema: {type: boolean, default: false}, description: "Take `unit` even when it makes the performer implausibly tall or short (the import report's `unit.reason` then says `forced`)."}
        - {name: profile, in: query, schema: {type: string}, description: "How joint or marker names are read: `auto` (default), `raw`, or a built-in profile (cmu-bvh, cmu-asf, bandai, mixamo, unity-humanoid, xsens-mvn, smpl, canonical, cmu-41, plug-in-gait) or the service's configured one"}
        - {name: body, in: query, schema: {type: string}, description: "The body the file goes to (`GET /v1/bodies`); default: the one its labels name (a skeleton rig: `canonical-humanoid`; a marker set: its own; a set a few points short of a body's model: that body, the points estimated). None fits: 422 `unknown_body`, naming what the labels read as and what the nearest body lacks; several: 422 `ambiguous_body`."}
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema: {type: string, format: binary}
          application/json:
            schema: {$ref: "#/components/schemas/Frames"}
      responses:
        "200":
          description: The frames.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Imported"}
        "400": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "421": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /v1/compress:
    post:
      summary: Compress a motion file, decode it, and report the error made (nothing is stored)
      description: |
        The same codec as ingest. `frame_error_mm` is each frame's RMS per-marker error of the
        decoded take against the file, the quantity the tolerance bounds. At most 50,000 frames
        (413 `too_many_frames` beyond).
      parameters:
        - {name: format, in: query, schema: {type: string, enum: [c3d, bvh, json]}}
        - {name: name, in: query, schema: {type: string}}
        - {name: unit, in: query, schema: {type: string, enum: [cmu, mm, cm, m, inch]}, description: "BVH length unit; default: decided from the skeleton's size (`import.unit` of the take or of the import says which and why). A unit (this one, or the service's `import.unit`) that makes the performer shorter than 1.0 m or taller than 2.3 m, measured as the automatic decision measures it, is 422 `implausible_unit`, naming the height it implies and the unit that would make the performer human; nothing is stored."}
        - {name: unit_force, in: query, schema: {type: boolean, default: false}, description: "Take `unit` even when it makes the performer implausibly tall or short (the import report's `unit.reason` then says `forced`)."}
        - {name: profile, in: query, schema: {type: string}, description: "How joint or marker names are read: `auto` (default), `raw`, or a built-in profile (cmu-bvh, cmu-asf, bandai, mixamo, unity-humanoid, xsens-mvn, smpl, canonical, cmu-41, plug-in-gait) or the service's configured one"}
        - {name: body, in: query, schema: {type: string}, description: "The body the file goes to (`GET /v1/bodies`); default: the one its labels name (a skeleton rig: `canonical-humanoid`; a marker set: its own; a set a few points short of a body's model: that body, the points estimated). None fits: 422 `unknown_body`, naming what the labels read as and what the nearest body lacks; several: 422 `ambiguous_body`."}
        - {name: tolerance_mm, in: query, schema: {type: number, minimum: 0.01}, description: "at least 0.01 mm, at most the model's tolerance (the default)"}
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema: {type: string, format: binary}
          application/json:
            schema: {$ref: "#/components/schemas/Frames"}
      responses:
        "200":
          description: Both takes, the sizes and the error.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Compressed"}
        "400": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "421": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /v1/search:
    post:
      summary: k nearest subsequences to a query motion (cluster transition signatures)
      description: |
        The query is JSON frames (all markers, or principal and root markers only) or a stored
        take's frame range. It is classified and turned into a signature as indexed takes were;
        hits come from the n-gram index verified by approximate substring matching. By default
        (`refine: true`) the index's best `candidates` hits are then re-ranked by subsequence DTW
        over the takes' principal-marker trajectories (normalised: pelvis-relative,
        heading-free, with the turn and the travel forwards and sideways per metre of pose
        motion; about 15 rows a second, a query over 64 rows aligned at a coarser rate; a step
        that warps time costs 1.75 times a diagonal one, in proportion for a take shorter than
        the query; the principal markers' left/right counterparts are compared too, so left and
        right stay distinct unless `mirror` asks for the mirror image),
        within `budget_ms`; each refined hit carries its
        DTW cost and its alignment to the query (warp path, speed ratio per segment). Every hit
        carries the edit script of its signature against the query's. Bounds: `k` 1-100,
        `candidates` 1-1000, `budget_ms` above 0 and at most 10000, a refined query at most
        2048 feature rows (about 136 s), `takes` at most 10000 ids (422 `invalid_parameter` or
        `query_too_long` beyond them). `tags` (all of them, at most 8; 422 `invalid_tags`) and
        `name_prefix` (at most 256 bytes) restrict the candidates before anything is ranked, as
        `takes` does (with both, a take must pass both): the k hits are the k best of the takes
        admitted.
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: "#/components/schemas/SearchRequest"}
      responses:
        "200":
          description: Hits, best first, and the query's signature.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/SearchResponse"}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "421": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
  /v1/calibrations:
    get:
      summary: List the stored performer calibrations of a body
      parameters:
        - {$ref: "#/components/parameters/Body"}
      responses:
        "200":
          description: Every calibration, by name, and the store's limit.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/CalibrationList"}
        "422": {$ref: "#/components/responses/Error"}
    post:
      summary: Calibrate a performer on a short segment with every model marker
      description: |
        Fits a residual model of the served model's estimate from principal markers on a
        segment of one performer captured with the full marker set (a stored take's frame
        range, or frames in the body), and stores it under `name`. Later estimates of that
        performer from the principal markers alone use it with
        `POST /v1/estimate?calibration=NAME`. `affine` (default) is the mean residual plus a
        ridge-regressed slope on the principal markers; `offset` is the mean residual alone
        (better when the segment is not like the motion it will correct: BENCHMARKS.md). At most
        12,000 frames; at most 1,000 calibrations per store. A calibration belongs to the model
        it was fitted with. Needs the bearer token when tokens are configured.
      security: [{bearer: []}]
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: "#/components/schemas/CalibrationRequest"}
      responses:
        "201":
          description: Stored; `Location` names it.
          headers:
            Location: {schema: {type: string}}
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Calibration"}
        "400": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "507": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /v1/calibrations/{name}:
    parameters:
      - {name: name, in: path, required: true, schema: {type: string, pattern: "^[A-Za-z0-9._-]{1,64}$"}}
    get:
      parameters:
        - {$ref: "#/components/parameters/Body"}
      summary: One calibration's summary
      responses:
        "200":
          description: The calibration.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Calibration"}
        "404": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
    delete:
      parameters:
        - {$ref: "#/components/parameters/Body"}
      summary: Delete a calibration
      security: [{bearer: []}]
      responses:
        "204": {description: Deleted.}
        "401": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
  /v1/backup:
    get:
      summary: An online backup of every body's store, streamed as a tar archive
      description: |
        One ustar archive of everything needed to rebuild the service's stores: for each body
        its take records, names, import decisions, tags, originals, compressed frames,
        calibrations, the served and previous model generations and the schema version, and
        the body folder's `body.json` / `model.bin`; then `manifest.json` (every entry with its
        SHA-256, and per store its body, generation, fingerprint and takes) and
        `manifest.sha256`. Consistent: every take acknowledged before the request began, and
        not deleted while it ran, is in it whole; uploads, deletes and reads go on meanwhile,
        a model switch waits for it. Streamed with bounded memory (about 6 MiB, whatever the
        stores hold); one backup at a time. A failure after the first byte ends the transfer
        early, and the truncated archive is refused by `mocapdb verify-backup` and
        `mocapdb restore ARCHIVE --store DIR`, which builds the stores again.
      security: [{bearer: []}]
      responses:
        "200":
          description: The archive.
          content:
            application/x-tar:
              schema: {type: string, format: binary}
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
components:
  securitySchemes:
    bearer: {type: http, scheme: bearer}
  parameters:
    Body:
      name: body
      in: query
      required: false
      description: "A body of the service (`GET /v1/bodies`): `cmu-41`, `canonical-humanoid`, ... Default: the first body. A name the service does not hold is 422 `unknown_body`; a body without a model yet, where the request needs one, 409 `no_model`."
      schema: {type: string}
  responses:
    Error:
      description: Bad input (4xx), or a busy service (503, code `timeout`, with `Retry-After` in seconds); the message names the problem.
      headers:
        Retry-After: {description: "On 503 only: seconds to wait before retrying.", schema: {type: integer}}
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
  schemas:
    Error:
      type: object
      required: [error]
      properties:
        error:
          type: object
          required: [code, message]
          properties:
            code: {type: string, example: unknown_markers}
            message: {type: string}
    Health:
      type: object
      required: [status]
      properties:
        status: {type: string, enum: [alive]}
    Ready:
      type: object
      required: [status, model_leaves, schema_version, writable, min_free_bytes]
      properties:
        status:
          type: string
          enum: [ready, read_only]
          description: "`read_only` when a store takes no writes (its disk is under `store.min_free_bytes`, or a write failed): reads, search and estimate are served; writes are 507 `insufficient_storage`."
        model_leaves: {type: integer}
        schema_version: {type: integer}
        writable: {type: boolean}
        free_bytes: {type: [integer, "null"], description: "Bytes free on the stores' disks (the least of them)."}
        min_free_bytes: {type: integer, description: "The free space a write must leave (`store.min_free_bytes`)."}
        not_writable_because: {type: [string, "null"]}
        features:
          type: string
          enum: [idle, loading_postings, loading_features, loaded, failed]
          description: "Where the background load of the indexes is (the least advanced body's): `loading_postings` (every search waits), `loading_features` (refined searches wait), `loaded`, `idle` (nothing loaded; searches read the store). A search waits up to 10 s for what it needs, then is answered 503 `loading` with `Retry-After`. A failed load makes this answer 503."
        features_takes_loaded: {type: integer, description: "Takes whose window descriptors are made, every body's."}
        features_takes: {type: integer, description: "Takes stored when the load began making descriptors, every body's (those given descriptors when written count as made)."}
    RetrainRequest:
      type: object
      additionalProperties: false
      properties:
        tolerance_mm: {type: number, minimum: 0.5, maximum: 1000}
        dim: {type: integer, minimum: 1, maximum: 64}
        min_leaf_frames: {type: integer, minimum: 2, maximum: 100000}
        sample_takes: {type: integer, minimum: 1, description: "Train on at most this many takes (a seeded sample); every take is re-encoded."}
        max_training_frames: {type: integer, minimum: 1, maximum: 2000000, description: "Train on takes of at most this many frames in all (a seeded sample by take when the store holds more; the training set is held in memory). Default and most 2,000,000."}
        seed: {type: integer, minimum: 0}
    Job:
      type: object
      required: [id, kind, state, phase, progress, started_unix_s]
      properties:
        id: {type: integer}
        kind: {type: string, enum: [retrain, rollback]}
        state: {type: string, enum: [running, succeeded, failed, interrupted], description: "`interrupted`: the service stopped while the job ran; nothing it was building was switched in (bodies it had switched before stay switched), and `POST /v1/model/retrain` starts again (a retrain does not resume mid-training)."}
        phase: {type: string, enum: [training, encoding, switching, done]}
        progress:
          type: object
          required: [done, total]
          properties:
            done: {type: integer}
            total: {type: integer}
        started_unix_s: {type: integer}
        result:
          description: "Once succeeded: `bodies`, one report per body trained (`body`, old and new generation, fingerprints, leaves, takes encoded (from originals / decoded frames, carried at the switch), compression ratio old vs new per take and overall, the training report), and `skipped`, the bodies left alone and why."
          type: [object, "null"]
          properties:
            bodies: {type: array, items: {type: object, required: [body], properties: {body: {type: string}}}}
            skipped: {type: array, items: {type: object, required: [body, reason], properties: {body: {type: string}, reason: {type: string}}}}
        error:
          type: [object, "null"]
          properties:
            code: {type: string}
            message: {type: string}
    JobList:
      type: object
      required: [jobs]
      properties:
        jobs:
          type: array
          description: The newest 100 jobs, newest first.
          items: {$ref: "#/components/schemas/Job"}
    BodyList:
      type: object
      required: [bodies]
      properties:
        bodies:
          type: array
          items:
            type: object
            required: [name, kind, default, model, takes, generation, markers, principal_markers, trained_on_takes]
            properties:
              name: {type: string, example: canonical-humanoid}
              kind: {type: string, enum: [skeleton, markers]}
              default: {type: boolean, description: "The body answering requests that name none and carry nothing to tell by."}
              model: {type: boolean, description: "Whether the body has a model. `false`: its takes were uploaded before the service had a model of their marker set; their frames, originals and tags are served, and `POST /v1/model/retrain` trains its first model once it holds 2 takes. Until then `markers` and `principal_markers` are empty, `generation` is null, and what needs a model (search, estimate, calibrations, the model endpoints) is 409 `no_model`."}
              takes: {type: integer}
              generation: {type: integer, nullable: true}
              markers: {type: array, items: {type: string}}
              principal_markers: {type: array, items: {type: string}}
              trained_on_takes: {type: integer}
    Model:
      type: object
      required: [body, markers, principal_markers, root_markers, leaves, depth, tolerance_mm, dim, trained_on, principal_indices, root_indices, bones, bones_source, rigid_bones]
      properties:
        body: {type: string, description: "The body whose model this is."}
        generation: {type: integer, description: "The model generation served (1 until the first retrain)."}
        previous_generation: {type: [integer, "null"], description: "The generation kept for rollback."}
        fingerprint: {type: [string, "null"], description: "FNV-1a of the served model file."}
        markers: {type: array, items: {type: string}}
        principal_markers: {type: array, items: {type: string}}
        root_markers: {type: array, items: {type: string}}
        leaves: {type: integer}
        leaves_above_tolerance: {type: integer, description: "Leaves holding a training frame above the tolerance (the tree could not split them further)."}
        rigid_bones: {type: array, items: {type: array, items: {type: string}, minItems: 2, maxItems: 2}, description: "The profile's bones the training set holds rigid (length varying by at most 3% within a take): estimates are held to the performer's lengths of these (see /v1/estimate's bone_lengths)."}
        depth: {type: integer}
        tolerance_mm: {type: number}
        dim: {type: integer}
        trained_on:
          type: object
          required: [takes, frames, names]
          properties:
            takes: {type: integer}
            frames: {type: integer}
            names: {type: array, items: {type: string}}
        principal_indices: {type: array, items: {type: integer}}
        root_indices: {type: array, items: {type: integer}}
        bones:
          type: array
          description: Index pairs into `markers` joined by a bone, for drawing figures.
          items: {type: array, items: {type: integer}, minItems: 2, maxItems: 2}
        bones_source:
          type: string
          enum: [profile, cmu41_markers, cmu_bvh_skeleton, cmu_asf_skeleton, rigidity]
        profile:
          type: object
          description: How the model reads its labels as a body.
          required: [name, kind, pairs]
          properties:
            name: {type: string, example: canonical-humanoid}
            kind: {type: string, enum: [skeleton, markers]}
            pairs:
              type: array
              description: Left/right counterparts, by label.
              items: {type: array, items: {type: string}, minItems: 2, maxItems: 2}
    LeafList:
      type: object
      required: [body, leaves]
      properties:
        body: {type: string}
        leaves:
          type: array
          items:
            type: object
            required: [id, depth, frames, max_error_mm]
            properties:
              id: {type: integer}
              depth: {type: integer}
              frames: {type: integer}
              max_error_mm: {type: number}
    LeafDetail:
      type: object
      required: [id, depth, frames, max_error_mm, labels, mean, axes, stddev_mm]
      properties:
        id: {type: integer}
        depth: {type: integer}
        frames: {type: integer}
        max_error_mm: {type: number}
        labels: {type: array, items: {type: string}}
        mean: {type: array, items: {type: number}, description: "3·markers coordinates, local frame"}
        axes: {type: array, items: {type: array, items: {type: number}}, description: "d unit vectors over 3·markers"}
        stddev_mm: {type: array, items: {type: number}}
    Signature:
      type: object
      required: [id, level, frames, runs, transitions]
      properties:
        id: {type: integer}
        level: {type: string}
        frames: {type: integer}
        runs:
          type: array
          items:
            type: object
            required: [symbol, from, to]
            properties:
              symbol: {type: integer}
              from: {type: integer}
              to: {type: integer}
        transitions: {type: array, items: {type: integer}}
    Imported:
      type: object
      required: [body, name, fps, labels, frames, import]
      properties:
        body: {type: string, description: "The body whose points the frames are over."}
        name: {type: string}
        fps: {type: number}
        labels: {type: array, items: {type: string}}
        frames: {type: array, items: {type: array, items: {type: number, nullable: true}}}
        import: {$ref: "#/components/schemas/ImportInfo"}
    Compressed:
      type: object
      required: [body, name, fps, labels, frames, tolerance_mm, raw_bytes, compressed_bytes, ratio, max_error_mm, rms_error_mm, frame_error_mm, original, decoded]
      properties:
        body: {type: string, description: "The body whose model compressed the take."}
        name: {type: string}
        fps: {type: number}
        labels: {type: array, items: {type: string}}
        frames: {type: integer}
        tolerance_mm: {type: number}
        raw_bytes: {type: integer}
        compressed_bytes: {type: integer}
        ratio: {type: number}
        max_error_mm: {type: number}
        rms_error_mm: {type: number}
        frame_error_mm: {type: array, items: {type: number}}
        original: {type: array, items: {type: array, items: {type: number, nullable: true}}}
        decoded: {type: array, items: {type: array, items: {type: number, nullable: true}}}
    Frames:
      type: object
      required: [labels, frames]
      properties:
        labels:
          type: array
          items: {type: string}
          description: The markers of each frame, a subset of the model's markers.
        fps: {type: number, default: 120, minimum: 1, maximum: 10000}
        performer:
          type: string
          maxLength: 256
          description: Who was captured (an upload keeps it as `import.performer`; leave-one-performer-out evaluation and the shrinkage's cross-validation group takes by it). Trimmed; blank or with control characters is 422.
        frames:
          type: array
          description: Per frame, 3 coordinates (x, y, z in mm, at most 1e7 in magnitude) per label; null marks a missing coordinate. How many frames one request may carry follows from `server.max_request_memory_bytes` (413 `over_memory_budget` names the number).
          items:
            type: array
            items: {type: number, nullable: true}
    EstimatedFrame:
      type: object
      required: [leaf, method, pose, expected_error_mm, mix, low_confidence]
      properties:
        leaf: {type: integer, nullable: true}
        method: {type: string, enum: [measured, principal_map, subspace_fit, undecided, filled], description: "`filled`: a sample of the frame came from a gap fill."}
        pose:
          type: array
          description: 3 coordinates per model marker (mm, world); null where undecided.
          items: {type: number, nullable: true}
        expected_error_mm: {$ref: "#/components/schemas/SampleErrors"}
        mix: {$ref: "#/components/schemas/SampleMix"}
        low_confidence: {$ref: "#/components/schemas/LowConfidence"}
    SampleErrors:
      type: array
      description: "Per model marker, the error expected of its sample (mm, 3-D distance, to 0.01): 0 where measured; for an estimated sample, the RMS error of the same fill where samples of the same marker were hidden and known; null where that is unknown or the sample missing."
      items: {type: number, minimum: 0, nullable: true}
    SampleMix:
      type: array
      description: "Per model marker, null where the sample was measured (or is missing); else the shares of the marker's own trajectory, the take's other markers and the model in its estimate, [time, take, model], to 0.01, summing to 1 (less in a resampled export, between a measured and a filled frame; all 0 where the filler kept no record, with the error unknown and the marker low-confidence)."
      items:
        type: array
        nullable: true
        minItems: 3
        maxItems: 3
        items: {type: number, minimum: 0, maximum: 1}
    LowConfidence:
      type: array
      description: "Indices (into `labels`) of the markers whose estimate in this frame is a guess the take could not check: its gap could not be simulated at its own length, or it has no measured frame around it and comes from the model alone (a marker never given)."
      items: {type: integer, minimum: 0}
    GapReport:
      type: object
      required: [marker, start, frames, kind, mix, expected_mm, simulated, low_confidence]
      properties:
        marker: {type: string}
        start: {type: integer, description: First missing frame.}
        frames: {type: integer, description: Frames missing.}
        kind: {type: string, enum: [interior, leading, trailing, isolated], description: "Which sides had measured frames: both, after only, before only, neither."}
        mix: {type: array, minItems: 3, maxItems: 3, items: {type: number}, description: "Mean share of time, take and model over the gap's samples."}
        expected_mm: {type: number, nullable: true, description: "RMS of the samples' expected errors, mm; null where none was measured."}
        simulated: {type: integer, description: Stretches of the take the gap was simulated on (hidden where the marker was seen).}
        low_confidence: {type: boolean, description: The gap could not be simulated at its own length (or at all).}
    EstimateResponse:
      type: object
      required: [body, labels, frames, undecided_frames, gaps]
      properties:
        body: {type: string, description: "The body whose model answered."}
        labels: {type: array, items: {type: string}}
        frames: {type: array, items: {$ref: "#/components/schemas/EstimatedFrame"}}
        undecided_frames: {type: array, items: {type: integer}}
        gaps: {type: array, items: {$ref: "#/components/schemas/GapReport"}, description: "Every gap with measured frames around it, in marker then frame order."}
    Tag:
      type: string
      pattern: "^[A-Za-z0-9_.:/-]{1,64}$"
      description: "1 to 64 bytes of ASCII letters, digits and `_ - . : /`; case is kept (and matters)."
    TagsPatch:
      type: object
      additionalProperties: false
      properties:
        tags: {type: array, maxItems: 32, items: {$ref: "#/components/schemas/Tag"}, description: The new set.}
        add: {type: array, items: {$ref: "#/components/schemas/Tag"}}
        remove: {type: array, items: {$ref: "#/components/schemas/Tag"}}
    TakeSummary:
      type: object
      required: [id, name, fps, frames, classified_frames, source, original, tags, content_sha256, body, model]
      properties:
        body: {type: string, description: "The body holding the take (`GET /v1/bodies`)."}
        model: {type: boolean, description: "Whether its body has a model (`false`: frames are read from the original; search and estimates wait for the body's first retrain)."}
        tags: {type: array, items: {$ref: "#/components/schemas/Tag"}, description: Sorted.}
        content_sha256: {type: string, nullable: true, pattern: "^[0-9a-f]{64}$", description: "SHA-256 of the upload (as `original.sha256`); null for a take stored before hashes were kept and without an original."}
        id: {type: integer}
        name: {type: string}
        fps: {type: number}
        frames: {type: integer}
        classified_frames: {type: integer, description: Frames with root and principal markers present.}
        source: {type: string}
        original:
          nullable: true
          description: "The uploaded bytes kept with the take (GET /v1/takes/{id}/original); null when none were."
          allOf: [{$ref: "#/components/schemas/OriginalSummary"}]
    OriginalSummary:
      type: object
      required: [format, bytes, stored_bytes, sha256]
      properties:
        format: {type: string, enum: [c3d, bvh, amc, json], description: "amc: the ASF/AMC pair"}
        bytes: {type: integer, description: Bytes uploaded (over both files of an ASF/AMC take).}
        stored_bytes: {type: integer, description: "Bytes the store keeps for them (zstd)."}
        sha256: {type: string, pattern: "^[0-9a-f]{64}$", description: "The download's X-Content-SHA256."}
    TakeDetail:
      allOf:
        - {$ref: "#/components/schemas/TakeSummary"}
        - type: object
          required: [import]
          properties:
            import:
              nullable: true
              description: What import decided; null for takes stored before it was kept.
              allOf: [{$ref: "#/components/schemas/ImportInfo"}]
            suggestions: {$ref: "#/components/schemas/Suggested"}
            suggestions_error: {$ref: "#/components/schemas/SuggestionsError"}
    Suggested:
      type: object
      description: The nearest tagged takes of a take and the tags they suggest.
      required: [tagged_takes, neighbours, suggestions]
      properties:
        tagged_takes: {type: integer, description: Takes of the body carrying a tag (the take itself not counted).}
        neighbours:
          type: array
          description: The nearest tagged takes, nearest first.
          items:
            type: object
            required: [take, name, cost, tags]
            properties:
              take: {type: integer}
              name: {type: string}
              cost: {type: number, description: The refined search's cost of the match (mm per query row).}
              tags: {type: array, items: {type: string}}
        suggestions:
          type: array
          description: Best first.
          items:
            type: object
            required: [tag, confidence, from]
            properties:
              tag: {type: string}
              confidence: {type: number, minimum: 0, maximum: 1, description: "Share of the rank-weighted vote (1: every neighbour carries it)."}
              from: {type: array, items: {type: integer}, description: "The neighbours carrying it, nearest first."}
    SuggestionsError:
      type: object
      description: Why an upload's `?suggest=true` answered no suggestions (the take is stored).
      required: [code, message]
      properties:
        code: {type: string}
        message: {type: string}
    ImportInfo:
      type: object
      required: [format, unit, profile, canonical, lacking, source_points]
      properties:
        format: {type: string, enum: [c3d, bvh, amc, json]}
        unit:
          type: object
          nullable: true
          required: [unit, mm_per_unit, decided_by, reason, height_m]
          properties:
            unit: {type: string, enum: [cmu, mm, cm, m, inch]}
            mm_per_unit: {type: number}
            decided_by: {type: string, enum: [explicit, file, skeleton]}
            reason: {type: string}
            height_m: {type: number, nullable: true, description: "The performer's estimated standing height in this unit, when the unit was decided from the skeleton or given (measured the same way: the leg, else the pose's extent); null for a unit the file states."}
        profile: {type: string, nullable: true, description: "The profile that read the labels; null: kept as they are."}
        canonical: {type: boolean, description: Joint names were mapped onto the canonical humanoid.}
        lacking: {type: array, items: {type: string}, description: Canonical joints the rig does not have.}
        source_points: {type: integer}
        estimated:
          type: array
          items: {type: string}
          description: "The body's points the file lacked (a rig without toe joints), estimated by the model in every frame when the take was stored: at most a quarter of the model's points, never a root point. Absent when none."
        performer:
          type: string
          description: The performer the source names (a C3D file's one SUBJECTS:NAMES entry, none when it names several; a JSON body's `performer`). Absent when the source does not say.
    TakeList:
      type: object
      required: [takes, total, offset, limit, next]
      properties:
        takes: {type: array, items: {$ref: "#/components/schemas/TakeSummary"}}
        total: {type: integer, description: "Takes the filter admits, over all pages."}
        offset: {type: integer, description: Position of the page's first take among them.}
        limit: {type: integer}
        next: {type: string, nullable: true, description: "The `cursor` of the next page; null on the last."}
    Ingested:
      type: object
      required: [body, model, id, name, frames, classified_frames, signature_length, compressed_bytes, compression_ratio, max_frame_rms_mm, tags, content_sha256]
      properties:
        body: {type: string, description: "The body the take went to."}
        model: {type: boolean, description: "Whether that body has a model. `false`: the take waits for the body's first retrain (its original kept whatever `store.keep_originals` says; classified frames, signature and compressed figures are 0 until then)."}
        tags: {type: array, items: {$ref: "#/components/schemas/Tag"}}
        content_sha256: {type: string, pattern: "^[0-9a-f]{64}$"}
        id: {type: integer}
        name: {type: string}
        frames: {type: integer}
        classified_frames: {type: integer}
        signature_length: {type: integer}
        compressed_bytes: {type: integer}
        compression_ratio: {type: number}
        max_frame_rms_mm: {type: number}
        import: {$ref: "#/components/schemas/ImportInfo"}
        suggestions: {$ref: "#/components/schemas/Suggested"}
        suggestions_error: {$ref: "#/components/schemas/SuggestionsError"}
    TakeFrames:
      type: object
      required: [id, name, labels, fps, from, to, frames]
      properties:
        id: {type: integer}
        name: {type: string}
        labels: {type: array, items: {type: string}}
        fps: {type: number}
        from: {type: integer}
        to: {type: integer}
        frames:
          type: array
          items:
            type: array
            items: {type: number, nullable: true}
        expected_error_mm: {type: array, items: {$ref: "#/components/schemas/SampleErrors"}, description: "With fill=true: per frame."}
        mix: {type: array, items: {$ref: "#/components/schemas/SampleMix"}, description: "With fill=true: per frame."}
        low_confidence: {type: array, items: {$ref: "#/components/schemas/LowConfidence"}, description: "With fill=true: per frame."}
        gaps: {type: array, items: {$ref: "#/components/schemas/GapReport"}, description: "With fill=true: the take's gaps with a frame in the range (frames at the take's own rate)."}
    SearchRequest:
      type: object
      properties:
        frames: {$ref: "#/components/schemas/Frames"}
        take: {type: integer, description: A stored take's id (instead of frames).}
        from: {type: integer}
        to: {type: integer}
        k: {type: integer, minimum: 1, maximum: 100, default: 5}
        max_distance: {type: integer, description: Largest edit distance; default half the query's signature length.}
        level: {type: integer, default: 0, description: "Index level to start at: 0 = leaves, 1 = a coarser tree level."}
        refine: {type: boolean, default: true, description: "Re-rank the index's candidates by DTW over feature trajectories; false: the index's ranking."}
        candidates: {type: integer, minimum: 1, maximum: 1000, default: 32, description: Index hits refined at most (refined searches only).}
        budget_ms: {type: number, minimum: 0, exclusiveMinimum: true, maximum: 10000, default: 20, description: "Time budget of the refine step; candidates past it stay unrefined (ranked after the refined ones)."}
        align: {type: boolean, default: true, description: Compute each refined hit's warp path.}
        exclude_self: {type: boolean, default: false, description: "With `take`: never return the query's own take."}
        takes: {type: array, maxItems: 10000, items: {type: integer}, description: Only these takes are searched.}
        tags: {type: array, maxItems: 8, items: {$ref: "#/components/schemas/Tag"}, description: Only takes carrying all of these are searched.}
        name_prefix: {type: string, maxLength: 256, description: Only takes whose name starts with this are searched.}
        body: {type: string, description: "The body searched (`GET /v1/bodies`); default: the stored take's, or the one the frames' labels name."}
        mirror: {type: boolean, default: false, description: "Also search the query's mirror image (left and right swapped: a left-hand wave as a right-hand one); hits that match it have `mirrored: true`. Without it, left and right stay distinct. Refined searches only (422 `invalid_parameter` otherwise)."}
        parts:
          type: array
          maxItems: 8
          items: {type: string, enum: [arms, legs, left_arm, right_arm, left_leg, right_leg, torso, head]}
          description: "Compare only these parts of the body (the window candidates and the alignment use their joints among the search features; the legs also bring the turn and travel). A part the body has none of, or an unknown name, is a 422 `unknown_part` whose message lists the body's parts. Refined searches only."
    SearchHit:
      type: object
      required: [take, name, from, to, distance, cost, level]
      properties:
        take: {type: integer}
        name: {type: string}
        from: {type: integer}
        to: {type: integer}
        distance: {type: integer, description: "Edit distance of the index's match (for a refined hit: of the candidate it came from)."}
        cost: {type: number}
        level: {type: string}
        dtw_cost: {type: number, description: "Refined hits: DTW cost per query feature row (Euclidean distance of the feature rows: principal markers and motion channels, mm; a warping step counts 1.75 times; a query over 64 rows, per row of the coarser rate it was aligned at). Comparable between hits of one search, not across searches."}
        edits: {type: string, description: "Edit script from the query's signature to the hit's runs: `=` same symbol, `s` substituted, `d` query symbol missing, `i` extra hit symbol, each with a count (`=3 s1 =2`)."}
        mirrored: {type: boolean, description: "Present (true) when the hit matched the query's mirror image (`mirror: true`)."}
        parts:
          type: array
          description: "With `parts`: each part's mean distance (mm) between the query's and the hit's feature values along the warp path, best first."
          items:
            type: object
            required: [part, cost]
            properties:
              part: {type: string}
              cost: {type: number}
        alignment:
          type: object
          description: How a refined hit lines up with the query, so it can be retimed to it.
          required: [path, segments, speed_ratio]
          properties:
            path:
              type: array
              description: "[query frame, hit frame] pairs along the warp path (at most 64, evenly subsampled)."
              items: {type: array, items: {type: integer}, minItems: 2, maxItems: 2}
            segments:
              type: array
              description: The path cut into pieces of about a second of the query (at most 16).
              items:
                type: object
                required: [query_from, query_to, hit_from, hit_to, speed_ratio]
                properties:
                  query_from: {type: integer}
                  query_to: {type: integer}
                  hit_from: {type: integer}
                  hit_to: {type: integer}
                  speed_ratio: {type: number, description: "The hit's duration over the query's (above 1: the hit is slower)."}
            speed_ratio: {type: number}
    SearchResponse:
      type: object
      required: [body, hits, query_signature, query_frames]
      properties:
        body: {type: string, description: "The body searched: only its takes are hits."}
        hits: {type: array, items: {$ref: "#/components/schemas/SearchHit"}}
        query_signature: {type: array, items: {type: integer}}
        query_frames: {type: integer}
        refine:
          type: object
          description: What refinement did (refined searches only).
          required: [candidates, regions, aligned, pruned_by_bound, abandoned, budget_exhausted, filter_ms, refine_ms]
          properties:
            candidates: {type: integer}
            regions: {type: integer}
            aligned: {type: integer}
            pruned_by_bound: {type: integer}
            abandoned: {type: integer}
            budget_exhausted: {type: boolean}
            filter_ms: {type: number}
            refine_ms: {type: number}
    CalibrationRequest:
      type: object
      required: [name]
      additionalProperties: false
      properties:
        name: {type: string, pattern: "^[A-Za-z0-9._-]{1,64}$"}
        take: {type: integer, minimum: 0, description: "A stored take's id (with from/to); or give frames."}
        from: {type: integer, minimum: 0}
        to: {type: integer, minimum: 1}
        frames: {$ref: "#/components/schemas/Frames"}
        method: {type: string, enum: [affine, offset], default: affine}
        body: {type: string, description: "The body whose model it is fitted with and whose store keeps it; default: the take's, or the frames'."}
    Calibration:
      type: object
      required: [name, model_fingerprint, current_model, created_unix_s, method, source, frames, segment_rms_before_mm, segment_rms_after_mm, bones_measured]
      properties:
        name: {type: string}
        model_fingerprint: {type: string}
        current_model: {type: boolean, description: "Fitted with the served model (only then usable)."}
        created_unix_s: {type: integer}
        method: {type: string, enum: [affine, offset]}
        source:
          type: object
          required: [kind]
          properties:
            kind: {type: string, enum: [take, frames]}
            take: {type: integer}
            take_name: {type: string}
            from: {type: integer}
            to: {type: integer}
            frames: {type: integer}
        frames: {type: integer, description: "Complete frames fitted on."}
        segment_rms_before_mm: {type: number}
        segment_rms_after_mm: {type: number, description: "With the correction and the segment's bone lengths."}
        bones_measured: {type: integer, description: "The model's rigid bones whose length the segment measured; estimates with this calibration are held to them."}
    CalibrationList:
      type: object
      required: [calibrations, limit]
      properties:
        calibrations: {type: array, items: {$ref: "#/components/schemas/Calibration"}}
        limit: {type: integer}
