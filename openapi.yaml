openapi: 3.0.3
info:
  title: mocapdb
  version: "1"
  description: |
    Motion-capture database service: a trained model of poses (principal markers and a
    hierarchical piecewise-linear model), takes stored compressed within the model's error
    tolerance, and an index of cluster transition signatures for similar-motion search.

    Coordinates are millimetres in a right-handed, Z-up world frame. Errors are
    `{"error": {"code", "message"}}` with a 4xx status for bad input. Write endpoints
    (POST /v1/takes, DELETE /v1/takes/{id}) need `Authorization: Bearer <token>` when the
    service has tokens configured.
servers:
  - url: http://127.0.0.1:8080
paths:
  /healthz:
    get:
      summary: Liveness
      responses:
        "200":
          description: The process is up.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Health"}
  /readyz:
    get:
      summary: Readiness (model loaded, store open at the current schema version)
      responses:
        "200":
          description: Ready.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Ready"}
  /metrics:
    get:
      summary: Prometheus metrics (request counts and latency by route; takes, frames, index size)
      responses:
        "200":
          description: Prometheus text exposition format.
          content:
            text/plain:
              schema: {type: string}
  /v1/model:
    get:
      summary: The loaded model
      responses:
        "200":
          description: Markers, principal markers, leaves, depth, tolerance, dimension, training summary.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Model"}
  /v1/estimate:
    post:
      summary: Full poses from principal-marker frames (or frames with gaps)
      description: |
        Each frame is classified by the model's tree from its principal markers and completed by
        the leaf's linear map (§5.2); frames missing some principal markers are completed by a
        least-squares fit in the best leaf's subspace. The root markers must be among `labels`.
        Given markers are returned as measured.
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: "#/components/schemas/Frames"}
      responses:
        "200":
          description: One completed pose per frame.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/EstimateResponse"}
        "400": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
components:
  responses:
    Error:
      description: Bad input; the message names the problem.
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
      required: [status, model_leaves]
      properties:
        status: {type: string, enum: [ready]}
        model_leaves: {type: integer}
    Model:
      type: object
      required: [markers, principal_markers, root_markers, leaves, depth, tolerance_mm, dim, trained_on]
      properties:
        markers: {type: array, items: {type: string}}
        principal_markers: {type: array, items: {type: string}}
        root_markers: {type: array, items: {type: string}}
        leaves: {type: integer}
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
    Frames:
      type: object
      required: [labels, frames]
      properties:
        labels:
          type: array
          items: {type: string}
          description: The markers of each frame, a subset of the model's markers.
        fps: {type: number, default: 120}
        frames:
          type: array
          description: Per frame, 3 coordinates (x, y, z in mm) per label; null marks a missing coordinate.
          items:
            type: array
            items: {type: number, nullable: true}
    EstimatedFrame:
      type: object
      required: [leaf, method, pose]
      properties:
        leaf: {type: integer, nullable: true}
        method: {type: string, enum: [measured, principal_map, subspace_fit, undecided]}
        pose:
          type: array
          description: 3 coordinates per model marker (mm, world); null where undecided.
          items: {type: number, nullable: true}
    EstimateResponse:
      type: object
      required: [labels, frames, undecided_frames]
      properties:
        labels: {type: array, items: {type: string}}
        frames: {type: array, items: {$ref: "#/components/schemas/EstimatedFrame"}}
        undecided_frames: {type: array, items: {type: integer}}
