#!/usr/bin/env bash
# Installs what a headless OpenGL context (EGL + Mesa's llvmpipe, no display, no X) needs on Debian,
# for the SITL's raster camera, if missing. Called from scripts/setup.sh for both targets; needs root
# (or sudo) and the Debian archive. Without these packages the camera falls back to the raycast (slower).
set -euo pipefail
pkgs=(libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri)
if ! command -v apt-get >/dev/null 2>&1; then
  echo "install_gl: no apt-get here; install EGL + Mesa (${pkgs[*]}) yourself or the camera uses the raycast" >&2
  exit 0
fi
if dpkg-query -W -f='${Status}\n' "${pkgs[@]}" 2>/dev/null | grep -c "install ok installed" | grep -qx "${#pkgs[@]}"; then
  echo "install_gl: ${pkgs[*]} already installed"
  exit 0
fi
SUDO=""
if [[ $(id -u) -ne 0 ]]; then
  if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
    echo "install_gl: need root to apt-get install ${pkgs[*]}; the camera will use the raycast" >&2; exit 0
  fi
fi
$SUDO apt-get update -q
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${pkgs[@]}"
