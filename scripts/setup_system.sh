#!/usr/bin/env bash
# Makes sure SAPIEN can find a Vulkan device on this machine, and that headless Chromium is there for the
# browser tests.
#
# A machine with an NVIDIA driver keeps its own. A CPU-only machine needs Mesa's lavapipe >= 24.3:
# older lavapipe lacks VK_KHR_external_semaphore_fd and SAPIEN then reports
# "failed to find a rendering device". Debian 12 ships Mesa 22.3, so there we take Mesa from
# bookworm-backports; Debian 13 ships Mesa 25 in main.
set -euo pipefail

min_mesa="24.3"
lvp_icd=/usr/share/vulkan/icd.d/lvp_icd.json

# Headless Chromium opens the meshcat page in the tests (tests/test_browser.py, lego_min/browser.py).
if ! command -v chromium >/dev/null 2>&1 && [ -z "${LEGO_CHROMIUM:-}" ]; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    echo "[setup] Installing Chromium (headless, for the browser tests) ..."
    (apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends chromium) \
      || echo "[setup] WARNING: Chromium could not be installed; tests/test_browser.py will fail." >&2
  else
    echo "[setup] No Chromium: the browser tests need it. Run as root: apt-get install -y chromium"
    echo "[setup] (or set LEGO_CHROMIUM to a Chrome/Chromium executable)."
  fi
fi

if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi >/dev/null 2>&1; then
  echo "[setup] NVIDIA driver found: keeping its Vulkan driver."
  exit 0
fi

mesa_version() { dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | sed -E 's/^[0-9]+://; s/[-+~].*//'; }
version_ok() { [ -n "$1" ] && [ "$(printf '%s\n%s\n' "$min_mesa" "$1" | sort -V | head -n1)" = "$min_mesa" ]; }

have=$(mesa_version || true)
if version_ok "$have" && [ -f "$lvp_icd" ] && ldconfig -p | grep -q libvulkan.so.1; then
  echo "[setup] Mesa lavapipe $have found (>= $min_mesa): CPU rendering is available."
  exit 0
fi

codename=$( (. /etc/os-release 2>/dev/null && echo "${VERSION_CODENAME:-}") || true)
if [ "$codename" = "bookworm" ]; then
  install_cmd='echo "deb http://deb.debian.org/debian bookworm-backports main" > /etc/apt/sources.list.d/bookworm-backports.list && apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y -t bookworm-backports mesa-vulkan-drivers libvulkan1'
else
  install_cmd='apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y mesa-vulkan-drivers libvulkan1'
fi

if [ "$(id -u)" != "0" ] || ! command -v apt-get >/dev/null 2>&1; then
  echo "[setup] No usable Vulkan device: Mesa lavapipe >= $min_mesa is needed (found: ${have:-none})."
  echo "[setup] Run as root, then run make again:"
  echo "    $install_cmd"
  exit 0   # the Python install still works; 'lego-min doctor' reports the missing renderer.
fi

echo "[setup] Installing Mesa lavapipe >= $min_mesa (found: ${have:-none}) ..."
bash -c "$install_cmd"
have=$(mesa_version || true)
if version_ok "$have"; then
  echo "[setup] Mesa lavapipe $have installed."
else
  echo "[setup] ERROR: Mesa lavapipe is still $have (< $min_mesa); rendering will fail." >&2
  exit 1
fi
