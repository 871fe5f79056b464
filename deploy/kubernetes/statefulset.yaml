# mocapdb as a StatefulSet of one: the store is one sled database that one process holds
# (its file lock refuses a second), so there is one replica, and an update stops the old pod
# before the new one opens the volume.
#
# Memory (resources below; the env settings are config/default.toml's, see there):
#   heavy requests (ingest, import, compress, estimate, search): MAX_HEAVY_REQUESTS = 4 slots,
#     each allowed MAX_REQUEST_MEMORY_BYTES = 256 MiB (413 over_memory_budget past it, checked
#     before the memory is used; it must be at least 2 x body_limit_bytes = 2 x 64 MiB = 128 MiB,
#     and the service refuses to start when slots x budget exceeds its memory):
#     4 x 256 MiB                                                             = 1024 MiB
#   resident at rest: the models and every take's search features; measured 66 MB for the
#     bundled sample (95 MB peak while the first start trains on it), and it grows about
#     55 bytes per stored frame whatever the settings, plus the feature rows' cache, at most
#     search.max_feature_memory_bytes (256 MiB) per body (BENCHMARKS.md, "Start-up against the
#     stored frames"; before issue 27's background load: 1.7 KB per frame for one long take)
#   sled's page cache: what has been read, at most sled's default 1 GiB per body (not a
#     setting here), so it grows with the store
#   limit 2 GiB = 1 GiB for the heavy slots + 1 GiB for the rest: (1024 - 66 - 256) MiB / 55 B
#     is about 13 million stored frames (31 hours at 120 Hz) with nothing in sled's cache, fewer
#     with it (store.cache_capacity_bytes bounds it). Add 55 MB per further million frames,
#     or lower MAX_HEAVY_REQUESTS (4 x 256 MiB is what the service would derive itself from a
#     2 GiB cgroup with 2 CPUs: two slots per core, half the memory). The settings are given
#     explicitly so a node whose cgroup the service cannot read (cgroup v1) does not make it
#     derive its budget from the node's memory.
#   request = limit, so the pod is not the first evicted under memory pressure.
# CPU: 2 cores as the limit (the heavy work is parallel), 1 requested.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: mocapdb
  namespace: mocapdb
  labels:
    app.kubernetes.io/name: mocapdb
spec:
  serviceName: mocapdb-headless
  replicas: 1
  podManagementPolicy: OrderedReady
  updateStrategy:
    type: RollingUpdate
  selector:
    matchLabels:
      app.kubernetes.io/name: mocapdb
  template:
    metadata:
      labels:
        app.kubernetes.io/name: mocapdb
    spec:
      # The Dockerfile's user; the volume is made writable for its group.
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        runAsNonRoot: true
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      # SIGTERM: idle connections close at once, requests in flight get shutdown_grace_secs
      # (10 s), then sled flushes.
      terminationGracePeriodSeconds: 30
      # No MOCAPDB_PORT=tcp://...-style variables for the Services: the settings come from
      # MOCAPDB__* alone.
      enableServiceLinks: false
      containers:
        - name: mocapdb
          # Build with the repository's Dockerfile and push to your registry.
          image: mocapdb:latest
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
          env:
            - name: MOCAPDB__AUTH__TOKENS
              valueFrom:
                secretKeyRef:
                  name: mocapdb-token
                  key: tokens
            # The names clients use (else 421); probes come by pod IP, which is always allowed
            # on the 0.0.0.0 bind.
            - name: MOCAPDB__SERVER__ALLOWED_HOSTS
              value: "mocapdb,mocapdb.mocapdb,mocapdb.mocapdb.svc,mocapdb.mocapdb.svc.cluster.local"
            - name: MOCAPDB__SERVER__MAX_HEAVY_REQUESTS
              value: "4"
            - name: MOCAPDB__SERVER__MAX_REQUEST_MEMORY_BYTES
              value: "268435456"
            - name: MOCAPDB__LOG__FORMAT
              value: "json"
          resources:
            requests:
              cpu: "1"
              memory: 2Gi
            limits:
              cpu: "2"
              memory: 2Gi
          # A first start trains the models on the bundled sample before it listens; the
          # startup probe gives it 15 minutes before liveness counts.
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 90
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 20
            timeoutSeconds: 5
            failureThreshold: 3
          # /readyz is 200 while the store is read-only (a full disk: reads are served, writes
          # get 507; its body says read_only), 503 while the store's schema is not this build's.
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 3
          volumeMounts:
            - name: data
              mountPath: /data
          # The service writes only under /data (store, model, the other bodies).
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
  volumeClaimTemplates:
    - metadata:
        name: data
        labels:
          app.kubernetes.io/name: mocapdb
      spec:
        accessModes: ["ReadWriteOnce"]
        # The store keeps each take's original and its compressed frames (BENCHMARKS.md,
        # "Originals"); writes are refused (507) once less than store.min_free_bytes (64 MiB)
        # would be left.
        resources:
          requests:
            storage: 20Gi
