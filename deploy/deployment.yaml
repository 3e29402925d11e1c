# maskgrasp on Kubernetes, one process per pod (the default image, no Ray):
#   kubectl apply -f deploy/deployment.yaml
# A Deployment (readiness on /readyz: a pod takes traffic once its model is warm; liveness on
# /healthz), a ClusterIP Service on port 80 and a CPU HorizontalPodAutoscaler.
# Overload is answered by each pod itself (503 + Retry-After, MASKGRASP_MAX_QUEUED_REQUESTS);
# the HPA adds pods when CPU stays high. docs/scaling.md explains the figures.
# tests/test_deploy_manifests.py checks ports, probes and env against service/settings.py.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: maskgrasp
  labels:
    app.kubernetes.io/name: maskgrasp
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: maskgrasp
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: maskgrasp
    spec:
      # Longer than MASKGRASP_GRACEFUL_SHUTDOWN_S: SIGTERM lets the requests in flight finish.
      terminationGracePeriodSeconds: 40
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
      containers:
        - name: maskgrasp
          image: maskgrasp:latest
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
          env:
            - name: MASKGRASP_HOST
              value: "0.0.0.0"
            - name: MASKGRASP_PORT
              value: "8000"
            - name: MASKGRASP_MODEL_DIR
              value: /app/models/default
            # One onnxruntime thread per CPU of the limit below.
            - name: MASKGRASP_INTRA_OP_THREADS
              value: "1"
            - name: MASKGRASP_MAX_QUEUED_REQUESTS
              value: "8"
            - name: MASKGRASP_GRACEFUL_SHUTDOWN_S
              value: "30"
            # X-Maskgrasp-Replica names the pod that answered.
            - name: MASKGRASP_REPLICA_ID
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
            limits:
              cpu: "1"
              memory: 2Gi
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            failureThreshold: 30
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
---
apiVersion: v1
kind: Service
metadata:
  name: maskgrasp
  labels:
    app.kubernetes.io/name: maskgrasp
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: maskgrasp
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
---
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: maskgrasp
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: maskgrasp
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
