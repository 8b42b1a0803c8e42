# Formation GCS: the demo in a container. Build: docker build -t formation-gcs .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    NUMBA_CACHE_DIR=/var/cache/formation-gcs

WORKDIR /app
COPY pyproject.toml README.md ./
COPY gcs ./gcs
COPY sim_bridge ./sim_bridge
COPY configs ./configs
COPY models ./models
# the CPU build of torch first: from PyPI, torch resolves to a multi-GB CUDA build;
# then the project, editable, so that the packages find configs/ and models/ beside them
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0 \
    && pip install -e . \
    && useradd --create-home --uid 1000 gcs \
    && mkdir -p "$NUMBA_CACHE_DIR" \
    && chown gcs "$NUMBA_CACHE_DIR"

USER gcs
# compile the numba kernels once at build time so that the first run starts at once
RUN gcs demo --out /tmp/warmup > /dev/null

ENTRYPOINT ["gcs"]
CMD ["demo", "--out", "/tmp/out"]
