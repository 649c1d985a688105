# One image for every FOAM service; compose and the Jetson run the same console scripts.
#
#   docker build -f deploy/docker/Dockerfile -t foam:latest .                  # vehicle
#   docker build -f deploy/docker/Dockerfile --build-arg EXTRAS=sim -t foam:sim .  # + sim
#
# The vehicle image carries no pybullet or matplotlib; only the sim image does.
# BASE is any Debian-based image with python3 (>= 3.11, for tomllib) and its venv module:
# the official Python image by default; `make compose-test` passes a debootstrapped
# Debian 12 where no registry can be reached (--build-arg BASE=foam-base:bookworm).
ARG BASE=python:3.11-slim
FROM ${BASE}

ARG EXTRAS=""
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH

# OpenCV (headless) needs GLib; the sim's EGL renderer needs Mesa's EGL
RUN apt-get update \
 && apt-get install -y --no-install-recommends libglib2.0-0 \
 && if [ -n "$EXTRAS" ]; then apt-get install -y --no-install-recommends libegl1 libgl1; fi \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/foam
# the dependencies first, from pyproject.toml alone, so a code change rebuilds one small
# layer; a venv because Debian's own python3 refuses system-wide pip installs (PEP 668).
# pybullet has no wheel off x86_64 (a Jetson is aarch64): there it compiles, with a g++
# that leaves in the same layer
COPY pyproject.toml README.md ./
RUN python3 -m venv /opt/venv \
 && python3 -c "import sys, tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
print('\n'.join(p['dependencies'] + [d for e in sys.argv[1].split(',') if e \
for d in p['optional-dependencies'][e]]))" "$EXTRAS" > /tmp/requirements.txt \
 && if [ -n "$EXTRAS" ] && [ "$(uname -m)" != x86_64 ]; then \
      apt-get update && apt-get install -y --no-install-recommends g++ python3-dev; fi \
 && pip install -r /tmp/requirements.txt \
 && if [ -n "$EXTRAS" ] && [ "$(uname -m)" != x86_64 ]; then \
      apt-get purge -y --auto-remove g++ python3-dev && rm -rf /var/lib/apt/lists/*; fi

# the project from its own files only (.dockerignore keeps out runs/, .venv, tests, docs);
# one COPY and one RUN: every layer is a full copy of the tree under the vfs driver
COPY . /opt/foam
RUN pip install --no-deps . && rm -rf /opt/foam/build \
 && mkdir -p /etc/foam && cp deploy/config/*.toml /etc/foam/ \
 && useradd --system --uid 10001 --create-home --groups dialout,video foam
# non-root; dialout opens the lidar and autopilot serial ports, video the camera
USER foam
WORKDIR /home/foam

# the container is healthy when its service answers on the bus (FOAM_SERVICE names it)
HEALTHCHECK --interval=10s --timeout=8s --start-period=30s --retries=3 \
  CMD foam status --require "${FOAM_SERVICE:?set FOAM_SERVICE}" --timeout 3 > /dev/null

STOPSIGNAL SIGTERM
CMD ["foam", "--help"]
