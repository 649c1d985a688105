# One image for every FOAM service; compose and the Jetson run the same console scripts.
#
#   docker build -f deploy/docker/Dockerfile -t foam:latest .                  # vehicle
#   docker build -f deploy/docker/Dockerfile --build-arg EXTRAS=sim -t foam:sim .  # + sim
#
# The vehicle image carries no pybullet or matplotlib; only the sim image does.
ARG PYTHON_VERSION=3.11
FROM python:${PYTHON_VERSION}-slim

ARG EXTRAS=""
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# OpenCV (headless) needs GLib; the sim's EGL renderer needs Mesa's EGL and a compiler
# where pybullet has no wheel for the platform (aarch64)
RUN apt-get update \
 && apt-get install -y --no-install-recommends libglib2.0-0 \
 && if [ -n "$EXTRAS" ]; then \
      apt-get install -y --no-install-recommends libegl1 libgl1 g++; \
    fi \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/foam
# the project from its own files only (see .dockerignore): no runs/, no .venv
COPY pyproject.toml README.md ./
COPY foam_common ./foam_common
COPY services ./services
COPY sim ./sim
COPY foam_cli ./foam_cli
COPY deploy/config /etc/foam
RUN pip install ".${EXTRAS:+[$EXTRAS]}" \
 && if [ -n "$EXTRAS" ]; then apt-get purge -y g++ && apt-get autoremove -y; fi

# non-root; dialout opens the lidar and autopilot serial ports, video the camera
RUN useradd --system --uid 10001 --create-home --groups dialout,video foam
USER foam
WORKDIR /home/foam

# the container is healthy when its service answers on the bus (FOAM_SERVICE names it)
HEALTHCHECK --interval=10s --timeout=8s --start-period=30s --retries=3 \
  CMD foam status --require "${FOAM_SERVICE:?set FOAM_SERVICE}" --timeout 3 > /dev/null

STOPSIGNAL SIGTERM
CMD ["foam", "--help"]
