# The bearer token(s) writes and backups need (MOCAPDB__AUTH__TOKENS; comma-separated for
# several, the backup CronJob uses the first). Do not apply this example as it is: create the
# Secret from a random token instead,
#   kubectl -n mocapdb create secret generic mocapdb-token \
#     --from-literal=tokens="$(head -c 32 /dev/urandom | base64)"
# or keep this file out of git with the real value. Without a token the service refuses to
# start on its public bind.
apiVersion: v1
kind: Secret
metadata:
  name: mocapdb-token
  namespace: mocapdb
  labels:
    app.kubernetes.io/name: mocapdb
type: Opaque
stringData:
  tokens: change-me
