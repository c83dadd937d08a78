#!/usr/bin/env bash
# Install Debian's Chromium and its WebDriver for the console's browser test
# (test/test_console_browser.py drives /usr/bin/chromium through /usr/bin/chromedriver).
#
# Idempotent and quiet: does nothing when both are installed; otherwise one `apt-get update`
# and one install without recommends. Needs root (or sudo); ./dev.sh test runs it as root.
set -euo pipefail

PACKAGES=(chromium chromium-driver)

missing=()
for pkg in "${PACKAGES[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q 'install ok installed'; then
        missing+=("$pkg")
    fi
done
if [ "${#missing[@]}" -eq 0 ]; then
    exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    SUDO="sudo"
fi
export DEBIAN_FRONTEND=noninteractive
echo "browser-deps: installing ${missing[*]}"
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
echo "browser-deps: installed ${missing[*]}"
