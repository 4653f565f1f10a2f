# Perception on the host's NVIDIA GPU (needs the NVIDIA Container Toolkit). Without this file perception runs on CPU.
#   docker compose -f compose.yaml -f deploy/compose.gpu.yaml up --build
# A reservation that cannot be met fails the container's start ("could not select device driver"), which is why it
# lives in an override and not in compose.yaml.
services:
  perception:
    environment:
      SCOUT_DEVICE: ${SCOUT_DEVICE:-auto}   # openvocab backend: cuda when torch sees the GPU, else cpu
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
