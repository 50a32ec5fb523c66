# motionsplice service image: slim Python, non-root, built-in database baked at build time.
# Build from the repository root:  docker build -f docker/Dockerfile -t motionsplice .
FROM node:20-slim AS viewer
WORKDIR /viewer
COPY viewer/package.json viewer/package-lock.json ./
RUN npm ci --no-audit --no-fund
COPY viewer/index.html viewer/viewer.js ./

FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY service ./service
COPY client ./client
RUN pip install --no-cache-dir --prefix=/install '.[fast]'

FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    MOTIONSPLICE_DATA=/opt/motionsplice/builtin.npz \
    MOTIONSPLICE_VIEWER_DIR=/opt/motionsplice/viewer \
    NUMBA_CACHE_DIR=/opt/motionsplice/numba-cache \
    # numba keys its cache by the CPU it compiled for: generic code loads on any x86-64 host
    # (no slower here: walk_both 12.3-12.9 against 12.1-14.0 ms host-tuned, an ad hoc side-by-side run)
    NUMBA_CPU_NAME=generic \
    PROMETHEUS_MULTIPROC_DIR=/tmp/motionsplice-metrics
COPY --from=build /install /usr/local
COPY --from=viewer /viewer /opt/motionsplice/viewer
RUN useradd --system --uid 10001 --home-dir /nonexistent --shell /usr/sbin/nologin motionsplice \
    && mkdir -p /opt/motionsplice \
    # Bake the deterministic built-in database once, so replicas start without generating it,
    # and compile the kernels into numba's cache (read-only at run time: each process copies it
    # to /tmp before numba loads it, core/kernels.py `usable_cache_dir`).
    && motionsplice bake /opt/motionsplice/builtin.npz \
    && python -c "from motionsplice.core import kernels; assert kernels.ENABLED; kernels.warm()" \
    && chown -R root:root /opt/motionsplice && chmod -R a+rX /opt/motionsplice
USER motionsplice
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
    CMD python -c "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2).status == 200 else 1)"
ENTRYPOINT ["motionsplice", "serve", "--host", "0.0.0.0", "--port", "8000"]
CMD ["--workers", "2"]
