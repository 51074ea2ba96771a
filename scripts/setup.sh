#!/usr/bin/env bash
# Set up everything exo-daemon needs on a fresh Debian 12 machine: system packages (when root) and a
# virtual environment at .venv/ with the project installed editable. Idempotent; safe to re-run.
set -euo pipefail
cd "$(dirname "$0")/.."

# System packages: python3-venv (stock Debian's python3 has no venv without it), systemd-analyze (unit
# verification), what the vcan VM needs (docs/method.md §10), debootstrap for the systemd VM's root file
# system (docs/deployment.md), openssl (TLS test certificates), chromium (the dashboard's browser test).
APT_PACKAGES=(python3-venv systemd qemu-system-x86 busybox-static linux-image-amd64 iproute2 kmod openssl
  debootstrap chromium)
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  missing=()
  for p in "${APT_PACKAGES[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
  if [ ${#missing[@]} -gt 0 ]; then
    echo "setup: installing system packages: ${missing[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  fi
fi

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv"
  python3 -m venv .venv
fi
stamp=.venv/.installed-$(sha256sum pyproject.toml | cut -c1-16)
if [ ! -f "$stamp" ]; then
  echo "setup: installing the project into .venv (torch pinned to the CPU build 2.13.0)"
  .venv/bin/python -m pip install -q --upgrade pip
  # torch first and pinned, so nothing can pull a CUDA build.
  .venv/bin/python -m pip install -q torch==2.13.0
  .venv/bin/python -m pip install -q -e '.[dev]'
  rm -f .venv/.installed-*
  touch "$stamp"
fi

# Which torch build is installed: the CPU one, or fail (a CUDA build is several GB and not what runs).
read -r torch_version torch_cuda < <(.venv/bin/python -c \
  'import torch; print(torch.__version__, torch.version.cuda or "none")')
if [ "$torch_cuda" = none ]; then
  echo "setup: torch $torch_version, CPU build"
else
  echo "setup: torch $torch_version is a CUDA build (CUDA $torch_cuda), not the CPU build 2.13.0+cpu:" \
    "rm -rf .venv and re-run (pip must resolve torch==2.13.0 to the CPU wheel)" >&2
  exit 1
fi
