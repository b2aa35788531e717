#!/usr/bin/env bash
# Headless Chromium for the viewer's browser test (tests/viz/test_viewer_browser.py): Debian's
# `chromium` package through apt-get. Idempotent: does nothing where chromium is on PATH.
# Needs root (or sudo) and the Debian package archive.
set -euo pipefail
if command -v chromium >/dev/null 2>&1; then
  echo "chromium is installed: $(chromium --version 2>/dev/null || echo chromium)"
  exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends chromium fonts-dejavu-core >/dev/null
echo "installed $(chromium --version)"
