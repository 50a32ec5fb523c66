apiVersion: v1
kind: ConfigMap
metadata:
  name: motionsplice-config
  labels:
    app.kubernetes.io/name: motionsplice
data:
  MOTIONSPLICE_LOG_LEVEL: "info"
  MOTIONSPLICE_MAX_STREAMS: "400"
  MOTIONSPLICE_MAX_DURATION_S: "60"
  MOTIONSPLICE_CORS_ORIGINS: ""
