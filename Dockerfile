# One image for every Dexlab service (orchestrator, store, recorder, worker).
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libegl1 libgl1 libegl-mesa0 \
    && rm -rf /var/lib/apt/lists/*
ENV MUJOCO_GL=egl PYTHONUNBUFFERED=1
WORKDIR /app
COPY pyproject.toml README.md ./
COPY schemas schemas
COPY methods methods
COPY scenes scenes
COPY bus bus
COPY workers workers
COPY orchestrator orchestrator
COPY services services
COPY client client
COPY dexlab dexlab
RUN pip install --no-cache-dir .
ENTRYPOINT ["dexlab"]
