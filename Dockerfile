# One image for every service of the compose demo: router, bridge, agents.
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
COPY . /app
RUN pip install /app \
    && useradd --create-home --uid 1000 swarm \
    && mkdir -p /data \
    && chown swarm /data

# Recordings go to /data (a named volume in docker-compose.yml).
USER swarm
EXPOSE 7447
CMD ["swarm", "--help"]
