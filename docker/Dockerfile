# One image per service: `EXTRAS` selects the service's dependency group(s) from pyproject.toml.
#   docker build -f docker/Dockerfile --build-arg EXTRAS=graph -t scout-graph .
# PIP_EXTRA_INDEX_URL picks a torch build for the openvocab group, e.g. https://download.pytorch.org/whl/cpu for a
# CPU-only image (the default PyPI wheel bundles CUDA). docker/Dockerfile.dockerignore keeps .venv, out/ (with
# certificates and passwords) and models/ out of the build context.
FROM python:3.11-slim
ARG EXTRAS=""
ARG PIP_EXTRA_INDEX_URL=""
RUN apt-get update \
 && apt-get install -y --no-install-recommends libusb-1.0-0 libgl1 libegl1 libgomp1 \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md ./
COPY common common
COPY services services
COPY scout scout
COPY scenarios scenarios
# Editable: the code finds scenarios/ and services/perception/assets/ next to itself (REPO_ROOT = /app), which a
# site-packages install would not carry.
RUN pip install --no-cache-dir ${PIP_EXTRA_INDEX_URL:+--extra-index-url "$PIP_EXTRA_INDEX_URL"} \
      -e ".${EXTRAS:+[$EXTRAS]}"
# The healthcheck (liveliness token on the router); deploy/ is not part of the package.
COPY deploy/healthcheck.py deploy/healthcheck.py
ENV PYTHONUNBUFFERED=1
