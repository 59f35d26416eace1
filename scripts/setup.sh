#!/usr/bin/env bash
# One-time set-up of a fresh machine (Debian + CPython 3.11, root). Idempotent.
# torch is installed first and pinned: the local CPU wheel `torch==2.13.0`; a plain
# `torch` requirement would pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
need_apt=()
dpkg -s libusb-1.0-0 >/dev/null 2>&1 || need_apt+=(libusb-1.0-0)        # import open3d
dpkg -s liburdfdom-tools >/dev/null 2>&1 || need_apt+=(liburdfdom-tools) # check_urdf
dpkg -s chromium >/dev/null 2>&1 || need_apt+=(chromium)                 # the report test renders report.html
dpkg -s fonts-dejavu-core >/dev/null 2>&1 || need_apt+=(fonts-dejavu-core)
if [ ${#need_apt[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need_apt[@]}"
  else
    echo "setup: please install Debian packages: ${need_apt[*]} (sudo apt-get install ...)" >&2
  fi
fi
python3 -m pip install -q torch==2.13.0
python3 -m pip install -q -e '.[test]'
