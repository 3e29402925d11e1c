# maskgrasp in cluster mode on Kubernetes through KubeRay (the operator must be installed):
#   kubectl apply -f deploy/rayservice.yaml
# The image is the Dockerfile's `cluster` target (docker build --target cluster -t
# maskgrasp:cluster .). serveConfigV2 runs service.cluster:app_builder: an ingress and
# autoscaled engine replicas (args are service.cluster.ClusterOptions; an unknown key fails).
# The head runs no replica (num-cpus 0); worker pods give 2 Ray CPUs each, one per replica.
# Serve answers on the head's port 8000 (KubeRay's <name>-serve-svc Service).
# tests/test_deploy_manifests.py loads the pod templates into the Kubernetes client's models
# and checks the Serve config against service/cluster.py and service/settings.py.
apiVersion: ray.io/v1
kind: RayService
metadata:
  name: maskgrasp
spec:
  serveConfigV2: |
    applications:
      - name: maskgrasp
        route_prefix: /
        import_path: service.cluster:app_builder
        args:
          min_replicas: 2
          max_replicas: 8
          target_ongoing_requests: 2
          replica_cpus: 1
  rayClusterConfig:
    rayVersion: "2.60.0"
    enableInTreeAutoscaling: true
    headGroupSpec:
      rayStartParams:
        num-cpus: "0"
        dashboard-host: 0.0.0.0
      template:
        spec:
          containers:
            - name: ray-head
              image: maskgrasp:cluster
              imagePullPolicy: IfNotPresent
              ports:
                - name: gcs-server
                  containerPort: 6379
                - name: dashboard
                  containerPort: 8265
                - name: client
                  containerPort: 10001
                - name: serve
                  containerPort: 8000
              env:
                - name: MASKGRASP_MODEL_DIR
                  value: /app/models/default
                - name: MASKGRASP_MAX_QUEUED_REQUESTS
                  value: "8"
              resources:
                requests:
                  cpu: "1"
                  memory: 2Gi
                limits:
                  cpu: "1"
                  memory: 2Gi
    workerGroupSpecs:
      - groupName: engines
        replicas: 1
        minReplicas: 1
        maxReplicas: 4
        rayStartParams:
          num-cpus: "2"
        template:
          spec:
            containers:
              - name: ray-worker
                image: maskgrasp:cluster
                imagePullPolicy: IfNotPresent
                env:
                  - name: MASKGRASP_MODEL_DIR
                    value: /app/models/default
                  - name: MASKGRASP_MAX_QUEUED_REQUESTS
                    value: "8"
                resources:
                  requests:
                    cpu: "2"
                    memory: 3Gi
                  limits:
                    cpu: "2"
                    memory: 3Gi
