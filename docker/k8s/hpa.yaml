apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: motionsplice
  labels:
    app.kubernetes.io/name: motionsplice
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: motionsplice
  minReplicas: 2
  maxReplicas: 20
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 60
  behavior:
    scaleDown:
      # Streams are long-lived: scale down slowly so open websockets can finish.
      stabilizationWindowSeconds: 300
