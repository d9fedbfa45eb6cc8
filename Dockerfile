# One image for every service of the compose demo: router, bridge, agents.
# BASE_IMAGE: any Debian-like image with python3 (3.10+) and pip; the default is for users
# (the `docker` test builds its own base, as no registry serves one there).
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

# PIP_BREAK_SYSTEM_PACKAGES: a distribution's python3 (PEP 668) installs into the image too.
ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_BREAK_SYSTEM_PACKAGES=1

# PIP_OPTIONS: more `pip install` flags, e.g. "--no-index --no-build-isolation" for a base
# that already holds the dependencies and the build backend (an offline build).
ARG PIP_OPTIONS=""
# EXTRAS: the project's extras, e.g. "[ros2]" (what `swarm compose --ros2` builds with, for
# the ROS 2 face's xxhash); empty: the core install. (No file in / matches it as a glob.)
ARG EXTRAS=""

WORKDIR /app
COPY . /app
# A numeric, non-root user in group 0; /data (the recordings volume) is writable by group 0,
# so the image also runs under another uid in group 0 (compose --secure runs services as
# the owner of the credentials, see docs/security.md).
# DL3013 (pin pip versions): it installs this project; its dependencies are pinned by range in pyproject.toml.
# SC2086: $PIP_OPTIONS is split into flags on purpose.
# hadolint ignore=DL3013,SC2086
RUN python3 -m pip install --no-cache-dir $PIP_OPTIONS /app$EXTRAS \
    && useradd --no-log-init --create-home --uid 10001 --gid 0 swarm \
    && mkdir -p /data \
    && chown 10001:0 /data \
    && chmod 0775 /data

USER 10001:0
EXPOSE 7447
CMD ["swarm", "--help"]
