apiVersion: v1
kind: ConfigMap
metadata:
  name: motionsplice-config
  labels:
    app.kubernetes.io/name: motionsplice
data:
  MOTIONSPLICE_LOG_LEVEL: "info"
  # Per worker process. Measured: a worker idles at ~250 MB and each open 60 s stream adds ~11 MB
  # (frames plus its cached splice). 2 workers x (250 + 48 x 11) MB = 1.6 GB: within 85% of the
  # Deployment's 2Gi limit. Raise both together.
  MOTIONSPLICE_MAX_STREAMS: "48"
  MOTIONSPLICE_MAX_DURATION_S: "60"
  MOTIONSPLICE_CORS_ORIGINS: ""
