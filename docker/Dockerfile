# The grasp service: FastAPI + onnxruntime on CPU, no torch.
#   docker build -f docker/Dockerfile -t cffgn-service .        (from the repository root; or `make docker`)
#   docker run --rm -p 8000:8000 cffgn-service
FROM python:3.11.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app

# Only the service's pinned requirements (requirements/service.txt has no torch).
COPY requirements/service.txt requirements/service.txt
RUN pip install --no-cache-dir -r requirements/service.txt

COPY grasp/ grasp/
COPY service/ service/
# The shipped model; mount another over /models and set CFFGN_MODEL to use it instead.
COPY models/cffgn-synthetic.onnx models/cffgn-synthetic.onnx

RUN useradd --system --uid 10001 --no-create-home --shell /usr/sbin/nologin grasp
USER 10001

# Settings, all overridable with `docker run -e NAME=value` (see docs/service.md).
ENV HOST=0.0.0.0 \
    PORT=8000 \
    CFFGN_MODEL=/app/models/cffgn-synthetic.onnx \
    CFFGN_THREADS=0 \
    CFFGN_WORKERS=2 \
    CFFGN_QUEUE=4 \
    CFFGN_MAX_BODY_BYTES=33554432 \
    CFFGN_MAX_PIXELS=16777216 \
    CFFGN_MEMORY_SLACK_MIB=256 \
    CFFGN_MAX_CONNECTIONS=4096 \
    CFFGN_KEEP_ALIVE_TIMEOUT=5 \
    CFFGN_READ_TIMEOUT=20 \
    CFFGN_SHUTDOWN_TIMEOUT=8

EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen(f\"http://127.0.0.1:{os.environ.get('PORT', '8000')}/health\", timeout=4)"]

CMD ["python", "-m", "service"]
