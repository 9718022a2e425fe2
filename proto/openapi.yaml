openapi: 3.1.0
info:
  title: clearance
  version: "1"
  summary: Distance to collision for planar manipulators, with a calibrated lower bound.
  description: |
    A Gaussian process with the forward-kinematics kernel, fitted to noisy distance readings of
    a planar arm among convex obstacles, answers the distance to collision with a standard
    deviation and a one-sided lower bound `distance - z * std`, `z = Phi^-1(confidence)`.
    Where that bound falls below a threshold (`mode: hybrid`) the answer comes from averaged
    oracle (sensor) readings instead.

    This document is the HTTP contract (v1) of the service; the project's integration tests
    (`crates/service/tests/integration/contract.rs`) keep it equal to the routes of the server
    and check the server's real answers against these schemas. The README's "Operations"
    section describes running it.

    Every error answer has the body `{"error": {"code": "snake_case_code", "message": "..."}}`.
    A client's mistake is a 4xx and never changes stored state.

    Compression (API v1.1): every answer is gzip-compressed (`Content-Encoding: gzip`,
    `Vary: Accept-Encoding`) when the request sends `Accept-Encoding: gzip` and the body is
    larger than 32 bytes. A request body may be sent gzip-compressed with
    `Content-Encoding: gzip` (or `x-gzip`; `identity` is no encoding); `--body-limit` bounds
    both the compressed and the decoded bytes, so a body that decodes past the limit is 413
    `body_too_large`. Every member of a gzip body is decoded (RFC 1952 allows several, one
    after the other); bytes after a member that are not another member, like a truncated
    member, make the body 400 `invalid_encoding`. Another `Content-Encoding` is 415
    `unsupported_encoding`.

    Memory across requests: every body being read or waiting for its answer is held in one
    budget (`--max-body-memory-mb`, decoded bytes), reserved before the bytes are kept (a
    declared `Content-Length` at once, a gzip body's decoded bytes as they come out of the
    decoder). A body that finds the budget spent is answered 503 `overloaded` with
    `Retry-After` at once, its connection closed; one larger than the budget could ever hold
    is 413 `body_too_large`. Parsing is bounded too: a batch body stops at one configuration
    more than `--max-batch` (413 `batch_too_large`) and at a configuration of more than 256
    values (422), before they are allocated; a spec stops at 1,048,576 JSON values (413
    `too_costly`).

    Error messages write a number of more than 17 significant digits in exponent form
    (`1e308`, not 309 digits).

    Binary batches (API v1.1): `POST .../query` and `POST .../samples` take their body as
    MessagePack (`Content-Type: application/msgpack`; `application/x-msgpack` and
    `application/vnd.msgpack` are read too) as well as JSON, and answer in msgpack when
    `Accept` prefers it (a msgpack type with a higher `q` than JSON's, or the same `q` where
    JSON matches only through a wildcard; no `Accept`, `*/*` and `application/*` mean JSON).
    An `Accept` that takes neither is 406 `not_acceptable`; another `Content-Type` is 415.
    Error answers are JSON in every case. The msgpack body is a map with the JSON body's keys;
    every float64 array is a `Tensor`: `{"shape": [n, dof], "data": bin}` for configurations
    and gradients, `{"shape": [n], "data": bin}` for `distance`, `std`, `lower_bound` and
    `distances`, `data` the values as little-endian IEEE 754 binary64 in row-major order
    (numpy: `np.frombuffer(t["data"], "<f8").reshape(t["shape"])`); `source` is an array of
    strings. Plain msgpack arrays of numbers are read where a tensor is expected. The numbers
    are the JSON answer's bit for bit, and a NaN or infinity that msgpack can carry is refused
    by the same validation (422). A body that is not msgpack (truncated, a reserved marker,
    bytes after the value, such as a JSON body sent as msgpack) is 400 `malformed_body`;
    msgpack of the wrong shape (types, unknown or missing keys, a map key that is not a
    string, a `mode` given as a number rather than its name, a tensor whose data does not
    hold its shape) is 422 `invalid_body`. gzip applies to msgpack bodies as to JSON ones.
  license:
    name: MIT OR Apache-2.0
servers:
  - url: http://127.0.0.1:8080
    description: the default `clearance serve --listen`
security:
  - bearerAuth: []
tags:
  - name: environments
    description: Named environments (arm, obstacles, oracle, model).
  - name: queries
    description: Distance answers.
  - name: training
    description: Online training with measured samples.
  - name: operations
    description: Health, readiness and metrics; no token needed.
  - name: ui
    description: |
      UI endpoints of this server, outside the contract: the page at `/ui` (no token) and
      its data routes under `/ui/api/` (token, like `/v1`).

paths:
  /healthz:
    get:
      tags: [operations]
      operationId: health
      summary: 200 while the process runs.
      security: []
      responses:
        "200":
          description: The process is alive.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Health"
              example: {"status": "ok"}
        "405":
          $ref: "#/components/responses/MethodNotAllowed"
  /readyz:
    get:
      tags: [operations]
      operationId: ready
      summary: 200 once the store is open and every stored environment's model is loaded or quarantined.
      description: |
        An environment whose stored state cannot be loaded is quarantined (counted in
        `quarantined`, listed by `GET /v1/environments`) and does not hold the server back.
        503 `not_ready` until the start-up rebuild is done, and 503 `draining` from the moment
        a shutdown (SIGTERM) starts: the server still answers requests for `--drain-delay-ms`
        and finishes those in flight, but a load balancer should send no new ones. Each
        environment's own readiness is the `status` of its state. `store` says whether writes
        can reach the store: with a shared database (`--store`) that is gone, the server stays
        ready (it answers queries from memory) and reports `"store": "unavailable"`; its
        writes answer 503 `store_unavailable` until the database is back.
      security: []
      responses:
        "200":
          description: Ready to serve.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Health"
              example: {"status": "ready", "environments": 2, "store": "available"}
        "503":
          description: Still loading (`not_ready`) or shutting down (`draining`).
          headers:
            Retry-After:
              $ref: "#/components/headers/RetryAfter"
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              example: {"error": {"code": "not_ready", "message": "loading stored environments"}}
        "405":
          $ref: "#/components/responses/MethodNotAllowed"
  /metrics:
    get:
      tags: [operations]
      operationId: metrics
      summary: Prometheus text exposition.
      description: |
        Every family has `# HELP` and `# TYPE`; labels come from fixed sets. Request counts
        and latency histograms by method (a fixed set, `other` for the rest), route (the path
        template, `unmatched` for unknown paths) and status, requests in flight, requests
        shed, configurations answered by source (`model`, `oracle`, `exact`), oracle calls
        and failures, fit durations, build info and the standard `process_*` metrics. Per
        environment (present exactly while it exists): model version, training-set size,
        readiness, queries by mode and outcome, configurations answered, query latency, the
        configurations-per-query histogram and writes. `crates/service/src/server/metrics/mod.rs`
        documents each family.

        Like `/healthz` and `/readyz` it needs no token (scrapers carry none), so whoever can
        reach the port sees the environments' names in its labels (and their sizes and
        traffic, never their specs or data): where the names are not for everyone on the
        network, keep the port reachable only from inside it (the NetworkPolicy of
        `deploy/k8s/` admits the cluster's own namespaces only). Every `/v1` path, unknown ones
        included, needs the token first: without it an unknown route is 401, not 404.
      security: []
      responses:
        "200":
          description: Prometheus text format 0.0.4.
          content:
            text/plain:
              schema:
                type: string
              example: |
                # HELP clearance_model_version The model version an environment serves (starts at 1, +1 with every change of its model).
                # TYPE clearance_model_version gauge
                clearance_model_version{environment="arm7"} 3
        "405":
          $ref: "#/components/responses/MethodNotAllowed"

  /v1/environments:
    get:
      tags: [environments]
      operationId: listEnvironments
      summary: Every environment's state.
      responses:
        "200":
          description: The environments.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/EnvironmentList"
              example:
                environments: []
        "401":
          $ref: "#/components/responses/Unauthorized"
        "405":
          $ref: "#/components/responses/MethodNotAllowed"
        "503":
          $ref: "#/components/responses/Overloaded"
        "500":
          $ref: "#/components/responses/Internal"
        "504":
          $ref: "#/components/responses/OracleTimeout"

  /v1/environments/{name}:
    parameters:
      - $ref: "#/components/parameters/EnvironmentName"
    put:
      tags: [environments]
      operationId: putEnvironment
      summary: Create (201) or replace (200) an environment and train its first model.
      description: |
        Draws `training.samples` configurations uniformly within the joint limits, labels
        them with the oracle and trains the first model (a GP fitting the hyperparameters by
        the log marginal likelihood when they are null or omitted; a field choosing its
        smoothing by cross-validation when it is null) before answering. A replaced
        environment loses its samples and model.

        Safe retries and concurrency (v1.1): `Idempotency-Key`, `If-Match`,
        `If-None-Match: *`; the answer carries the new version's `ETag`.

        Training without holding the connection (v1.1): with `Prefer: respond-async` the
        spec is checked and admitted at once (the same 4xx as above), the training is
        recorded in the store and the answer is 202 with the `TrainingState` (`training`);
        `GET` then shows `training`, later `ready` (the new version) or `failed` (with the
        error, nothing stored). An accepted training survives a restart (it is trained again:
        the training is seeded). It ends in one of three ways only: completed (the new
        version serves), failed with its reason (shown until the next `PUT` or `DELETE`), or
        replaced by a later write of the name that was acknowledged (a `PUT` that committed,
        another accepted `PUT`, a `DELETE`). A write refused by its preconditions (412), a
        replay of its key, or a write that fails stops nothing; `If-None-Match: *` counts a
        pending training as the name existing. At most `--max-trainings` (default 2) compute
        at once; the others are queued, shown as `training` with `"queued": true`, and
        trainings resumed after a restart queue for the same slots. While it runs, queries of
        a name no version of which serves get 409 `environment_training`; uploads to a version
        that serves go on, and the training's model, when it commits, is the next version.
      parameters:
        - $ref: "#/components/parameters/IdempotencyKey"
        - $ref: "#/components/parameters/IfMatch"
        - $ref: "#/components/parameters/IfNoneMatch"
        - name: Prefer
          in: header
          required: false
          description: "`respond-async`: answer 202 and train in the background (RFC 7240)."
          schema:
            type: string
          example: respond-async
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: "#/components/schemas/EnvironmentSpec"
            examples:
              contract:
                summary: The contract's example (one link, a unit square).
                value:
                  robot:
                    links: [{"length": 1.0, "width": 0.2}]
                    joint_limits: [[-3.141592653589793, 3.141592653589793]]
                  obstacles: [{"polygon": [[3.0, 0.0], [4.0, 0.0], [4.0, 1.0], [3.0, 1.0]]}]
                  oracle: {"kind": "simulated", "noise_std": 0.05, "seed": 1}
                  model: {"kernel": "fk", "hyperparameters": null, "max_samples": 5000}
                  training: {"samples": 500, "seed": 7}
              paper:
                summary: The paper's 7-DOF arm and one hexagon (examples/paper_environment.json).
                value:
                  robot:
                    links:
                      - {"length": 1.0, "width": 0.2}
                      - {"length": 1.0, "width": 0.2}
                      - {"length": 1.0, "width": 0.2}
                      - {"length": 1.0, "width": 0.2}
                      - {"length": 1.0, "width": 0.2}
                      - {"length": 1.0, "width": 0.2}
                      - {"length": 1.0, "width": 0.2}
                  obstacles:
                    - polygon: [[4.05, 1.0], [3.65, 1.6928], [2.85, 1.6928], [2.45, 1.0], [2.85, 0.3072], [3.65, 0.3072]]
                  oracle: {"kind": "simulated", "noise_std": 0.05, "seed": 1}
                  model: {"kernel": "fk", "hyperparameters": null, "max_samples": 5000}
                  training: {"samples": 500, "seed": 7}
              remote_sensor:
                summary: A remote sensor, given hyperparameters, no initial samples.
                value:
                  robot:
                    links: [{"length": 1.0, "width": 0.2}, {"length": 0.8, "width": 0.15}]
                    joint_limits: [[-1.5, 1.5], [-2.0, 2.0]]
                  obstacles: []
                  oracle: {"kind": "http", "url": "http://127.0.0.1:9000/distances", "timeout_ms": 2000, "noise_std": 0.02}
                  model:
                    kernel: fk
                    hyperparameters: {"gamma": 1.0, "amplitude": 1.0, "noise_std": 0.02, "mean": 1.0}
                  training: {"samples": 0}
              field:
                summary: A workspace field model (v1.1) on a 2-link arm, settings chosen by the service.
                value:
                  robot:
                    links: [{"length": 1.0, "width": 0.2}, {"length": 1.0, "width": 0.2}]
                  obstacles: [{"polygon": [[1.1, -0.4], [1.9, -0.4], [1.9, 0.4], [1.1, 0.4]]}]
                  oracle: {"kind": "simulated", "noise_std": 0.05, "seed": 1}
                  model: {"kind": "field", "resolution": null, "smoothing": null, "max_samples": 5000}
                  training: {"samples": 200, "seed": 7}
              learning:
                summary: "v1.1: active training and learning from the sensor (a 2-link arm, fixed hyperparameters)."
                value:
                  robot:
                    links: [{"length": 1.0, "width": 0.2}, {"length": 1.0, "width": 0.2}]
                  obstacles: [{"polygon": [[1.1, -0.4], [1.9, -0.4], [1.9, 0.4], [1.1, 0.4]]}]
                  oracle: {"kind": "simulated", "noise_std": 0.05, "seed": 1}
                  model: {"kind": "gp", "hyperparameters": {"gamma": 1.0, "amplitude": 1.0, "noise_std": 0.05, "mean": 1.0}, "learn_from_oracle": true, "learn_interval_ms": 1000}
                  training: {"samples": 100, "seed": 7, "strategy": "active"}
              urdf:
                summary: "v1.2: a 2-joint arm from URDF among a box and a sphere (GP, 100 readings)."
                value:
                  robot:
                    urdf: "<robot name=\"two\"><link name=\"base\"/><link name=\"upper\"><collision><origin xyz=\"0 0 0.25\"/><geometry><cylinder radius=\"0.04\" length=\"0.5\"/></geometry></collision></link><link name=\"fore\"><collision><origin xyz=\"0 0 0.2\"/><geometry><box size=\"0.06 0.06 0.4\"/></geometry></collision></link><joint name=\"shoulder\" type=\"revolute\"><parent link=\"base\"/><child link=\"upper\"/><axis xyz=\"0 1 0\"/><limit lower=\"-1.5\" upper=\"1.5\" effort=\"1\" velocity=\"1\"/></joint><joint name=\"elbow\" type=\"revolute\"><parent link=\"upper\"/><child link=\"fore\"/><origin xyz=\"0 0 0.5\"/><axis xyz=\"0 1 0\"/><limit lower=\"-2\" upper=\"2\" effort=\"1\" velocity=\"1\"/></joint></robot>"
                  obstacles:
                    - box: {"size": [0.4, 0.4, 0.05]}
                      pose: {"position": [0.5, 0.0, 0.6], "orientation": [0.0, 0.0, 0.0, 1.0]}
                    - sphere: {"radius": 0.1}
                      pose: {"position": [-0.4, 0.0, 0.5]}
                  oracle: {"kind": "simulated", "noise_std": 0.01, "seed": 1}
                  model: {"kernel": "fk", "hyperparameters": null, "max_samples": 5000}
                  training: {"samples": 100, "seed": 7}
      responses:
        "200":
          description: Replaced; the new environment's state.
          headers:
            ETag:
              $ref: "#/components/headers/ETag"
            Idempotent-Replayed:
              $ref: "#/components/headers/IdempotentReplayed"
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/EnvironmentState"
        "202":
          description: |
            Accepted with `Prefer: respond-async`: the training runs in the background. `GET`
            the `Location` for its progress.
          headers:
            Location:
              schema:
                type: string
            Preference-Applied:
              schema:
                type: string
                enum: [respond-async]
            Idempotent-Replayed:
              $ref: "#/components/headers/IdempotentReplayed"
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/TrainingState"
        "201":
          description: Created; the environment's state.
          headers:
            ETag:
              $ref: "#/components/headers/ETag"
            Idempotent-Replayed:
              $ref: "#/components/headers/IdempotentReplayed"
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/EnvironmentState"
              example:
                name: arm1
                status: ready
                dof: 1
                model_version: 1
                samples: 500
                samples_from_queries: 0
                kind: gp
                kernel: fk
                hyperparameters: {"gamma": 1.3, "amplitude": 0.9, "noise_std": 0.05, "mean": 2.1}
                oracle: simulated
                max_samples: 5000
                calibrated: true
                created_at: "2026-12-12T14:00:00.000Z"
                updated_at: "2026-12-12T14:00:00.000Z"
                spec:
                  robot:
                    links: [{"length": 1.0, "width": 0.2}]
                    joint_limits: [[-3.141592653589793, 3.141592653589793]]
                  obstacles: [{"polygon": [[3.0, 0.0], [4.0, 0.0], [4.0, 1.0], [3.0, 1.0]]}]
                  oracle: {"kind": "simulated", "noise_std": 0.05, "seed": 1}
                  model: {"kernel": "fk", "hyperparameters": null, "max_samples": 5000}
                  training: {"samples": 500, "seed": 7}
        "400":
          $ref: "#/components/responses/BadRequest"
        "401":
          $ref: "#/components/responses/Unauthorized"
        "405":
          $ref: "#/components/responses/MethodNotAllowed"
        "413":
          $ref: "#/components/responses/PayloadTooLarge"
        "412":
          $ref: "#/components/responses/PreconditionFailed"
        "415":
          $ref: "#/components/responses/UnsupportedMediaType"
        "422":
          $ref: "#/components/responses/Unprocessable"
        "502":
          $ref: "#/components/responses/OracleFailed"
        "503":
          $ref: "#/components/responses/Overloaded"
        "507":
          $ref: "#/components/responses/StorageFull"
        "500":
          $ref: "#/components/responses/Internal"
        "504":
          $ref: "#/components/responses/OracleTimeout"
    get:
      tags: [environments]
      operationId: getEnvironment
      summary: The environment's state.
      responses:
        "200":
          description: |
            The state, with the version's `ETag`; while no version serves and an asynchronous
            `PUT` trains or failed, its `TrainingState` (no `ETag`).
          headers:
            ETag:
              $ref: "#/components/headers/ETag"
          content:
            application/json:
              schema:
                oneOf:
                  - $ref: "#/components/schemas/EnvironmentState"
                  - $ref: "#/components/schemas/TrainingState"
        "304":
          description: |
            `If-None-Match` names the served version's `ETag` (compared weakly: `W/` tags
            match) or is `*`, and no training runs beside it: the state is the one the client
            holds. No body.
          headers:
            ETag:
              $ref: "#/components/headers/ETag"
        "400":
          $ref: "#/components/responses/BadRequest"
        "401":
          $ref: "#/components/responses/Unauthorized"
        "404":
          $ref: "#/components/responses/NotFound"
        "405":
          $ref: "#/components/responses/MethodNotAllowed"
        "503":
          $ref: "#/components/responses/Overloaded"
        "409":
          $ref: "#/components/responses/Quarantined"
        "500":
          $ref: "#/components/responses/Internal"
        "504":
          $ref: "#/components/responses/OracleTimeout"
    delete:
      tags: [environments]
      operationId: deleteEnvironment
      summary: Removes the environment, its samples and its models.
      description: |
        With `Idempotency-Key` (a retry answers 204 again, with `Idempotent-Replayed: true`
        and, like the first answer, no body and no `Content-Type`, after the environment is
        gone) and `If-Match` (v1.1). Receipts are kept by name and key for their 24 hours
        whatever happens to the environment: a write retried after a `DELETE` and a new `PUT`
        of the name is answered its first answer (it was applied, once, to the environment it
        was sent to) and is not applied to the new one.
      parameters:
        - $ref: "#/components/parameters/IdempotencyKey"
        - $ref: "#/components/parameters/IfMatch"
      responses:
        "204":
          description: Deleted.
          headers:
            Idempotent-Replayed:
              $ref: "#/components/headers/IdempotentReplayed"
        "412":
          $ref: "#/components/responses/PreconditionFailed"
        "400":
          $ref: "#/components/responses/BadRequest"
        "401":
          $ref: "#/components/responses/Unauthorized"
        "404":
          $ref: "#/components/responses/NotFound"
        "405":
          $ref: "#/components/responses/MethodNotAllowed"
        "503":
          $ref: "#/components/responses/Overloaded"
        "507":
          $ref: "#/components/responses/StorageFull"
        "500":
          $ref: "#/components/responses/Internal"
        "504":
          $ref: "#/components/responses/OracleTimeout"

  /v1/environments/{name}/query:
    parameters:
      - $ref: "#/components/parameters/EnvironmentName"
    post:
      tags: [queries]
      operationId: query
      summary: Distances, standard deviations and lower bounds for a batch of configurations.
      description: |
        Every answer of one request comes from one model version. `mode`:
        `model` (posterior mean and calibrated predictive std), `hybrid` (model where
        `distance - z * std >= threshold`, else the mean of `oracle_samples` readings),
        `oracle` (averaged readings for all), `exact` (noise-free geometry; simulated oracle
        only, a 4xx otherwise).

        For a `field` model (v1.1), `lower_bound` is the cross-conformal bound at
        `confidence` (the mean minus a quantile of out-of-fold residuals) and `std` the root
        mean square of those residuals, a documented spread estimate: the bound is not
        `distance - z * std`, and the hybrid decides on `lower_bound >= threshold`. Where a
        configuration's links reach workspace cells that fewer than two training
        configurations reached, the mean in that bound is capped by the field continued
        1-Lipschitz from the reached cells (the field knows nothing of obstacles beyond its
        data), so such configurations get a low bound and the hybrid reads the sensor. A
        confidence too high for the model's calibration residuals (see
        `field.calibration_residuals` in the state; a field without samples has none) is a 422
        `invalid_argument` that says how many are needed, in the `model` and `hybrid` modes.
      requestBody:
        required: true
        content:
          application/msgpack:
            schema:
              $ref: "#/components/schemas/QueryRequestMsgpack"
          application/json:
            schema:
              $ref: "#/components/schemas/QueryRequest"
            examples:
              contract:
                summary: The contract's example (all options at their defaults).
                value:
                  configurations: [[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]]
                  mode: model
                  confidence: 0.95
                  threshold: 0.0
                  oracle_samples: 5
                  gradient: false
              minimal:
                summary: Only the configurations.
                value:
                  configurations: [[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]
              hybrid_with_gradient:
                summary: The hybrid with a clearance threshold, with gradients.
                value:
                  configurations: [[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]
                  mode: hybrid
                  threshold: 0.2
                  gradient: true
              exact:
                summary: The noise-free distance.
                value:
                  configurations: [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]
                  mode: exact
      responses:
        "200":
          description: Columnar answers, one entry per configuration, in order (msgpack when `Accept` prefers it).
          headers:
            Vary:
              description: "`Accept` (and `Accept-Encoding` when compressed)."
              schema:
                type: string
          content:
            application/msgpack:
              schema:
                $ref: "#/components/schemas/QueryAnswerMsgpack"
            application/json:
              schema:
                $ref: "#/components/schemas/QueryAnswer"
              example:
                model_version: 3
                distance: [1.52]
                std: [0.21]
                lower_bound: [1.1745807]
                source: [model]
                gradient: [[0.11, -0.3, 0.02, 0.4, -0.05, 0.0, 0.01]]
                lower_bound_gradient: [[0.09, -0.27, 0.03, 0.35, -0.06, 0.01, 0.01]]
        "400":
          $ref: "#/components/responses/BadRequest"
        "401":
          $ref: "#/components/responses/Unauthorized"
        "404":
          $ref: "#/components/responses/NotFound"
        "405":
          $ref: "#/components/responses/MethodNotAllowed"
        "413":
          $ref: "#/components/responses/PayloadTooLarge"
        "406":
          $ref: "#/components/responses/NotAcceptable"
        "415":
          $ref: "#/components/responses/UnsupportedMediaType"
        "422":
          $ref: "#/components/responses/Unprocessable"
        "502":
          $ref: "#/components/responses/OracleFailed"
        "503":
          $ref: "#/components/responses/Overloaded"
        "409":
          $ref: "#/components/responses/QueryConflict"
        "500":
          $ref: "#/components/responses/Internal"
        "504":
          $ref: "#/components/responses/OracleTimeout"

  /v1/environments/{name}/samples:
    parameters:
      - $ref: "#/components/parameters/EnvironmentName"
    post:
      tags: [training]
      operationId: uploadSamples
      summary: Appends measured samples; answers once they are durable and serve queries.
      description: |
        With `refit: false` the hyperparameters stay and the model is updated incrementally
        (its calibration is kept); with `refit: true` they are fitted again on all kept
        samples. Beyond `max_samples` the oldest samples go. The model version grows by one.

        For a `field` model (v1.1), `refit: false` keeps the smoothing and refits the field
        warm-started from the current coefficients; each new sample's residual under the
        model that had not seen it joins the calibration (the dropped samples' residuals go).
        `refit: true` fits it again from scratch, the smoothing cross-validated again unless
        the spec gives it, and the calibration recomputed from fold models.

        Safe retries and concurrency (v1.1): `Idempotency-Key` (a retried upload adds its
        samples once) and `If-Match`; the answer carries the new version's `ETag`.
      parameters:
        - $ref: "#/components/parameters/IdempotencyKey"
        - $ref: "#/components/parameters/IfMatch"
      requestBody:
        required: true
        content:
          application/msgpack:
            schema:
              $ref: "#/components/schemas/SamplesRequestMsgpack"
          application/json:
            schema:
              $ref: "#/components/schemas/SamplesRequest"
            examples:
              contract:
                summary: Two measured samples, incremental update.
                value:
                  configurations: [[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7], [0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1]]
                  distances: [1.48, 2.03]
                  refit: false
      responses:
        "200":
          description: The environment's state with the new model version and sample count (msgpack when `Accept` prefers it, the same map as the JSON; a replayed answer is the stored JSON).
          headers:
            Vary:
              description: "`Accept` (and `Accept-Encoding` when compressed)."
              schema:
                type: string
            ETag:
              $ref: "#/components/headers/ETag"
            Idempotent-Replayed:
              $ref: "#/components/headers/IdempotentReplayed"
          content:
            application/msgpack:
              schema:
                $ref: "#/components/schemas/EnvironmentState"
            application/json:
              schema:
                $ref: "#/components/schemas/EnvironmentState"
        "400":
          $ref: "#/components/responses/BadRequest"
        "401":
          $ref: "#/components/responses/Unauthorized"
        "404":
          $ref: "#/components/responses/NotFound"
        "405":
          $ref: "#/components/responses/MethodNotAllowed"
        "413":
          $ref: "#/components/responses/PayloadTooLarge"
        "406":
          $ref: "#/components/responses/NotAcceptable"
        "415":
          $ref: "#/components/responses/UnsupportedMediaType"
        "422":
          $ref: "#/components/responses/Unprocessable"
        "503":
          $ref: "#/components/responses/Overloaded"
        "409":
          $ref: "#/components/responses/Quarantined"
        "507":
          $ref: "#/components/responses/StorageFull"
        "500":
          $ref: "#/components/responses/Internal"
        "504":
          $ref: "#/components/responses/OracleTimeout"

  /v1/environments/{name}/suggest:
    parameters:
      - $ref: "#/components/parameters/EnvironmentName"
    post:
      tags: [training]
      operationId: suggestConfigurations
      summary: "v1.1: configurations the model would most like labelled (for a sensor outside the service: label them, then upload)."
      description: |
        The active rule: from a uniform pool of max(2000, 20 x k/2) configurations, the k/2
        (rounded up) whose 95% lower bound is closest to `near` (or whose predicted distance is
        closest to 0 when `near` is omitted), best first, then uniform draws for the rest.
        Deterministic for a model version. Uploaded samples all enter the calibration, so
        uploading only the chosen half tilts the bound's residuals toward the boundary, where
        they are largest: the bound gets wider, not less safe.

        The pool is answered by the model like a query, so it may hold at most `--max-batch`
        configurations: `count` is at most `--max-batch / 10` (1000 by default); more is 413
        `too_costly`, refused before any work. Its computation stops when the request ends
        (504 `request_timeout`, or the client gone), within a slice of 256 configurations.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: "#/components/schemas/SuggestRequest"
            examples:
              contract:
                summary: Eight configurations near a 0.2 clearance.
                value:
                  count: 8
                  near: 0.2
      responses:
        "200":
          description: The configurations and the model version that chose them.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/SuggestAnswer"
        "400":
          $ref: "#/components/responses/BadRequest"
        "401":
          $ref: "#/components/responses/Unauthorized"
        "404":
          $ref: "#/components/responses/NotFound"
        "405":
          $ref: "#/components/responses/MethodNotAllowed"
        "413":
          $ref: "#/components/responses/PayloadTooLarge"
        "415":
          $ref: "#/components/responses/UnsupportedMediaType"
        "422":
          $ref: "#/components/responses/Unprocessable"
        "503":
          $ref: "#/components/responses/Overloaded"
        "500":
          $ref: "#/components/responses/Internal"

  # The page (`GET /ui`) and its data routes: UI endpoints of this server, not part of the
  # contract (api.md); the page uses them beside the /v1 routes above.
  /ui:
    get:
      tags: [ui]
      operationId: uiPage
      summary: "UI endpoint: the page (HTML), to look at the environments, their models and plans in a browser."
      description: |
        Built into the binary with its script and style sheet; it loads nothing from
        elsewhere (`Content-Security-Policy: default-src 'none'; script-src 'self'; ...`). The
        page needs no token; its data requests do (it asks for the token and keeps it in the
        tab's session storage, never in the address).
      security: []
      responses:
        "200":
          description: The page.
          content:
            text/html:
              schema:
                type: string
        "405":
          $ref: "#/components/responses/MethodNotAllowed"
  /ui/app.js:
    get:
      tags: [ui]
      operationId: uiScript
      summary: "UI endpoint: the page's script."
      security: []
      responses:
        "200":
          description: JavaScript.
          content:
            text/javascript:
              schema:
                type: string
        "405":
          $ref: "#/components/responses/MethodNotAllowed"
  /ui/app.css:
    get:
      tags: [ui]
      operationId: uiStyle
      summary: "UI endpoint: the page's style sheet."
      security: []
      responses:
        "200":
          description: CSS.
          content:
            text/css:
              schema:
                type: string
        "405":
          $ref: "#/components/responses/MethodNotAllowed"
  /ui/config:
    get:
      tags: [ui]
      operationId: uiConfig
      summary: "UI endpoint: what the page needs before its first data request (whether to ask for a token)."
      security: []
      responses:
        "200":
          description: The page's settings.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/UiConfig"
              example: {"token_required": true, "max_batch": 10000, "version": "0.1.0"}
        "405":
          $ref: "#/components/responses/MethodNotAllowed"
  /ui/api/environments/{name}/scene:
    parameters:
      - $ref: "#/components/parameters/EnvironmentName"
    get:
      tags: [ui]
      operationId: uiScene
      summary: "UI endpoint: what the page draws of an environment that stays put (obstacles, joint limits, the training samples' end positions)."
      responses:
        "200":
          description: The scene of the served version.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/UiScene"
        "400":
          $ref: "#/components/responses/BadRequest"
        "401":
          $ref: "#/components/responses/Unauthorized"
        "404":
          $ref: "#/components/responses/NotFound"
        "405":
          $ref: "#/components/responses/MethodNotAllowed"
        "409":
          $ref: "#/components/responses/QueryConflict"
        "503":
          $ref: "#/components/responses/Overloaded"
  /ui/api/environments/{name}/pose:
    parameters:
      - $ref: "#/components/parameters/EnvironmentName"
    post:
      tags: [ui]
      operationId: uiPose
      summary: "UI endpoint: the arm's collision shapes (a robot given by URDF: their placements) at each configuration, with the nearest pair of a simulated sensor's exact geometry."
      description: |
        Checked as a query is (1 to `--max-batch` configurations of length `dof`) and admitted
        by the cost of an exact query of the same configurations.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: "#/components/schemas/UiPoseRequest"
            examples:
              contract:
                summary: One configuration of the 7-joint paper arm.
                value:
                  configurations: [[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]]
      responses:
        "200":
          description: One pose per configuration.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/UiPoseAnswer"
        "400":
          $ref: "#/components/responses/BadRequest"
        "401":
          $ref: "#/components/responses/Unauthorized"
        "404":
          $ref: "#/components/responses/NotFound"
        "405":
          $ref: "#/components/responses/MethodNotAllowed"
        "409":
          $ref: "#/components/responses/QueryConflict"
        "413":
          $ref: "#/components/responses/PayloadTooLarge"
        "415":
          $ref: "#/components/responses/UnsupportedMediaType"
        "422":
          $ref: "#/components/responses/Unprocessable"
        "503":
          $ref: "#/components/responses/Overloaded"
        "504":
          $ref: "#/components/responses/OracleTimeout"
  /ui/api/environments/{name}/plan:
    parameters:
      - $ref: "#/components/parameters/EnvironmentName"
    post:
      tags: [ui]
      operationId: uiPlan
      summary: "UI endpoint: a path planned and certified as `clearance plan` plans it, with the certificate's check points."
      description: |
        The planner of `clearance plan` with its defaults (planning on the lower bound at
        0.99, RRT seed 0, 2000 check points, 8 repairs); only the ends, `d_min` and the mode
        are set by the body. Its queries go to the environment in-process, each checked and
        admitted by its cost as a `/v1` query, pinned to one model version; the plan holds
        one concurrency permit and ends at `--request-timeout-ms` (504 `request_timeout`),
        and stops before its next query once the request is gone (timed out, or the client
        left). Sensor readings it takes are not learned. Start or goal in collision or
        closer than `d_min` (by the sensor or the exact geometry), or an RRT that found no
        path: 422 `no_path`. A path that could not be certified is a 200 with
        `"certified": false` and a `reason`.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: "#/components/schemas/UiPlanRequest"
            examples:
              contract:
                summary: The README's plan, around the paper scene's hexagon.
                value:
                  start: [-0.5, 0, 0, 0, 0, 0, 0]
                  goal: [1.2, 0, 0, 0, 0, 0, 0]
                  d_min: 0.2
                  mode: model
      responses:
        "200":
          description: The path and what it proved.
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/UiPlanAnswer"
        "400":
          $ref: "#/components/responses/BadRequest"
        "401":
          $ref: "#/components/responses/Unauthorized"
        "404":
          $ref: "#/components/responses/NotFound"
        "405":
          $ref: "#/components/responses/MethodNotAllowed"
        "409":
          $ref: "#/components/responses/QueryConflict"
        "413":
          $ref: "#/components/responses/PayloadTooLarge"
        "415":
          $ref: "#/components/responses/UnsupportedMediaType"
        "422":
          description: An invalid body, ends or `d_min` (as for a query), or no path (`no_path`).
          content:
            application/json:
              schema:
                $ref: "#/components/schemas/Error"
              example: {"error": {"code": "no_path", "message": "no path: the start's clearance is below d_min"}}
        "500":
          $ref: "#/components/responses/Internal"
        "502":
          $ref: "#/components/responses/OracleFailed"
        "503":
          $ref: "#/components/responses/Overloaded"
        "504":
          $ref: "#/components/responses/OracleTimeout"

components:
  securitySchemes:
    bearerAuth:
      type: http
      scheme: bearer
      description: |
        Needed on every `/v1/...` (and `/ui/api/...`) request when the server runs with `--api-token`
        (`CLEARANCE_API_TOKEN`): `Authorization: Bearer TOKEN`. Without a token configured
        the header is ignored.

  parameters:
    EnvironmentName:
      name: name
      in: path
      required: true
      description: 1 to 64 of `[A-Za-z0-9_.-]`, not `.` or `..`.
      schema:
        type: string
        pattern: "^[A-Za-z0-9_.-]{1,64}$"
        minLength: 1
        maxLength: 64
      example: arm7
    IdempotencyKey:
      name: Idempotency-Key
      in: header
      required: false
      description: |
        Makes the write safe to retry (v1.1). 1 to 255 visible ASCII characters, chosen by
        the client per write (a UUID). The key is recorded with the write, in the same
        transaction, and kept 24 hours; keys are scoped to the environment. A later write
        to the same environment with the same key and the same request (method, name and
        decoded body) is not applied again: it is answered with the first attempt's status
        and body and the header `Idempotent-Replayed: true`, also after a restart and on
        any replica. The same key with another request is a 422 `idempotency_key_reused`.
        A write answered with an error (a 504 included) stored nothing and recorded no key:
        its retry does the work. A bad key is a 400 `invalid_idempotency_key`.
      schema:
        type: string
        minLength: 1
        maxLength: 255
      example: 2f1c7e0a-6d8b-4c39-9e52-0c2a1b9d7f11
    IfMatch:
      name: If-Match
      in: header
      required: false
      description: |
        The write applies only over this version of the environment (v1.1): `*` (it
        exists) or a comma-separated list of entity tags as given by `ETag`; otherwise 412
        `precondition_failed` and nothing is written. Tags compare strongly (a `W/` tag
        never matches). Malformed: 400 `invalid_header`.
      schema:
        type: string
      example: '"18c1f2a3b4d-3"'
    IfNoneMatch:
      name: If-None-Match
      in: header
      required: false
      description: |
        `*` only: create, never replace; 412 `precondition_failed` when the environment
        exists (v1.1). Any other value is a 400 `invalid_header`.
      schema:
        type: string
        enum: ["*"]

  headers:
    ETag:
      description: |
        The strong entity tag of the environment's current version (v1.1): it changes with
        every new model version and when the environment is deleted and created again.
        Send it in `If-Match` to write only over this version.
      schema:
        type: string
      example: '"18c1f2a3b4d-3"'
    IdempotentReplayed:
      description: |
        `true` on an answer given from the receipt of an earlier attempt with the same
        `Idempotency-Key` (the write was not applied again). Such an answer carries the
        first attempt's status and body, and no `ETag`.
      schema:
        type: string
        enum: ["true"]
    RetryAfter:
      description: Seconds after which to try again.
      schema:
        type: integer
        minimum: 0

  responses:
    PreconditionFailed:
      description: |
        `If-Match` or `If-None-Match: *` does not hold over the environment's current
        version (`precondition_failed`); nothing was written. GET the environment for its
        current state and `ETag`.
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example: {"error": {"code": "precondition_failed", "message": "precondition failed: If-Match does not match the environment's current ETag \"18c1f2a3b4d-4\""}}
    BadRequest:
      description: Malformed JSON (`malformed_json`, also for non-finite number literals such as `NaN` or `1e999`), a body declared msgpack that is not msgpack (`malformed_body`), a bad environment name (`invalid_name`), a body sent with `Content-Encoding` gzip that does not decode (`invalid_encoding`), a bad `Idempotency-Key` (`invalid_idempotency_key`) or a malformed `If-Match` / `If-None-Match` (`invalid_header`).
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example: {"error": {"code": "malformed_json", "message": "expected value at line 1 column 24"}}
    Unauthorized:
      description: Missing or wrong bearer token (on every `/v1` path, unknown ones included, before any other answer).
      headers:
        WWW-Authenticate:
          schema:
            type: string
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example: {"error": {"code": "unauthorized", "message": "missing or wrong bearer token"}}
    NotFound:
      description: Unknown environment (`environment_not_found`) or path (`not_found`).
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example: {"error": {"code": "environment_not_found", "message": "environment \"arm7\" not found"}}
    MethodNotAllowed:
      description: The path exists, the method does not; `Allow` lists the methods.
      headers:
        Allow:
          schema:
            type: string
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example: {"error": {"code": "method_not_allowed", "message": "PATCH is not allowed here"}}
    PayloadTooLarge:
      description: The body exceeds `--body-limit` (`body_too_large`; for a gzip body, compressed or decoded) or what the body budget can ever hold, the batch exceeds `--max-batch` (`batch_too_large`, also found while the body is read), or the request's estimated memory or geometry exceeds `--max-request-memory-mb` / `--max-distance-evaluations` (`too_costly`; refused before any work starts; also a spec of more than 1,048,576 JSON values, or a suggestion whose pool would exceed `--max-batch`).
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example: {"error": {"code": "batch_too_large", "message": "20000 configurations in one request; the maximum is 10000"}}
    NotAcceptable:
      description: "`POST .../query` and `.../samples`: the request's `Accept` takes neither `application/json` nor a msgpack type (`not_acceptable`), checked before any work."
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example: {"error": {"code": "not_acceptable", "message": "cannot answer in any type of Accept: \"text/html\"; accept application/json or application/msgpack"}}
    UnsupportedMediaType:
      description: The body is not `application/json` (or, for `POST .../query` and `.../samples`, a msgpack type) (`unsupported_media_type`) or is sent in a `Content-Encoding` other than `gzip` (`unsupported_encoding`).
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example: {"error": {"code": "unsupported_media_type", "message": "expected Content-Type: application/json"}}
    Unprocessable:
      description: |
        Well-formed JSON (or msgpack) that is not a valid request: wrong types, unknown or
        missing fields, a msgpack tensor whose data does not hold its shape (`invalid_body`); an unusable spec (`invalid_spec`) or obstacle (`invalid_obstacle`, a
        non-convex or degenerate polygon; the message names the obstacle's index); a
        configuration of the wrong length or with a non-finite angle
        (`invalid_configuration`); unusable samples (`invalid_samples`); an option out of range
        (`invalid_argument`); exact mode for an http oracle (`unsupported_by_oracle`); data
        that make the kernel matrix singular (`numerical_failure`); an `Idempotency-Key`
        already used for another request on this environment (`idempotency_key_reused`).
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example: {"error": {"code": "invalid_obstacle", "message": "invalid spec: obstacle 2: the polygon is not convex at vertex 2"}}
    OracleFailed:
      description: The oracle (sensor) is unreachable or failed (`oracle_unavailable`) or gave an invalid answer (`oracle_bad_response`).
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example: {"error": {"code": "oracle_unavailable", "message": "oracle unavailable: the sensor answered HTTP 500"}}
    OracleTimeout:
      description: |
        The oracle did not answer within its `timeout_ms` (`oracle_timeout`), or the request
        took longer than `--request-timeout-ms` (`request_timeout`; a write that times out has
        stored nothing). A body not sent within `--body-timeout-ms` is answered 408
        `body_timeout`.
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example: {"error": {"code": "oracle_timeout", "message": "oracle timed out: the sensor did not answer"}}
    QueryConflict:
      description: |
        The query's pinned `model_version` is no longer held, or never was (`version_gone`;
        the message gives the current and the oldest held version), or the environment is
        quarantined (`environment_quarantined`), or its first model is still training
        (`environment_training`, an asynchronous `PUT`).
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example: {"error": {"code": "version_gone", "message": "model version 3 is not held (the current version is 8; versions 5..=8 are held)"}}
    Quarantined:
      description: The environment is stored but its stored state could not be loaded at start (`environment_quarantined`; the message says why). `PUT` replaces it, `DELETE` removes it.
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example: {"error": {"code": "environment_quarantined", "message": "environment \"arm7\" is quarantined: its stored state could not be loaded (corrupt store: arm7: model state: invalid type); PUT it again or DELETE it"}}
    StorageFull:
      description: The disk, or the database cap `--max-store-mb`, is full (`storage_full`); nothing of the write was stored.
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example: {"error": {"code": "storage_full", "message": "the store is full: database or disk is full"}}
    Internal:
      description: A failure of the service itself (store, bug); the message is generic and the details are in the server log.
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example: {"error": {"code": "internal", "message": "internal error; see the server log"}}
    Overloaded:
      description: |
        More requests than `--concurrency-limit`, and no turn came within `--queue-wait-ms`
        (`overloaded`), or the memory for request bodies (`--max-body-memory-mb`) is held by
        other requests (`overloaded`, the connection closed); or, for a write with a shared
        store (`--store`), the database cannot be reached (`store_unavailable`) or other
        replicas kept writing the same environment first (`write_conflict`): nothing was
        stored. Retry after `Retry-After` seconds.
      headers:
        Retry-After:
          $ref: "#/components/headers/RetryAfter"
      content:
        application/json:
          schema:
            $ref: "#/components/schemas/Error"
          example: {"error": {"code": "overloaded", "message": "too many requests in flight, retry shortly"}}

  schemas:
    Error:
      type: object
      additionalProperties: false
      required: [error]
      properties:
        error:
          type: object
          additionalProperties: false
          required: [code, message]
          properties:
            code:
              type: string
              pattern: "^[a-z][a-z0-9_]*$"
              description: |
                A stable snake_case code: malformed_json, malformed_body, not_acceptable, invalid_name, unauthorized,
                environment_not_found, not_found, method_not_allowed, body_too_large,
                batch_too_large, unsupported_media_type, unsupported_encoding,
                invalid_encoding, invalid_body, invalid_spec,
                invalid_obstacle, invalid_configuration, invalid_samples, invalid_argument,
                unsupported_by_oracle, numerical_failure, oracle_unavailable,
                oracle_bad_response, oracle_timeout, overloaded, not_ready, draining,
                store_unavailable, write_conflict, request_timeout, body_timeout, internal,
                too_costly,
                environment_quarantined, storage_full, too_many_connections (503 to a
                connection over `--max-connections` when every connection is busy),
                uri_too_long (414), headers_too_large (431), precondition_failed (412),
                idempotency_key_reused, invalid_idempotency_key, invalid_header,
                version_gone, environment_training, no_path (the page's plan route, 422).
            message:
              type: string
              minLength: 1
              description: What was wrong and why, for a person.

    Health:
      type: object
      required: [status]
      properties:
        status:
          type: string
        environments:
          type: integer
          description: Environments served (`/readyz`).
        store:
          type: string
          enum: [available, unavailable]
          description: Whether writes can reach the store now (`/readyz`).

    Configuration:
      type: array
      description: One joint angle per link, radians, finite; length `dof`.
      items:
        type: number
      minItems: 1
      maxItems: 32

    Hyperparameters:
      type: object
      additionalProperties: false
      required: [gamma, amplitude, noise_std, mean]
      description: |
        The kernel is `amplitude * k(q, q')`, the prior mean the constant `mean`, the noise
        variance `noise_std^2`; `gamma` scales the kernel's inverse squared length.
      properties:
        gamma:
          type: number
          exclusiveMinimum: 0
        amplitude:
          type: number
          exclusiveMinimum: 0
        noise_std:
          type: number
          exclusiveMinimum: 0
        mean:
          type: number

    Link:
      type: object
      additionalProperties: false
      required: [length, width]
      properties:
        length:
          type: number
          exclusiveMinimum: 0
        width:
          type: number
          exclusiveMinimum: 0

    Robot:
      description: |
        A planar arm (`links`, v1) or, from v1.2, a robot from URDF (`urdf` and its options):
        exactly one of `links` and `urdf`. A URDF's configuration is the positions of the
        movable joints on the chain from `base_link` to `tip_link`, in chain order, in metres
        and radians; its geometry is the `<collision>` elements of every link (`box`,
        `cylinder`, `sphere`, `mesh` used as its convex hull); pairs of links are checked for
        self-collision except adjacent ones, links that never move relative to each other and
        `allowed_collisions`. A malformed URDF, a cycle, an unknown link or joint, or a mesh
        named but not given is a 422 that says which.
      type: object
      additionalProperties: false
      oneOf:
        - required: [links]
        - required: [urdf]
      properties:
        links:
          type: array
          minItems: 1
          maxItems: 32
          items:
            $ref: "#/components/schemas/Link"
        joint_limits:
          description: "`[low, high]` per joint, low < high. Planar arm: default [-pi, pi] for every joint. URDF: default the URDF's `<limit>` ([-pi, pi] for `continuous`); given, it replaces them."
          type: [array, "null"]
          items:
            type: array
            minItems: 2
            maxItems: 2
            items:
              type: number
        urdf:
          description: "v1.2: the URDF text (at most 4 MiB); joints `revolute`, `continuous`, `prismatic`, `fixed`, and `mimic`."
          type: string
          minLength: 1
        meshes:
          description: "v1.2: the mesh files (OBJ or STL) the URDF's collision elements name, base64, under the filename exactly as the URDF writes it (at most 256)."
          type: [object, "null"]
          additionalProperties:
            type: string
        base_link:
          description: "v1.2: the first link of the chain (default: the tree's root)."
          type: [string, "null"]
        tip_link:
          description: "v1.2: the last link of the chain (required when the tree has more than one leaf)."
          type: [string, "null"]
        fixed_joints:
          description: "v1.2: positions of movable joints off the chain (default 0, clamped into their limits)."
          type: [object, "null"]
          additionalProperties:
            type: number
        allowed_collisions:
          description: "v1.2: link pairs never checked for self-collision (SRDF `disable_collisions`)."
          type: [array, "null"]
          items:
            type: array
            minItems: 2
            maxItems: 2
            items:
              type: string

    Obstacle:
      description: |
        Exactly one shape: `polygon` (a planar arm's obstacle) or, from v1.2, one 3D shape with
        an optional `pose` (MoveIt's `SolidPrimitive` and `Pose` conventions), for a robot from
        URDF. A 3D robot takes only 3D obstacles and a planar one only polygons (422 else).
      type: object
      additionalProperties: false
      oneOf:
        - required: [polygon]
        - required: [box]
        - required: [cylinder]
        - required: [sphere]
        - required: [capsule]
        - required: [convex]
        - required: [points]
      properties:
        polygon:
          description: A convex polygon, 3 or more vertices, either orientation.
          type: array
          minItems: 3
          items:
            type: array
            minItems: 2
            maxItems: 2
            items:
              type: number
        box:
          type: object
          additionalProperties: false
          required: [size]
          properties:
            size:
              description: Full edge lengths along the pose's x, y, z, in metres.
              type: array
              minItems: 3
              maxItems: 3
              items:
                type: number
        cylinder:
          $ref: "#/components/schemas/RoundShape"
        capsule:
          $ref: "#/components/schemas/RoundShape"
        sphere:
          type: object
          additionalProperties: false
          required: [radius]
          properties:
            radius:
              type: number
              exclusiveMinimum: 0
        convex:
          description: The convex hull of the points (in the pose's frame); it must have a volume.
          type: object
          additionalProperties: false
          required: [points]
          properties:
            points:
              type: array
              minItems: 4
              items:
                $ref: "#/components/schemas/Point3"
        points:
          description: A point cloud (a depth sensor's), each point a sphere of `radius`.
          type: object
          additionalProperties: false
          required: [positions]
          properties:
            positions:
              type: array
              minItems: 1
              items:
                $ref: "#/components/schemas/Point3"
            radius:
              type: number
              minimum: 0
              default: 0
        pose:
          $ref: "#/components/schemas/Pose"

    Point3:
      type: array
      minItems: 3
      maxItems: 3
      items:
        type: number

    RoundShape:
      description: "A cylinder or capsule centred on the pose with its axis along the pose's z; `height` is the full length (a capsule's without its caps)."
      type: object
      additionalProperties: false
      required: [radius, height]
      properties:
        radius:
          type: number
          exclusiveMinimum: 0
        height:
          type: number
          exclusiveMinimum: 0

    Pose:
      description: "A position in metres and an orientation quaternion `[x, y, z, w]` (normalised by the service; a zero one is a 422); default the identity."
      type: object
      additionalProperties: false
      properties:
        position:
          $ref: "#/components/schemas/Point3"
        orientation:
          type: array
          minItems: 4
          maxItems: 4
          items:
            type: number

    SimulatedOracle:
      type: object
      additionalProperties: false
      required: [kind, noise_std, seed]
      description: The parry2d-f64 signed distance plus seeded Gaussian noise.
      properties:
        kind:
          const: simulated
        noise_std:
          type: number
          minimum: 0
        seed:
          type: integer
          minimum: 0
        latency_ms:
          type: integer
          minimum: 0
          default: 0

    HttpOracle:
      type: object
      additionalProperties: false
      required: [kind, url, timeout_ms]
      description: |
        A remote sensor: the service POSTs `{"configurations": [[...], ...]}` to `url` and
        expects `{"distances": [...]}`, one per configuration, within `timeout_ms`. A reading
        averaged over N repeats asks for the configuration N times in the same request.
      properties:
        kind:
          const: http
        url:
          type: string
        timeout_ms:
          type: integer
          minimum: 1
        noise_std:
          description: The standard deviation of one reading, when known.
          type: [number, "null"]
          minimum: 0

    Oracle:
      oneOf:
        - $ref: "#/components/schemas/SimulatedOracle"
        - $ref: "#/components/schemas/HttpOracle"
      discriminator:
        propertyName: kind
        mapping:
          simulated: "#/components/schemas/SimulatedOracle"
          http: "#/components/schemas/HttpOracle"

    Kernel:
      type: string
      enum: [fk, fk_stacked, gaussian]
      description: "`fk`: the paper's kernel, a sum over control points; `fk_stacked`: one kernel over the stacked control points; `gaussian`: on joint angles."

    ModelKind:
      type: string
      enum: [gp, field]
      description: "`gp`: an exact Gaussian process over configurations (the paper's model; the default). `field`: a workspace field, the obstacles' distance field learned in the plane and evaluated as a soft minimum over points on the links, with a cross-conformal lower bound."

    Model:
      description: "`model.kind` picks the family; `kernel` and `hyperparameters` belong to `gp` only, `resolution` and `smoothing` to `field` only (a setting of the other kind is a 422). null and omitted mean the default."
      oneOf:
        - $ref: "#/components/schemas/GpModel"
        - $ref: "#/components/schemas/FieldModel"

    GpModel:
      type: object
      additionalProperties: false
      properties:
        kind:
          type: string
          enum: [gp]
          default: gp
        kernel:
          description: null or omitted means `fk`.
          oneOf:
            - $ref: "#/components/schemas/Kernel"
            - type: "null"
          default: fk
        hyperparameters:
          description: null or omitted means fit them by the log marginal likelihood.
          oneOf:
            - $ref: "#/components/schemas/Hyperparameters"
            - type: "null"
        max_samples:
          type: integer
          minimum: 1
          maximum: 20000
          default: 5000
        learn_from_oracle:
          description: "v1.1: with true, the averaged readings that hybrid and oracle queries take become training samples (label noise of an average of `oracle_samples` readings), appended in the background as one write per batch (each raises the model version), persisted like uploads and counted in the state's `samples_from_queries`. They never enter the calibration residuals: see the README's section on learning for what the bound then means."
          type: boolean
          default: false
        learn_interval_ms:
          description: "At most one append of learned readings per this many milliseconds."
          type: integer
          minimum: 10
          maximum: 3600000
          default: 1000

    FieldModel:
      type: object
      additionalProperties: false
      required: [kind]
      properties:
        kind:
          type: string
          const: field
        resolution:
          description: "The grid spacing of the workspace field in the robot's length unit; null: chosen from the arm's reach (0.25 for the paper's arm: reach plus half-width over 28.4 up to a reach of 7.1, else max(0.25, R / 60)). At most 400 x 400 coefficients: a finer spacing is a 422 that names the finest allowed; at most the workspace radius (reach plus half the widest link) over 4, so that the grid resolves the workspace: a coarser one is a 422 too (its answers would be a constant, or past binary64's range)."
          oneOf:
            - type: number
              exclusiveMinimum: 0
            - type: "null"
          default: null
        smoothing:
          description: "The thin-plate penalty weight; null: chosen by 5-fold cross-validation from 1e-5, 5e-5, 1e-4, 5e-4, 1e-3 (with fewer than 20 samples: 1e-3)."
          oneOf:
            - type: number
              exclusiveMinimum: 0
            - type: "null"
          default: null
        max_samples:
          type: integer
          minimum: 1
          maximum: 20000
          default: 5000
        learn_from_oracle:
          description: "v1.1: with true, the averaged readings that hybrid and oracle queries take become training samples (label noise of an average of `oracle_samples` readings), appended in the background as one write per batch (each raises the model version), persisted like uploads and counted in the state's `samples_from_queries`. They never enter the calibration residuals: see the README's section on learning for what the bound then means."
          type: boolean
          default: false
        learn_interval_ms:
          description: "At most one append of learned readings per this many milliseconds."
          type: integer
          minimum: 10
          maximum: 3600000
          default: 1000

    FieldState:
      description: The settings a field model is served with, as its fit resolved them.
      type: object
      additionalProperties: false
      required: [resolution, smoothing, smoothing_source, calibration_residuals, points_per_configuration]
      properties:
        resolution:
          description: Grid spacing of the workspace field in use.
          type: number
          exclusiveMinimum: 0
        smoothing:
          description: The thin-plate penalty weight in use.
          type: number
          exclusiveMinimum: 0
        smoothing_source:
          description: "`given` (the spec), `cross_validated`, or `default` (too few samples to cross-validate)."
          type: string
          enum: [given, cross_validated, default]
        calibration_residuals:
          description: "Out-of-fold residuals behind the conformal lower bound. A bound at confidence P needs the smallest n with ceil((n + 1) P) <= n (19 at 0.95, 99 at 0.99); a query asking a higher confidence than they allow is a 422 `invalid_argument`."
          type: integer
          minimum: 0
        points_per_configuration:
          description: Points on the links' boundaries at which the field is evaluated.
          type: integer
          minimum: 1

    Training:
      type: object
      additionalProperties: false
      properties:
        samples:
          description: Configurations labelled by the oracle before the first model; 0 means the prior.
          type: integer
          minimum: 0
          default: 0
        seed:
          type: integer
          minimum: 0
          default: 0
        strategy:
          description: "v1.1. `uniform`: every configuration drawn uniformly within the joint limits. `active`: 40% uniform, then four batches chosen by the current model (refreshed between them), each half the configurations of a uniform pool whose predicted distance is closest to 0 and half fresh uniform draws; the final model is fitted on all of them. Only the uniform draws give calibration residuals, so the bound stays calibrated for uniform queries. Deterministic for a seed."
          type: string
          enum: [uniform, active]
          default: uniform

    EnvironmentSpec:
      type: object
      additionalProperties: false
      required: [robot, oracle]
      properties:
        robot:
          $ref: "#/components/schemas/Robot"
        obstacles:
          type: array
          items:
            $ref: "#/components/schemas/Obstacle"
          default: []
        oracle:
          $ref: "#/components/schemas/Oracle"
        model:
          $ref: "#/components/schemas/Model"
        training:
          $ref: "#/components/schemas/Training"

    EnvironmentState:
      type: object
      additionalProperties: false
      required: [name, status, dof, model_version, samples, samples_from_queries, kind, oracle, max_samples, calibrated, created_at, updated_at, spec]
      oneOf:
        - description: A GP reports its kernel and hyperparameters.
          properties:
            kind:
              const: gp
          required: [kernel, hyperparameters]
        - description: A field reports its settings in use.
          properties:
            kind:
              const: field
          required: [field]
      properties:
        name:
          type: string
          pattern: "^[A-Za-z0-9_.-]{1,64}$"
        status:
          $ref: "#/components/schemas/EnvironmentStatus"
        dof:
          type: integer
          minimum: 1
          maximum: 32
        joints:
          description: "v1.2, robots from URDF: the joints' names in configuration order."
          type: array
          items:
            type: string
        joint_limits:
          description: "v1.2, robots from URDF: `[low, high]` per joint, as in use."
          type: array
          items:
            type: array
            minItems: 2
            maxItems: 2
            items:
              type: number
        urdf:
          $ref: "#/components/schemas/UrdfState"
        model_version:
          description: Starts at 1, +1 with every change of the model.
          type: integer
          minimum: 1
        samples:
          description: The training-set size.
          type: integer
          minimum: 0
        samples_from_queries:
          description: "v1.1: how many of `samples` are sensor readings learned from queries (`model.learn_from_oracle`)."
          type: integer
          minimum: 0
        kind:
          $ref: "#/components/schemas/ModelKind"
        kernel:
          $ref: "#/components/schemas/Kernel"
        hyperparameters:
          $ref: "#/components/schemas/Hyperparameters"
        field:
          $ref: "#/components/schemas/FieldState"
        oracle:
          type: string
          enum: [simulated, http]
        max_samples:
          type: integer
          minimum: 1
        calibrated:
          description: "GP: whether the model's std carries a leave-one-out calibration (fitted with at least 10 samples). Field: whether it holds calibration residuals (see `field.calibration_residuals`)."
          type: boolean
        created_at:
          type: string
          format: date-time
        updated_at:
          description: Time of the current model version.
          type: string
          format: date-time
        spec:
          $ref: "#/components/schemas/EnvironmentSpec"
        training:
          $ref: "#/components/schemas/TrainingProgress"

    UrdfState:
      description: "v1.2: what the service made of a robot's URDF."
      type: object
      additionalProperties: false
      required: [name, links, collision_shapes, self_collision_pairs, meshes]
      properties:
        name:
          description: "The `<robot name>`."
          type: string
        links:
          type: integer
          minimum: 1
        collision_shapes:
          description: Collision shapes over all links.
          type: integer
          minimum: 0
        self_collision_pairs:
          description: "Link pairs checked for self-collision."
          type: integer
          minimum: 0
        meshes:
          type: array
          items:
            type: object
            additionalProperties: false
            required: [filename, link, used_as, vertices, hull_vertices]
            properties:
              filename:
                type: string
              link:
                type: string
              used_as:
                description: "`convex_hull`: the distance is to the hull of the mesh's vertices."
                type: string
                enum: [convex_hull]
              vertices:
                type: integer
                minimum: 0
              hull_vertices:
                type: integer
                minimum: 0

    TrainingProgress:
      description: |
        v1.1. An asynchronous `PUT`'s progress. Beside a served version (in
        `EnvironmentState`): a replacement that trains (`status: training`) or failed
        (`status: failed`, with `error`) while that version keeps serving.
      type: object
      additionalProperties: false
      required: [accepted_at]
      properties:
        accepted_at:
          type: string
          format: date-time
        queued:
          description: |
            `true` while the training waits for one of the server's `--max-trainings` slots
            (accepted and stored, not computing yet); absent once it computes.
          type: boolean
        error:
          description: Why the training failed; `code` is the one the synchronous `PUT` would have answered.
          type: object
          additionalProperties: false
          required: [code, message]
          properties:
            code:
              type: string
              pattern: "^[a-z][a-z0-9_]*$"
            message:
              type: string

    TrainingState:
      description: |
        v1.1. An environment no version of which serves yet, known by its asynchronous
        `PUT`: the 202 answer, then `GET` until the training commits (the `EnvironmentState`,
        `ready`) or fails (`failed`, shown until the next `PUT` or `DELETE`).
      type: object
      additionalProperties: false
      required: [name, status, training, spec]
      properties:
        name:
          type: string
          pattern: "^[A-Za-z0-9_.-]{1,64}$"
        status:
          type: string
          enum: [training, failed]
        training:
          $ref: "#/components/schemas/TrainingProgress"
        spec:
          $ref: "#/components/schemas/EnvironmentSpec"

    EnvironmentStatus:
      description: |
        The environment's readiness: `ready` when a model answers its queries. `training`:
        an asynchronous `PUT` trains (no version serves yet, or a replacement trains while
        the current version serves); `failed`: it failed. A client must treat a value it
        does not know as not ready.
        `quarantined`: stored, but its stored state could not be loaded at start; listed under
        `quarantined` in `GET /v1/environments`, not served.
      type: string
      enum: [ready, quarantined, training, failed]

    EnvironmentList:
      type: object
      additionalProperties: false
      required: [environments]
      properties:
        environments:
          type: array
          items:
            $ref: "#/components/schemas/EnvironmentState"
        quarantined:
          description: Environments stored but not served (their stored state could not be loaded at start), with why; absent when there are none.
          type: array
          items:
            $ref: "#/components/schemas/QuarantinedEnvironment"
        training:
          description: v1.1. Environments no version of which serves, whose asynchronous `PUT` trains or failed; absent when there are none.
          type: array
          items:
            $ref: "#/components/schemas/TrainingState"

    QuarantinedEnvironment:
      type: object
      additionalProperties: false
      required: [name, status, reason]
      properties:
        name:
          type: string
        status:
          $ref: "#/components/schemas/EnvironmentStatus"
        reason:
          type: string
          minLength: 1

    QueryRequest:
      type: object
      additionalProperties: false
      required: [configurations]
      properties:
        configurations:
          type: array
          minItems: 1
          description: 1 to `--max-batch` (default 10000) configurations, each of length `dof`.
          items:
            $ref: "#/components/schemas/Configuration"
        mode:
          type: string
          enum: [model, hybrid, oracle, exact]
          default: model
        confidence:
          description: One-sided confidence of the lower bound, in (0, 1).
          type: number
          exclusiveMinimum: 0
          exclusiveMaximum: 1
          default: 0.95
        threshold:
          description: The hybrid's threshold on the model's lower bound.
          type: number
          default: 0.0
        oracle_samples:
          description: Readings averaged per oracle answer.
          type: integer
          minimum: 1
          maximum: 1000
          default: 5
        gradient:
          description: "Add `gradient` and `lower_bound_gradient` to the answer."
          type: boolean
          default: false
        model_version:
          description: |
            Pinned version (v1.1): answer from this model version while the server still
            holds it (`--pinned-versions`, default 4: the current version and the three
            before it), else 409 `version_gone`; so that an optimiser's iterations see one
            model while uploads and learning arrive. Omitted: the current version.
          type: integer
          minimum: 1
        self_distance:
          description: "v1.2, robots from URDF: add `self_distance` to the answer (a 422 for a planar arm or a robot with no pair checked)."
          type: boolean
          default: false

    QueryAnswer:
      type: object
      additionalProperties: false
      required: [model_version, distance, std, lower_bound, source]
      properties:
        model_version:
          description: The one model version every answer of this request came from.
          type: integer
          minimum: 1
        distance:
          type: array
          items:
            type: number
        std:
          description: "model: calibrated predictive std of the true distance; oracle: noise_std / sqrt(oracle_samples) (0 when unknown); exact: 0."
          type: array
          items:
            type: number
            minimum: 0
        lower_bound:
          description: "`distance - z * std`, `z = Phi^-1(confidence)`."
          type: array
          items:
            type: number
        source:
          description: "Who answered each configuration (`oracle` also for `mode: exact`)."
          type: array
          items:
            type: string
            enum: [model, oracle]
        gradient:
          description: "Only with `gradient: true`; per configuration the derivative of `distance` with respect to each joint angle."
          type: array
          items:
            type: array
            items:
              type: number
        lower_bound_gradient:
          description: "v1.1. Only with `gradient: true`; per configuration the derivative of `lower_bound` with respect to each joint angle. For `oracle` and `exact` answers (their lower bound is the distance minus a constant) it equals `gradient`."
          type: array
          items:
            type: array
            items:
              type: number
        self_distance:
          description: "v1.2. Only with `self_distance: true`; per configuration the smallest exact signed distance between two links checked for self-collision (negative: a self-penetration's depth). Always exact: the robot's own geometry is known, never learned."
          type: array
          items:
            type: number

    Tensor:
      type: object
      additionalProperties: false
      required: [shape, data]
      description: |
        Msgpack only: a float64 array. `data` is a msgpack `bin` of `product(shape) * 8`
        bytes, the values as little-endian IEEE 754 binary64 in row-major (C) order; numpy:
        `np.frombuffer(t["data"], "<f8").reshape(t["shape"])`. Configurations and gradients
        have shape `[n, dof]` (an answer without rows `[0, 0]`), per-configuration values
        `[n]`. Readers take plain msgpack arrays of numbers (or of arrays of numbers) in its
        place, and `data` as an array of numbers.
      properties:
        shape:
          type: array
          items:
            type: integer
            minimum: 0
        data:
          description: msgpack `bin` (format bin 8/16/32).
          type: string
          contentMediaType: application/octet-stream

    QueryRequestMsgpack:
      type: object
      additionalProperties: false
      required: [configurations]
      description: "`QueryRequest` as a msgpack map: `configurations` a `Tensor` of shape `[n, dof]`; `mode`, `confidence`, `threshold`, `oracle_samples`, `gradient`, `model_version` and (v1.2) `self_distance` as in `QueryRequest`, with its defaults."
      properties:
        configurations:
          $ref: "#/components/schemas/Tensor"
        mode:
          type: string
          enum: [model, hybrid, oracle, exact]
        confidence:
          type: number
        threshold:
          type: number
        oracle_samples:
          type: integer
        gradient:
          type: boolean
        model_version:
          type: integer
          minimum: 1
        self_distance:
          type: boolean

    QueryAnswerMsgpack:
      type: object
      required: [model_version, distance, std, lower_bound, source]
      description: "`QueryAnswer` as a msgpack map, the same numbers bit for bit: `distance`, `std`, `lower_bound` `Tensor`s of shape `[n]`, `source` an array of `model` / `oracle`, `gradient` and `lower_bound_gradient` (only with `gradient: true`) `Tensor`s of shape `[n, dof]`, `self_distance` (v1.2, only with `self_distance: true`) a `Tensor` `[n]`."
      properties:
        model_version:
          type: integer
          minimum: 1
        distance:
          $ref: "#/components/schemas/Tensor"
        std:
          $ref: "#/components/schemas/Tensor"
        lower_bound:
          $ref: "#/components/schemas/Tensor"
        source:
          type: array
          items:
            type: string
            enum: [model, oracle]
        gradient:
          $ref: "#/components/schemas/Tensor"
        lower_bound_gradient:
          $ref: "#/components/schemas/Tensor"
        self_distance:
          $ref: "#/components/schemas/Tensor"

    SamplesRequestMsgpack:
      type: object
      additionalProperties: false
      required: [configurations, distances]
      description: "`SamplesRequest` as a msgpack map: `configurations` a `Tensor` `[n, dof]`, `distances` a `Tensor` `[n]`."
      properties:
        configurations:
          $ref: "#/components/schemas/Tensor"
        distances:
          $ref: "#/components/schemas/Tensor"
        refit:
          type: boolean

    SamplesRequest:
      type: object
      additionalProperties: false
      required: [configurations, distances]
      properties:
        configurations:
          type: array
          minItems: 1
          items:
            $ref: "#/components/schemas/Configuration"
        distances:
          description: One measured distance per configuration, finite.
          type: array
          minItems: 1
          items:
            type: number
        refit:
          type: boolean
          default: false

    SuggestRequest:
      type: object
      additionalProperties: false
      required: [count]
      properties:
        count:
          description: How many configurations (1 to the server's batch limit, `--max-batch`).
          type: integer
          minimum: 1
        near:
          description: "The clearance that matters: configurations whose 95% lower bound is closest to it are preferred (where the model has no bound yet, its predicted distance). Omitted: the collision boundary (predicted distance closest to 0). Finite, within the largest distance the arm can have from the obstacles."
          type: number

    SuggestAnswer:
      type: object
      additionalProperties: false
      required: [model_version, configurations]
      properties:
        model_version:
          description: The model version that chose them.
          type: integer
          minimum: 1
        configurations:
          description: Within the joint limits; the half the model ranked first (rounded up), best first, then uniform draws.
          type: array
          items:
            $ref: "#/components/schemas/Configuration"

    # The page's data routes (UI endpoints, outside the contract).
    UiConfig:
      type: object
      additionalProperties: false
      required: [token_required, max_batch, version]
      properties:
        token_required:
          description: "Whether the data routes need `Authorization: Bearer TOKEN`."
          type: boolean
        max_batch:
          description: "`--max-batch`: the most configurations per request."
          type: integer
          minimum: 1
        version:
          description: The server's version.
          type: string
    UiPoint:
      type: array
      items:
        type: number
      minItems: 2
      maxItems: 2
    UiCoordinates:
      description: A point or vector in the world frame; 2 coordinates for the planar arm, 3 for a robot given by URDF.
      type: array
      items:
        type: number
      minItems: 2
      maxItems: 3
    UiPoint3:
      type: array
      items:
        type: number
      minItems: 3
      maxItems: 3
    UiTriangles:
      description: Three indices into `vertices` per triangle.
      type: array
      items:
        type: array
        items:
          type: integer
          minimum: 0
        minItems: 3
        maxItems: 3
    UiShape:
      description: |
        A shape to draw, named by its kind as obstacles are in a spec: `polygon` for the planar
        arm's links and obstacles; for a robot given by URDF, `solid` (a solid obstacle's surface
        as triangles) or `points` (a point cloud).
      oneOf:
        - type: object
          additionalProperties: false
          required: [polygon]
          properties:
            polygon:
              description: The vertices in order, in the world frame.
              type: array
              items:
                $ref: "#/components/schemas/UiPoint"
        - type: object
          additionalProperties: false
          required: [solid]
          properties:
            solid:
              type: object
              additionalProperties: false
              required: [kind, vertices, triangles]
              properties:
                kind:
                  description: What the spec made it from.
                  type: string
                  enum: [box, cylinder, sphere, capsule, convex]
                vertices:
                  description: The surface's vertices in the world frame.
                  type: array
                  items:
                    $ref: "#/components/schemas/UiPoint3"
                triangles:
                  $ref: "#/components/schemas/UiTriangles"
        - type: object
          additionalProperties: false
          required: [points]
          properties:
            points:
              type: object
              additionalProperties: false
              required: [positions, radius, total]
              properties:
                positions:
                  description: Sphere centres in the world frame, of at most 5000 points (an even stride through the cloud).
                  type: array
                  items:
                    $ref: "#/components/schemas/UiPoint3"
                radius:
                  description: Every sphere's radius.
                  type: number
                  minimum: 0
                total:
                  description: Points in the cloud.
                  type: integer
                  minimum: 1
    UiRobotShape:
      description: One collision shape of a robot given by URDF, in its own frame (the pose endpoint's `shapes` place it).
      type: object
      additionalProperties: false
      required: [link, kind, vertices, triangles]
      properties:
        link:
          description: The URDF link it belongs to.
          type: string
        kind:
          description: What it was made from (a mesh is drawn and used as its convex hull).
          type: string
          enum: [box, cylinder, capsule, sphere, convex_hull]
        vertices:
          description: The surface's vertices in the shape's frame.
          type: array
          items:
            $ref: "#/components/schemas/UiPoint3"
        triangles:
          $ref: "#/components/schemas/UiTriangles"
    UiScene:
      type: object
      additionalProperties: false
      required: [name, model_version, dimensions, joints, joint_limits, obstacles, extent, exact, plannable, samples]
      properties:
        name:
          type: string
        model_version:
          type: integer
          minimum: 1
        dimensions:
          description: 2 for the planar arm, 3 for a robot given by URDF.
          type: integer
          enum: [2, 3]
        joints:
          description: One name per joint (the URDF's joint names for a robot given by URDF).
          type: array
          items:
            type: string
        joint_limits:
          type: array
          items:
            $ref: "#/components/schemas/UiPoint"
        obstacles:
          type: array
          items:
            $ref: "#/components/schemas/UiShape"
        robot_shapes:
          description: A robot given by URDF only; every collision shape, in the order of the pose endpoint's `shapes`.
          type: array
          items:
            $ref: "#/components/schemas/UiRobotShape"
        extent:
          description: "`[min, max]` corners of a box holding the arm's reach and every obstacle."
          type: array
          minItems: 2
          maxItems: 2
          items:
            $ref: "#/components/schemas/UiCoordinates"
        exact:
          description: "Whether the exact geometry answers (`mode: exact`; a simulated sensor)."
          type: boolean
        plannable:
          description: Whether the plan endpoint plans for this robot (planar arms only so far; a robot given by URDF is answered 422).
          type: boolean
        samples:
          type: object
          additionalProperties: false
          required: [total, tips, distances]
          properties:
            total:
              description: Samples in the training set.
              type: integer
              minimum: 0
            tips:
              description: End positions (the tip link's origin for a robot given by URDF) of at most 5000 of them (an even stride through the set).
              type: array
              items:
                $ref: "#/components/schemas/UiCoordinates"
            distances:
              description: Their distance labels.
              type: array
              items:
                type: number
    UiPoseRequest:
      type: object
      additionalProperties: false
      required: [configurations]
      properties:
        configurations:
          type: array
          minItems: 1
          items:
            $ref: "#/components/schemas/Configuration"
    UiPoseAnswer:
      type: object
      additionalProperties: false
      required: [model_version, poses]
      properties:
        model_version:
          type: integer
          minimum: 1
        poses:
          type: array
          items:
            type: object
            additionalProperties: false
            required: [tip, closest]
            properties:
              links:
                description: The planar arm only; every link's collision shape (a `polygon`).
                type: array
                items:
                  $ref: "#/components/schemas/UiShape"
              shapes:
                description: A robot given by URDF only; where each of the scene's `robot_shapes` is.
                type: array
                items:
                  type: object
                  additionalProperties: false
                  required: [position, orientation]
                  properties:
                    position:
                      $ref: "#/components/schemas/UiPoint3"
                    orientation:
                      description: A unit quaternion `[x, y, z, w]` from the shape's frame to the world frame.
                      type: array
                      items:
                        type: number
                      minItems: 4
                      maxItems: 4
              tip:
                description: The end of the last link (the tip link's origin for a robot given by URDF).
                $ref: "#/components/schemas/UiCoordinates"
              closest:
                description: The nearest link-obstacle pair (a simulated sensor's exact geometry; null otherwise or without obstacles).
                type: [object, "null"]
                additionalProperties: false
                required: [distance, link, obstacle, point, normal]
                properties:
                  distance:
                    description: The signed distance (the exact query's answer).
                    type: number
                  link:
                    type: integer
                  shape:
                    description: A robot given by URDF only; the collision shape (an index into the scene's `robot_shapes`).
                    type: integer
                  obstacle:
                    type: integer
                  point:
                    description: The witness point on the link.
                    $ref: "#/components/schemas/UiCoordinates"
                  normal:
                    description: The unit normal from the link towards the obstacle.
                    $ref: "#/components/schemas/UiCoordinates"
    UiPlanRequest:
      type: object
      additionalProperties: false
      required: [start, goal]
      properties:
        start:
          $ref: "#/components/schemas/Configuration"
        goal:
          $ref: "#/components/schemas/Configuration"
        d_min:
          description: The clearance to keep and certify along the whole path.
          type: number
          default: 0.2
        mode:
          description: As `clearance plan --query-mode`.
          type: string
          enum: [model, hybrid, oracle, exact]
          default: model
    UiCheckPoint:
      type: object
      additionalProperties: false
      required: [at, lower_bound, source, estimate, readings]
      properties:
        at:
          description: The place on the path, `segment + fraction` (waypoint t at t).
          type: number
        lower_bound:
          description: The bound at the per-point confidence (null where none was had).
          type: [number, "null"]
        source:
          type: string
          enum: [model, sensor]
        estimate:
          description: The sensor's averaged estimate, where it was read.
          type: [number, "null"]
        readings:
          description: Sensor readings averaged into `estimate`.
          type: integer
          minimum: 0
    UiPlanAnswer:
      type: object
      additionalProperties: false
      required: [path, length, certified, min_lower_bound, check_points, oracle_calls, repairs, confidence,
        point_confidence, min_distance, iterations, requests, waypoints, seconds, model_version, mode,
        d_min, checks, violations]
      description: "`clearance plan`'s JSON line, and what the page draws."
      properties:
        path:
          type: array
          items:
            $ref: "#/components/schemas/Configuration"
        length:
          type: number
        certified:
          type: boolean
        min_lower_bound:
          type: [number, "null"]
        check_points:
          type: integer
        oracle_calls:
          type: integer
        repairs:
          type: integer
        confidence:
          type: number
        point_confidence:
          type: number
        reason:
          type: string
        min_distance:
          type: [number, "null"]
        iterations:
          type: integer
        requests:
          type: integer
        waypoints:
          type: integer
        seconds:
          type: number
        model_version:
          type: [integer, "null"]
        mode:
          type: string
          enum: [model, hybrid, oracle, exact]
        d_min:
          type: number
        checks:
          description: The last certificate's check points, in path order.
          type: array
          items:
            $ref: "#/components/schemas/UiCheckPoint"
        violations:
          description: Where the certificate failed.
          type: array
          items:
            type: object
            additionalProperties: false
            required: [at, lower_bound, source, estimate]
            properties:
              at:
                type: number
              lower_bound:
                type: [number, "null"]
              source:
                type: string
                enum: [model, sensor]
              estimate:
                type: [number, "null"]
