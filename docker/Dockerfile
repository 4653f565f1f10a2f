# One image per service: `EXTRAS` selects the service's dependency group from pyproject.toml.
#   docker build -f docker/Dockerfile --build-arg EXTRAS=graph -t scout-graph .
FROM python:3.11-slim
ARG EXTRAS=""
RUN apt-get update \
 && apt-get install -y --no-install-recommends libusb-1.0-0 libgl1 libegl1 libgomp1 \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY pyproject.toml README.md ./
COPY common common
COPY services services
COPY scout scout
COPY scenarios scenarios
RUN pip install --no-cache-dir ".${EXTRAS:+[$EXTRAS]}"
ENV PYTHONUNBUFFERED=1
