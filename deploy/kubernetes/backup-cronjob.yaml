# A nightly online backup: `mocapdb fetch-backup` (the service's own image) takes GET /v1/backup
# (a tar stream of everything needed to rebuild the store) with the first token into its own
# volume as mocapdb-<UTC time>.tar.part, checks it as `mocapdb verify-backup` does (the manifest,
# every entry's SHA-256), and only then names it mocapdb-<UTC time>.tar and removes the oldest
# beyond KEEP (the transfer within 6,600 s, the check after it within the job's 7,200 s): a
# cut transfer, an error answer or a damaged archive fails the job and is never kept as a
# backup. Uploads go on while it runs.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: mocapdb-backups
  namespace: mocapdb
  labels:
    app.kubernetes.io/name: mocapdb
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 50Gi
---
apiVersion: batch/v1
kind: CronJob
metadata:
  name: mocapdb-backup
  namespace: mocapdb
  labels:
    app.kubernetes.io/name: mocapdb-backup
spec:
  schedule: "17 3 * * *"
  timeZone: "Etc/UTC"
  concurrencyPolicy: Forbid
  startingDeadlineSeconds: 3600
  successfulJobsHistoryLimit: 3
  failedJobsHistoryLimit: 3
  jobTemplate:
    spec:
      backoffLimit: 2
      activeDeadlineSeconds: 7200
      template:
        metadata:
          labels:
            app.kubernetes.io/name: mocapdb-backup
        spec:
          restartPolicy: Never
          securityContext:
            runAsUser: 10001
            runAsGroup: 10001
            runAsNonRoot: true
            fsGroup: 10001
            seccompProfile:
              type: RuntimeDefault
          containers:
            - name: backup
              image: mocapdb:latest
              imagePullPolicy: IfNotPresent
              env:
                - name: MOCAPDB__AUTH__TOKENS
                  valueFrom:
                    secretKeyRef:
                      name: mocapdb-token
                      key: tokens
                - name: MOCAPDB_URL
                  value: "http://mocapdb.mocapdb.svc.cluster.local:8080"
                - name: KEEP
                  value: "14"
              command: ["mocapdb"]
              args: ["fetch-backup", "--url", "$(MOCAPDB_URL)", "--dir", "/backups",
                     "--keep", "$(KEEP)", "--timeout-secs", "6600"]
              resources:
                requests:
                  cpu: 50m
                  memory: 128Mi
                limits:
                  memory: 128Mi
              volumeMounts:
                - name: backups
                  mountPath: /backups
              securityContext:
                allowPrivilegeEscalation: false
                readOnlyRootFilesystem: true
                capabilities:
                  drop: ["ALL"]
          volumes:
            - name: backups
              persistentVolumeClaim:
                claimName: mocapdb-backups
