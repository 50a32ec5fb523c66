# Several stateless replicas behind nginx, which passes websocket upgrades.
#   docker compose -f docker/compose.yaml up --build --scale motionsplice=3
name: motionsplice
services:
  motionsplice:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: motionsplice:latest
    environment:
      MOTIONSPLICE_LOG_LEVEL: info
      # Same secret on every replica: any replica can verify and recompute any splice id.
      MOTIONSPLICE_ID_SECRET: ${MOTIONSPLICE_ID_SECRET:-change-me}
      MOTIONSPLICE_API_KEY: ${MOTIONSPLICE_API_KEY:-}  # empty: no key
      # Only nginx reaches the replicas (no published ports): its X-Forwarded-For names the client.
      MOTIONSPLICE_FORWARDED_ALLOW_IPS: "*"
      # 1 worker: ~360 MiB idle + ~11.7 MiB per open 60 s stream (bench/stream_memory.py): 42 streams
      # fill 83% of 1g (48 measured 924 MiB).
      MOTIONSPLICE_MAX_STREAMS: "42"
    deploy:
      replicas: 3
      resources:
        limits:
          cpus: "1.0"
          memory: 1g
    healthcheck:
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2).status == 200 else 1)"]
      interval: 10s
      timeout: 3s
      retries: 3
      start_period: 20s
    read_only: true
    tmpfs:
      - /tmp
    restart: unless-stopped
  lb:
    image: nginx:1.27-alpine
    depends_on:
      motionsplice:
        condition: service_healthy
    ports:
      - "8000:80"
    volumes:
      - ./nginx/nginx.conf:/etc/nginx/nginx.conf:ro
    restart: unless-stopped
