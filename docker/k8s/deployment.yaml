# The grasp service on Kubernetes: stateless, so it scales by replicas (see hpa.yaml).
#   kubectl apply -f docker/k8s/
# The model comes from the image (/app/models/cffgn-synthetic.onnx). To serve another one without
# rebuilding, put it in a ConfigMap (an ONNX file under 1 MiB fits) and point CFFGN_MODEL at it:
#   kubectl create configmap cffgn-model --from-file=model.onnx=path/to/other.onnx
#   kubectl set env deployment/cffgn-grasp CFFGN_MODEL=/models/model.onnx
apiVersion: apps/v1
kind: Deployment
metadata:
  name: cffgn-grasp
  labels:
    app.kubernetes.io/name: cffgn-grasp
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: cffgn-grasp
  template:
    metadata:
      labels:
        app.kubernetes.io/name: cffgn-grasp
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
      containers:
        - name: grasp
          image: cffgn-service:latest
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8000
          env:
            - name: HOST
              value: "0.0.0.0"
            - name: PORT
              value: "8000"
            - name: CFFGN_MODEL
              value: /app/models/cffgn-synthetic.onnx
            # onnxruntime threads = the CPU limit, so replicas do not fight over cores.
            - name: CFFGN_THREADS
              value: "2"
            - name: CFFGN_WORKERS
              value: "2"
            - name: CFFGN_QUEUE
              value: "4"
            # Under the pod's grace period (30 s): SIGTERM exits within this, whatever clients do.
            - name: CFFGN_SHUTDOWN_TIMEOUT
              value: "8"
            - name: CFFGN_API_KEY
              valueFrom:
                secretKeyRef:
                  name: cffgn-api-key
                  key: key
                  optional: true
          # Memory for the settings above (docs/service.md, "Memory"): about 130 MiB at rest, up to
          # 560 MiB per worker (a 4096 x 4096 image at size 2048), 90 MiB per admitted request
          # (a 32 MB body) and 136 KiB per open connection (a full read buffer), 4096 of them at
          # the default cap: 130 + 2 x 560 + 6 x 90 + 544 = 2334 MiB at most. More workers, queue
          # places or connections: raise it.
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 2560Mi
          startupProbe:
            httpGet:
              path: /health
              port: http
            periodSeconds: 2
            failureThreshold: 30
          livenessProbe:
            httpGet:
              path: /health
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          readinessProbe:
            httpGet:
              path: /ready
              port: http
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp          # a writable /tmp under the read-only root (uploads stay in memory)
              mountPath: /tmp
            - name: models       # optional: another model, see the comment at the top
              mountPath: /models
              readOnly: true
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 256Mi
        - name: models
          configMap:
            name: cffgn-model
            optional: true
