#!/usr/bin/env bash
# Debian's ffmpeg for the network-camera tests and tools/network_stream_check.py: it plays the camera, sending H.264
# over UDP, RTSP or SRT (the appliance itself decodes through the FFmpeg inside OpenCV's wheel, not this binary).
set -euo pipefail
if command -v ffmpeg >/dev/null; then
  exit 0
fi
if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then
  echo "cannot install ffmpeg: needs root and apt-get" >&2
  exit 1
fi
apt-get update -qq
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends ffmpeg >/dev/null
