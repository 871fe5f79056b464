# A nightly online backup: GET /v1/backup (a tar stream of everything needed to rebuild the
# store) with the first token, written to its own volume as mocapdb-<UTC time>.tar (a .part
# until the stream ended without error, so a cut transfer is never taken for a backup), the
# newest KEEP kept. Uploads go on while it runs.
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
              image: curlimages/curl:8.11.1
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
              command: ["/bin/sh", "-ec"]
              args:
                - |
                  rm -f /backups/mocapdb-*.tar.part   # a run cut short (one runs at a time)
                  stamp=$(date -u +%Y%m%dT%H%M%SZ)
                  part=/backups/mocapdb-$stamp.tar.part
                  curl --fail --silent --show-error --max-time 7000 \
                    -H "Authorization: Bearer ${MOCAPDB__AUTH__TOKENS%%,*}" \
                    -o "$part" "$MOCAPDB_URL/v1/backup"
                  mv "$part" "/backups/mocapdb-$stamp.tar"
                  ls -1t /backups/mocapdb-*.tar | tail -n +$((KEEP + 1)) | xargs -r rm -f
                  ls -l /backups
              resources:
                requests:
                  cpu: 50m
                  memory: 32Mi
                limits:
                  memory: 64Mi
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
