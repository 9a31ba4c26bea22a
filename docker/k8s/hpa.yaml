# More replicas when the CPU is busy: each request is CPU-bound inference.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: cffgn-grasp
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: cffgn-grasp
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
