# N `slotvla serve` replicas (the server image) and the headless Service the balancer resolves to
# reach each pod by its own address. Probes ask the gRPC health service (SERVING once the checkpoint is
# loaded and warmed up; NOT_SERVING while draining). The checkpoint comes from a volume claim.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: slotvla
  namespace: slotvla
  labels: {app.kubernetes.io/name: slotvla, app.kubernetes.io/component: replica}
spec:
  replicas: 2
  selector:
    matchLabels: {app.kubernetes.io/name: slotvla, app.kubernetes.io/component: replica}
  template:
    metadata:
      labels: {app.kubernetes.io/name: slotvla, app.kubernetes.io/component: replica}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9090"
    spec:
      # longer than SLOTVLA_GRACE_S, so a drain finishes its in-flight calls before SIGKILL
      terminationGracePeriodSeconds: 40
      containers:
        - name: slotvla
          image: slotvla-serve:latest
          env:
            - {name: SLOTVLA_PORT, value: "50051"}
            - {name: SLOTVLA_METRICS_PORT, value: "9090"}
            - {name: SLOTVLA_CHECKPOINT, value: /models/checkpoint}
            - {name: SLOTVLA_GRACE_S, value: "30"}
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9090}
          startupProbe:
            grpc: {port: 50051}
            periodSeconds: 5
            failureThreshold: 60
          readinessProbe:
            grpc: {port: 50051}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50051}
            periodSeconds: 15
            failureThreshold: 4
          resources:
            requests: {cpu: "2", memory: 2Gi}
            limits: {memory: 4Gi}
          volumeMounts:
            - {name: checkpoint, mountPath: /models/checkpoint, readOnly: true}
      volumes:
        - name: checkpoint
          persistentVolumeClaim: {claimName: slotvla-checkpoint, readOnly: true}
---
apiVersion: v1
kind: Service
metadata:
  name: slotvla-replicas
  namespace: slotvla
  labels: {app.kubernetes.io/name: slotvla, app.kubernetes.io/component: replica}
spec:
  clusterIP: None  # headless: DNS answers with every ready pod, which the balancer hashes over
  selector: {app.kubernetes.io/name: slotvla, app.kubernetes.io/component: replica}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
    - {name: metrics, port: 9090, targetPort: metrics}
