#!/usr/bin/env bash
# System packages for the headless rerun screenshot (Mesa's lavapipe Vulkan).
# Needs root (apt-get); does nothing when they are already there.
set -euo pipefail
if dpkg -s mesa-vulkan-drivers libvulkan1 >/dev/null 2>&1; then
  exit 0
fi
if [ "$(id -u)" != 0 ] && ! command -v sudo >/dev/null; then
  echo "setup_system: need root for apt-get install mesa-vulkan-drivers libvulkan1 (headless screenshots)" >&2
  exit 1
fi
sudo=""; [ "$(id -u)" = 0 ] || sudo=sudo
export DEBIAN_FRONTEND=noninteractive
$sudo apt-get update -qq
$sudo apt-get install -y -qq --no-install-recommends mesa-vulkan-drivers libvulkan1 >/dev/null
