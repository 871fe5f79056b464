# Clients (and the backup CronJob) reach the service at
# http://mocapdb.mocapdb.svc.cluster.local:8080; the headless Service is the StatefulSet's
# governing service (stable pod name mocapdb-0.mocapdb-headless).
apiVersion: v1
kind: Service
metadata:
  name: mocapdb
  namespace: mocapdb
  labels:
    app.kubernetes.io/name: mocapdb
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: mocapdb
  ports:
    - name: http
      port: 8080
      targetPort: http
      protocol: TCP
---
apiVersion: v1
kind: Service
metadata:
  name: mocapdb-headless
  namespace: mocapdb
  labels:
    app.kubernetes.io/name: mocapdb
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: mocapdb
  ports:
    - name: http
      port: 8080
      targetPort: http
      protocol: TCP
