# One multi-stage Dockerfile for every SCOUT image. EXTRAS picks the dependency group(s) of pyproject.toml:
#   docker build -f docker/Dockerfile --build-arg EXTRAS=graph -t scout-graph .
# Stages: "build" installs only that group into /opt/venv (no pip cache, no compilers) and prunes what no service
# loads (docker/prune.sh); "system" is the base image plus the few libraries the group's wheels link against and
# that environment, with package caches, docs and locales removed; "runtime" is that file system as one layer (a
# removal in a later layer would not shrink the image) and the code on top. Layers change in this order: system
# libraries and dependencies (from pyproject.toml, docker/requirements.py and docker/prune.sh alone), then the code,
# so a code-only change rebuilds just the last COPY layers. The project is not pip-installed: the code lives in /app
# (REPO_ROOT, where scenarios/ and services/perception/assets/ are found) on PYTHONPATH, `scout` is a small launcher.
# EXCLUDE drops packages an image does not need (the mission image: rerun-sdk, only for `scout run --rerun`).
# PIP_EXTRA_INDEX_URL picks a torch build for the openvocab group, e.g. https://download.pytorch.org/whl/cpu for a
# CPU-only image (the default PyPI wheel bundles CUDA). .dockerignore (the legacy builder of Engine 20.10) and
# docker/Dockerfile.dockerignore (BuildKit) keep .venv, out/ (certificates, passwords) and models/ out of the context.
ARG BASE=python:3.11-slim

FROM ${BASE} AS build
ARG EXTRAS=""
# binutils: strip debug sections that some wheels ship (pybullet's module: 134 MB with them, 8 MB without).
RUN apt-get update && apt-get install -y --no-install-recommends binutils && rm -rf /var/lib/apt/lists/* \
 && python -m venv --without-pip /opt/venv \
 && printf '%s\n' '#!/opt/venv/bin/python' 'import sys' 'from scout.cli import main' 'sys.exit(main())' \
      >/opt/venv/bin/scout && chmod 755 /opt/venv/bin/scout
ARG EXCLUDE=""
ARG PIP_EXTRA_INDEX_URL=""
COPY pyproject.toml docker/requirements.py docker/prune.sh /tmp/build/
RUN python /tmp/build/requirements.py /tmp/build/pyproject.toml "${EXTRAS}" /tmp/build --exclude "${EXCLUDE}" \
 && pip --python /opt/venv/bin/python install --no-cache-dir \
      ${PIP_EXTRA_INDEX_URL:+--extra-index-url "$PIP_EXTRA_INDEX_URL"} -r /tmp/build/requirements.txt \
 && if [ -s /tmp/build/nodeps.txt ]; then pip --python /opt/venv/bin/python install --no-cache-dir --no-deps \
      -r /tmp/build/nodeps.txt; fi \
 && sh /tmp/build/prune.sh /opt/venv

FROM ${BASE} AS system
ARG EXTRAS=""
# open3d-cpu (graph, planner) links libGL/libEGL for its visualiser, which SCOUT never opens: the GL dispatch
# libraries of libglvnd are unpacked on their own (the packages would pull Mesa and LLVM, about 150 MB, along),
# the X11 client library and libusb are installed. Nothing is added for sim, perception and the mission. The base
# interpreter's own pip/setuptools go too: /opt/venv is complete and nothing installs at run time.
RUN case ",${EXTRAS}," in *,graph,*|*,planner,*) \
      apt-get update && apt-get install -y --no-install-recommends libx11-6 libusb-1.0-0 \
      && cd /tmp && apt-get download libgl1 libglx0 libglvnd0 libegl1 \
      && for deb in ./*.deb; do dpkg-deb -x "$deb" /tmp/glvnd; done \
      && cp -a /tmp/glvnd/usr/lib/. /usr/lib/ && rm -rf /tmp/glvnd /tmp/*.deb ;; esac \
 && apt-get clean && rm -rf /var/lib/apt/lists/* /var/cache/apt/* /var/cache/debconf/*-old /var/log/* \
      /usr/share/doc/* /usr/share/man/* /usr/share/info/* /usr/share/locale/* /root/.cache \
 && (python -m pip uninstall -y -q pip setuptools wheel >/dev/null 2>&1 || true)
COPY --from=build /opt/venv /opt/venv

FROM scratch AS runtime
COPY --from=system / /
ENV PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin VIRTUAL_ENV=/opt/venv \
    LANG=C.UTF-8 PYTHONPATH=/app PYTHONUNBUFFERED=1
WORKDIR /app
COPY pyproject.toml README.md ./
COPY scenarios scenarios
COPY common common
COPY services services
COPY scout scout
# The healthcheck (liveliness token on the router); deploy/ is not part of the package.
COPY deploy/healthcheck.py deploy/healthcheck.py
CMD ["python"]
