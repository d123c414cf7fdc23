#!/usr/bin/env bash
# Debian/Ubuntu libraries that open3d needs at import time, and any packages named as arguments
# (`make test` adds chromium: the tests open the built book in a headless browser). Installs them
# with apt-get when run as root; otherwise says in one line what to install and fails.
set -euo pipefail
needed=(libusb-1.0-0 libgl1 libegl1 libgomp1 "$@")
missing=()
for pkg in "${needed[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if ! command -v apt-get >/dev/null 2>&1; then
  echo "geoloss: missing system packages ${missing[*]} (open3d needs libusb-1.0, libGL, libEGL, libgomp); install them with your package manager" >&2
  exit 1
fi
if [ "$(id -u)" -ne 0 ]; then
  echo "geoloss: missing system packages; run: sudo apt-get install -y ${missing[*]}" >&2
  exit 1
fi
echo "installing system packages: ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
apt-get install -y -q --no-install-recommends "${missing[@]}" >/dev/null 2>&1 || {
  apt-get update -q >/dev/null
  apt-get install -y -q --no-install-recommends "${missing[@]}" >/dev/null
}
