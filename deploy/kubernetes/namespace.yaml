# Everything of mocapdb lives in this namespace: `kubectl apply -f deploy/kubernetes/`.
# Another namespace: change it here, in every manifest's metadata.namespace, and in
# MOCAPDB__SERVER__ALLOWED_HOSTS (statefulset.yaml) and the backup URL (backup-cronjob.yaml).
apiVersion: v1
kind: Namespace
metadata:
  name: mocapdb
  labels:
    app.kubernetes.io/name: mocapdb
