#!/usr/bin/env bash
# Installs headless Chromium + chromedriver (Debian packages) for the ground station's browser test,
# if missing. Called from scripts/setup.sh; needs root (or sudo) and the Debian archive.
set -euo pipefail
if [[ -x /usr/bin/chromium && -x /usr/bin/chromedriver ]]; then
  echo "install_browser: chromium $(/usr/bin/chromium --version 2>/dev/null | awk '{print $2}') already installed"
  exit 0
fi
SUDO=""
if [[ $(id -u) -ne 0 ]]; then
  if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
    echo "install_browser: need root to apt-get install chromium chromium-driver" >&2; exit 1
  fi
fi
$SUDO apt-get update
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y --no-install-recommends chromium chromium-driver
/usr/bin/chromium --version
