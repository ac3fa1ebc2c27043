# depthswarm image: Ray head/worker for `ray start`, KubeRay and `docker run`.
# Build from the repository root:
#   docker build -f deploy/Dockerfile -t depthswarm:0.1.0 .
# (BuildKit reads deploy/Dockerfile.dockerignore, a link to deploy/.dockerignore.)
# Debian 12 pinned: the GL package names below were checked against it
# (`apt-get install -s`). On a newer base, check libosmesa6 still exists: Mesa
# has been retiring OSMesa in favour of EGL.
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# Headless GL for MuJoCo: Mesa EGL (MUJOCO_GL=egl, the default) through libglvnd,
# and OSMesa (MUJOCO_GL=osmesa, the software fallback). wget: KubeRay's exec
# readiness/liveness probes call it in the Ray container.
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        libegl1 libegl-mesa0 libgl1-mesa-dri libglvnd0 libosmesa6 wget \
    && rm -rf /var/lib/apt/lists/*

# The CPU build of torch first, from PyTorch's CPU index, so that installing the
# project below keeps it instead of pulling the CUDA wheels from PyPI.
RUN pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0
# The Ray that pyproject.toml pins and the KubeRay manifests name (rayVersion): every node and
# every driver of a cluster must run the same one.
RUN pip install "ray[default]==2.61.0"

COPY . /opt/depthswarm/src
RUN pip install /opt/depthswarm/src

RUN useradd --create-home --uid 1000 --shell /bin/bash depthswarm \
    && mkdir -p /home/depthswarm/runs \
    && chown depthswarm:depthswarm /home/depthswarm/runs
USER depthswarm
WORKDIR /home/depthswarm

ENV MUJOCO_GL=egl \
    PYOPENGL_PLATFORM=egl \
    LP_NUM_THREADS=1 \
    RAY_AUTH_MODE=token

# Ray's ports: GCS, dashboard (bound to loopback unless --dashboard-host says
# otherwise), Ray Client. Publish none of them to a public interface.
EXPOSE 6379 8265 10001
CMD ["python", "-m", "learner.main", "--actors", "2"]
