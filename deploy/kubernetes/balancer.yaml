# The balancer: nginx with deploy/balancer/nginx.conf (here with the replicas found through the
# headless Service slotvla-replicas), behind the Service `slotvla` that clients call on port 50051.
# Its probes ask the gRPC health service through the balancer, i.e. of some replica behind it.
apiVersion: v1
kind: ConfigMap
metadata:
  name: slotvla-balancer
  namespace: slotvla
data:
  nginx.conf: |
    # nginx in front of several `slotvla serve` replicas: gRPC (HTTP/2, plaintext behind the balancer).
    #
    # Episode affinity. A replica holds each live episode's slots in memory, so every call of an episode
    # must reach the replica that started it:
    # - unary calls (StartEpisode, Act, EndEpisode) carry `slotvla-episode: <id>` metadata, set by
    #   slotvla_client for every call of an episode; the id is chosen before StartEpisode, so hashing on
    #   it sends the first call where the later ones go. Consistent hashing moves only the episodes of a
    #   replica that left (they restart: NOT_FOUND, which the evaluator answers by restarting the episode).
    # - a StreamEpisode call is one HTTP/2 request, held on one upstream connection for its whole life.
    # Calls without the key (GetModelInfo, health, reflection) may go to any replica.
    #
    # Used as is by deploy/compose.yaml (replicas named slotvla-0 and slotvla-1); the replica test
    # (tests/test_deploy_replicas.py) runs Debian's nginx with this file, the upstream servers and the
    # listen address replaced by loopback ones. Kubernetes: deploy/kubernetes/balancer.yaml.
    worker_processes 1;

    events {
        worker_connections 4096;
    }

    http {
        resolver kube-dns.kube-system.svc.cluster.local valid=5s;
        # which replica answered each call of each episode (the replica test reads this)
        log_format slotvla '$msec|$request_uri|$http_slotvla_episode|$upstream_addr|'
                           '$upstream_trailer_grpc_status|$upstream_http_grpc_status';
        access_log /dev/stdout slotvla;

        upstream slotvla {
            zone slotvla 256k;  # shared memory, needed by 'resolve'
            hash $http_slotvla_episode consistent;
            # every ready pod of the headless Service, looked up again as pods come and go (nginx >= 1.27.3);
            # a replica that refuses a connection is skipped for 5 s, then tried again
            server slotvla-replicas.slotvla.svc.cluster.local:50051 resolve max_fails=1 fail_timeout=5s;
            keepalive 64;
        }

        server {
            listen 50051 http2;

            # a streamed episode is one request body as long as the episode: no size limit here, the
            # server enforces its own per message (ModelInfo.max_message_bytes)
            client_max_body_size 0;
            client_body_timeout 300s;
            keepalive_timeout 3600s;
            keepalive_requests 1000000;  # else nginx sends GOAWAY after 1000 calls on one connection

            location / {
                grpc_pass grpc://slotvla;
                grpc_read_timeout 300s;
                grpc_send_timeout 300s;
                grpc_socket_keepalive on;
                # only a failure to connect is retried on the next replica: a call that reached a replica
                # is not sent twice (an Act advances an episode), its client retries UNAVAILABLE itself
                grpc_next_upstream error timeout;
            }
        }
    }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: slotvla-balancer
  namespace: slotvla
  labels: {app.kubernetes.io/name: slotvla, app.kubernetes.io/component: balancer}
spec:
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: slotvla, app.kubernetes.io/component: balancer}
  template:
    metadata:
      labels: {app.kubernetes.io/name: slotvla, app.kubernetes.io/component: balancer}
    spec:
      containers:
        - name: nginx
          image: nginx:1.28
          ports:
            - {name: grpc, containerPort: 50051}
          readinessProbe:
            grpc: {port: 50051}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50051}
            periodSeconds: 15
            failureThreshold: 4
          volumeMounts:
            - {name: config, mountPath: /etc/nginx/nginx.conf, subPath: nginx.conf, readOnly: true}
      volumes:
        - name: config
          configMap: {name: slotvla-balancer}
---
apiVersion: v1
kind: Service
metadata:
  name: slotvla
  namespace: slotvla
  labels: {app.kubernetes.io/name: slotvla, app.kubernetes.io/component: balancer}
spec:
  selector: {app.kubernetes.io/name: slotvla, app.kubernetes.io/component: balancer}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc, appProtocol: kubernetes.io/h2c}
