# The tracker on CoTracker3 (--tracker cotracker3), over compose.yaml:
#   COTRACKER_CHECKPOINT=/abs/path/scaled_offline.pth \
#     docker compose -f compose.yaml -f compose.cotracker.yaml up -d --build
# The tracker gets an image of its own, with torch (build arg TRACKER_BACKEND=cotracker3); the other services keep
# the torch-free obik image. The checkpoint (CC-BY-NC-4.0, from facebookresearch/co-tracker) is mounted read-only:
# it is not shipped and never downloaded. Without a GPU in the container the tracker runs on the CPU (slowly).
services:
  tracker:
    image: ${OBIK_TRACKER_IMAGE:-obik-tracker-cotracker3:latest}
    build:
      args:
        TRACKER_BACKEND: cotracker3
    environment:
      TRACKER_BACKEND: cotracker3
      TRACKER_CHECKPOINT: /data/checkpoints/cotracker3.pth
    volumes:
      - ${COTRACKER_CHECKPOINT:?set COTRACKER_CHECKPOINT to the checkpoint file on the host}:/data/checkpoints/cotracker3.pth:ro
