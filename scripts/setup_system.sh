#!/usr/bin/env bash
# System packages for the headless rerun screenshot (Mesa's lavapipe Vulkan).
# Needs root (apt-get); does nothing when they are already there.
set -euo pipefail
if dpkg -s mesa-vulkan-drivers libvulkan1 >/dev/null 2>&1; then
  exit 0
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends mesa-vulkan-drivers libvulkan1 >/dev/null
