apiVersion: v1
kind: ConfigMap
metadata:
  name: motionsplice-config
  labels:
    app.kubernetes.io/name: motionsplice
data:
  MOTIONSPLICE_LOG_LEVEL: "info"
  # Per worker process. Measured (bench/stream_memory.py): a worker idles at ~360 MB with its
  # compute workers (~90 MB of it numba's compiled kernels) and each open 60 s stream adds ~12 MB
  # (frames plus its cached splice). 2 workers x (360 + 42 x 11.7) MiB = 1.7 GiB: 83% of the
  # Deployment's 2Gi limit. Raise both together.
  MOTIONSPLICE_MAX_STREAMS: "42"
  # Behind an Ingress (or a Service that rewrites client addresses) every connection comes from a
  # few proxy addresses: no per-address connection cap here; cap clients at the Ingress instead.
  MOTIONSPLICE_MAX_CONNECTIONS_PER_CLIENT: "0"
  MOTIONSPLICE_MAX_DURATION_S: "60"
  MOTIONSPLICE_CORS_ORIGINS: ""
