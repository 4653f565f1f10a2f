# The paper's open-vocabulary perception (Grounding DINO + SAM + CLIP) with a mounted model cache.
#   docker compose -f compose.yaml -f deploy/compose.openvocab.yaml [-f deploy/compose.gpu.yaml] up --build
# The weights are not downloaded at run time: fill ${SCOUT_MODELS:-./models}/huggingface first (docs/deployment.md),
# e.g. HF_HOME=./models/huggingface huggingface-cli download IDEA-Research/grounding-dino-tiny
services:
  perception:
    build: {context: ., dockerfile: docker/Dockerfile, args: {EXTRAS: "perception,openvocab"}}
    environment:
      SCOUT_BACKEND: openvocab
      SCOUT_DETECTOR_MODEL: ${SCOUT_DETECTOR_MODEL:-IDEA-Research/grounding-dino-tiny}
      SCOUT_SEGMENTER_MODEL: ${SCOUT_SEGMENTER_MODEL:-facebook/sam-vit-base}
      SCOUT_EMBEDDER_MODEL: ${SCOUT_EMBEDDER_MODEL:-openai/clip-vit-base-patch32}
      HF_HOME: /models/huggingface
      HF_HUB_OFFLINE: "1"              # fail fast on a missing model instead of trying the network
      TRANSFORMERS_OFFLINE: "1"
    volumes:
      - ${SCOUT_MODELS:-./models}:/models:ro

  mission:
    command: ["scout", "run", "--connect", "tcp/router:7447", "--scenario", "${SCOUT_SCENARIO:-challenging}",
              "--method", "${SCOUT_METHOD:-scout}", "--perception", "openvocab",
              "--seed", "${SCOUT_SEED:-0}", "--robot", "${SCOUT_ROBOT:-robot0}", "--out", "/data/out/compose-mission",
              "--max-observations", "${SCOUT_MAX_OBSERVATIONS:-50}"]
