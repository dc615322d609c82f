#!/usr/bin/env bash
# Install what the HIL harness and the timing benchmark need on a CI machine.
#
#   bash hil/setup-ci.sh [VENV]          # VENV defaults to <repo>/.venv
#
# Idempotent: Debian packages already installed and a virtme-ng already importable in VENV are
# skipped (a second run takes about a second). Needs root and network access to the Debian
# archive and PyPI only. Set HIL_SETUP_SKIP_APT=1 or HIL_SETUP_SKIP_PIP=1 to skip a half.
#
# Debian packages:
#   qemu-system-x86    QEMU (TCG; KVM does not work on these machines)
#   linux-image-amd64  a stock kernel with CONFIG_CAN_VCAN=m, booted by virtme-ng
#   busybox-static     virtme-ng's fallback init and shell inside the guest
#   kmod               modprobe (vcan) inside the guest
#   iproute2           ip (netns, vcan0)
#   can-utils          candump / cansend
#   udev               virtme-ng starts udevd in the guest when present
#   rt-tests           cyclictest
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(cd "$here/.." && pwd)
venv=${1:-${VENV:-$repo/.venv}}

APT_PACKAGES=(qemu-system-x86 linux-image-amd64 busybox-static kmod iproute2 can-utils udev rt-tests)
VIRTME_NG_SPEC=${VIRTME_NG_SPEC:-virtme-ng}

log() { printf '[setup-ci %(%H:%M:%S)T] %s\n' -1 "$*"; }

if [[ $(id -u) -ne 0 ]]; then
    echo "setup-ci.sh: must run as root (apt-get install)" >&2
    exit 2
fi

t0=$SECONDS
if [[ ${HIL_SETUP_SKIP_APT:-0} != 1 ]]; then
    missing=()
    for p in "${APT_PACKAGES[@]}"; do
        if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q '^install ok installed$'; then
            missing+=("$p")
        fi
    done
    if ((${#missing[@]})); then
        log "apt-get update"
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -q
        log "apt-get install ${missing[*]}"
        apt-get install -y -q --no-install-recommends "${missing[@]}"
    else
        log "Debian packages already installed"
    fi
    if ! ls /boot/vmlinuz-* >/dev/null 2>&1; then
        echo "setup-ci.sh: linux-image-amd64 installed but no /boot/vmlinuz-* found" >&2
        exit 1
    fi
fi
t1=$SECONDS

if [[ ${HIL_SETUP_SKIP_PIP:-0} != 1 ]]; then
    py=$venv/bin/python
    if [[ ! -x $py ]]; then
        echo "setup-ci.sh: no python at $py (create the venv first, or pass its path)" >&2
        exit 2
    fi
    if [[ -x $venv/bin/vng ]] && "$py" -c 'import virtme_ng' 2>/dev/null; then
        log "virtme-ng already in $venv"
    else
        log "pip install $VIRTME_NG_SPEC into $venv"
        "$py" -m pip install -q --disable-pip-version-check "$VIRTME_NG_SPEC"
    fi
fi
t2=$SECONDS

kernel=$(ls /boot/vmlinuz-* 2>/dev/null | sort -V | tail -1 || true)
log "done: apt $((t1 - t0))s, pip $((t2 - t1))s; kernel ${kernel:-none}; vng $("$venv/bin/vng" --version 2>/dev/null || echo missing); cyclictest $(command -v cyclictest || echo missing)"
