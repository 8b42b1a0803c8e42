# Formation GCS: the ground station in a container. Build: docker build -t formation-gcs .
# Serve (configs/gcs.docker.yaml, packaged: the API and the links on every interface, so the API needs a token;
# vehicles send MAVLink to UDP 14540-14543; the console is at http://localhost:8600/):
#   docker run -e GCS_API_TOKEN=... -p 8600:8600 -p 14540-14543:14540-14543/udp formation-gcs
# The demo (simulated fleet, live flight, result): docker run --rm formation-gcs demo
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    NUMBA_CACHE_DIR=/var/cache/formation-gcs

WORKDIR /app
COPY pyproject.toml README.md ./
COPY gcs ./gcs
COPY configs ./configs
COPY sim_bridge ./sim_bridge
COPY testbed ./testbed
# the CPU build of torch first: from PyPI, torch resolves to a multi-GB CUDA build;
# then the project as a package: its vehicle types, scenarios, configs and weights are package data
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0 \
    && pip install . \
    && useradd --create-home --uid 1000 gcs \
    && mkdir -p "$NUMBA_CACHE_DIR" /app/out /app/runs \
    && chown gcs "$NUMBA_CACHE_DIR" /app/out /app/runs

USER gcs
# compile the numba kernels once at build time, into the image's cache, so that the first run starts at once
RUN gcs warmup

ENTRYPOINT ["gcs"]
CMD ["serve", "--config", "configs/gcs.docker.yaml"]
