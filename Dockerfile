# One image for every service of compose.yaml; the service is chosen by the compose `command`.
FROM python:3.11-slim
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*
# the CPU build of torch first, so no dependency pulls a CUDA build
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md ./
COPY schemas schemas
COPY canbus canbus
COPY runtime runtime
COPY crane crane
COPY cameras cameras
COPY services services
COPY models models
COPY sim sim
COPY config config
RUN pip install .
RUN useradd --create-home loader && mkdir -p /app/out && chown loader /app/out
USER loader
CMD ["python", "-m", "runtime.health"]
