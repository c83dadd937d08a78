#!/usr/bin/env bash
# Install the Debian packages the vcan test VM (test/vm/exo_vm.py) needs.
#
# Idempotent: installs only what is missing, and runs `apt-get update` only when
# something must be installed. Meant for CI (root, fresh Debian 12) before the tests.
#   qemu-system-x86  software-emulated guest (this host's kernel has no CAN)
#   busybox-static   the guest's initramfs userland
#   kmod             depmod, to index the unpacked Debian kernel's modules
#   iproute2         `ip link add ... type vcan` inside the guest (after chroot)
#   can-utils        candump/cansend, handy for debugging inside the guest
# Then it prepares the VM image (kernel download + initramfs, cached outside the repo) unless
# EXO_VM_SKIP_PREPARE=1.
set -euo pipefail

PACKAGES=(qemu-system-x86 busybox-static kmod iproute2 can-utils)

missing=()
for pkg in "${PACKAGES[@]}"; do
    if dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q 'install ok installed'; then
        echo "vm-deps: $pkg already installed"
    else
        missing+=("$pkg")
    fi
done

# exo_vm.py fetches the kernel with `apt-get download`, so apt must know linux-image-amd64.
need_lists=0
if ! apt-cache show --no-all-versions linux-image-amd64 >/dev/null 2>&1; then
    echo "vm-deps: apt does not know linux-image-amd64 yet"
    need_lists=1
fi

if [ "${#missing[@]}" -eq 0 ] && [ "$need_lists" -eq 0 ]; then
    echo "vm-deps: no package to install"
else
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then
        SUDO="sudo"
    fi
    export DEBIAN_FRONTEND=noninteractive
    echo "vm-deps: apt-get update"
    $SUDO apt-get update -qq
    if [ "${#missing[@]}" -gt 0 ]; then
        echo "vm-deps: installing ${missing[*]}"
        $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
        echo "vm-deps: installed ${missing[*]}"
    fi
fi

# Fetch the kernel and build the initramfs now, while the network is reachable: the tests
# run inside a network namespace where apt-get download cannot work. Cached, so cheap later.
if [ "${EXO_VM_SKIP_PREPARE:-0}" != 1 ]; then
    echo "vm-deps: preparing the test VM image (cache: ${EXO_VM_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/exo_ros/vm})"
    python3 "$(dirname "$0")/../test/vm/exo_vm.py" prepare | sed 's/^/vm-deps: /'
fi
