#!/usr/bin/env bash
# Install exo-daemon as a systemd service on the exo's computer (Debian 12), or remove it. As root;
# idempotent: re-running it updates the venv and the units and keeps the config and the learned state.
#
#   bash scripts/install-service.sh [--prefix /opt/exo-daemon] [--config FILE] [--uninstall [--purge]]
#                                   [--wheelhouse DIR] [--source DIR|WHEEL] [--no-realtime] [--no-can-unit]
#
#   --prefix DIR      where the venv goes (DIR/venv); the units' ExecStart points there
#   --config FILE     install FILE as /etc/exo-daemon/config.yaml (else a default is written, once)
#   --wheelhouse DIR  install offline from the wheels in DIR (pip --no-index --find-links DIR)
#   --source X        the project to install: a source tree or a built wheel (default: this checkout)
#   --no-realtime     leave out the realtime.conf drop-in (SCHED_FIFO, CPUAffinity=1; docs/deployment.md)
#   --no-can-unit     leave out exo-can0.service (something else brings the CAN link up, e.g. a vcan)
#   --uninstall       stop and disable the units, remove them and the venv; --purge also removes
#                     /etc/exo-daemon and the learned state in /var/lib/exo-daemon
#
# Then: systemctl start exo-daemon (docs/deployment.md, "The commands").
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"

prefix=/opt/exo-daemon
config=""
wheelhouse=""
source="$repo"
realtime=1
can_unit=1
uninstall=0
purge=0
usage() { sed -n '2,18p' "$0" | sed 's/^# \{0,1\}//'; }
while [ $# -gt 0 ]; do
  case "$1" in
    --prefix) prefix="${2:?--prefix needs a directory}"; shift 2 ;;
    --config) config="${2:?--config needs a file}"; shift 2 ;;
    --wheelhouse) wheelhouse="${2:?--wheelhouse needs a directory}"; shift 2 ;;
    --source) source="${2:?--source needs a directory or wheel}"; shift 2 ;;
    --no-realtime) realtime=0; shift ;;
    --no-can-unit) can_unit=0; shift ;;
    --uninstall) uninstall=1; shift ;;
    --purge) purge=1; shift ;;
    -h | --help) usage; exit 0 ;;
    *) echo "install-service: unknown option $1" >&2; usage >&2; exit 2 ;;
  esac
done

say() { echo "install-service: $*"; }
die() { echo "install-service: $*" >&2; exit 1; }
[ "$(id -u)" = 0 ] || die "run as root (it writes /etc/systemd/system, /etc/exo-daemon and $prefix)"
case "$prefix" in /*) ;; *) die "--prefix must be an absolute path, got $prefix" ;; esac
prefix="${prefix%/}"

unit_dir=/etc/systemd/system
etc_dir=/etc/exo-daemon
venv="$prefix/venv"
units=(exo-can0.service exo-daemon.service)
# systemctl talks to a running systemd; in a chroot (building an image) only enable/disable work.
booted=0
[ -d /run/systemd/system ] && booted=1

if [ "$uninstall" = 1 ]; then
  if [ "$booted" = 1 ]; then
    systemctl disable --now "${units[@]}" 2>/dev/null || true
  else
    systemctl disable "${units[@]}" 2>/dev/null || true
  fi
  rm -f "$unit_dir/exo-daemon.service" "$unit_dir/exo-can0.service"
  rm -rf "$unit_dir/exo-daemon.service.d"
  [ "$booted" = 1 ] && systemctl daemon-reload
  rm -rf "$venv"
  rmdir "$prefix" 2>/dev/null || true
  if [ "$purge" = 1 ]; then
    rm -rf "$etc_dir" /var/lib/exo-daemon /var/lib/private/exo-daemon
    say "removed the units, $venv, $etc_dir and the learned state"
  else
    say "removed the units and $venv; kept $etc_dir and the learned state (--purge removes them)"
  fi
  exit 0
fi

[ -z "$config" ] || [ -f "$config" ] || die "--config $config: no such file"
[ -z "$wheelhouse" ] || [ -d "$wheelhouse" ] || die "--wheelhouse $wheelhouse: no such directory"
[ -e "$source" ] || die "--source $source: no such file or directory"

# 1. The venv, with the same torch pin as scripts/setup.sh (the CPU build; an open range pulls CUDA).
if ! python3 -c 'import ensurepip, venv' 2>/dev/null; then
  command -v apt-get >/dev/null || die "python3 has no venv module: install python3-venv"
  say "installing python3-venv"
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends python3-venv >/dev/null
fi
if [ ! -x "$venv/bin/python" ]; then
  say "creating $venv"
  mkdir -p "$prefix"
  python3 -m venv "$venv"
fi
pip=("$venv/bin/python" -m pip install -q --disable-pip-version-check)
[ -n "$wheelhouse" ] && pip+=(--no-index --find-links "$wheelhouse")
# A wheel already installed by an earlier run (same sha256) is not installed again: an update with the
# same build only refreshes the units. A source tree is always (re)built.
installed_stamp="$venv/.exo-installed-source"
source_id=""
[ -f "$source" ] && source_id="$(sha256sum "$source" | cut -d' ' -f1)"
if [ -n "$source_id" ] && [ "$(cat "$installed_stamp" 2>/dev/null)" = "$source_id" ]; then
  say "$source is installed already (same sha256): venv unchanged"
else
  say "installing torch==2.13.0 (CPU) and the project from $source into $venv"
  # One resolve for the pin and the project's dependencies, then the project itself replaced: an
  # update keeps its version number, which pip alone would take as "already installed".
  "${pip[@]}" torch==2.13.0 "$source"
  "${pip[@]}" --force-reinstall --no-deps "$source"
  if [ -n "$source_id" ]; then echo "$source_id" >"$installed_stamp"; else rm -f "$installed_stamp"; fi
fi
torch_version="$("$venv/bin/python" -c 'from importlib.metadata import version; print(version("torch"))')"
case "$torch_version" in
  *+cpu) say "torch $torch_version (CPU build)" ;;
  *) die "torch $torch_version is not the CPU build (expected 2.13.0+cpu)" ;;
esac

# 2. The config: the one given, else a default written once (an edited config survives an update).
install -d -m 0755 -o root -g root "$etc_dir"
if [ -n "$config" ]; then
  install -m 0644 -o root -g root "$config" "$etc_dir/config.yaml"
  say "installed $config as $etc_dir/config.yaml"
elif [ ! -f "$etc_dir/config.yaml" ]; then
  umask 022
  cat >"$etc_dir/config.yaml" <<'YAML'
# exo-daemon on the exo computer (written by scripts/install-service.sh; edit freely, it is kept on
# update). Everything not set here is the default: the paper's 30-signal montage and parameters
# (exo-daemon check-config prints them). Config files that others can write are refused.
can:
  interface: socketcan
  channel: can0           # brought up at 1 Mbit/s by exo-can0.service
  bitrate: 1000000
zenoh:
  mode: peer
  listen: [tcp/127.0.0.1:7447]  # loopback only; a motor controller elsewhere needs TLS (docs/security.md)
  connect: []
  multicast_scouting: false
YAML
  chown root:root "$etc_dir/config.yaml"
  chmod 0644 "$etc_dir/config.yaml"
  say "wrote the default $etc_dir/config.yaml (socketcan on can0, Zenoh on tcp/127.0.0.1:7447)"
else
  say "keeping the existing $etc_dir/config.yaml"
fi
# Checked with the installed code; a config and build checked before (same sha256s) is not re-checked.
checked_stamp="$venv/.exo-config-checked"
check_id="$(sha256sum "$etc_dir/config.yaml" | cut -d' ' -f1):$(cat "$installed_stamp" 2>/dev/null || echo tree)"
if [ "$(cat "$checked_stamp" 2>/dev/null)" = "$check_id" ] && [ "${check_id#*:}" != tree ]; then
  say "$etc_dir/config.yaml: valid (checked before, unchanged)"
else
  "$venv/bin/exo-daemon" check-config "$etc_dir/config.yaml" >/dev/null \
    || die "$etc_dir/config.yaml is not a valid config (see the error above)"
  echo "$check_id" >"$checked_stamp"
  say "$etc_dir/config.yaml: valid"
fi

# 3. The units (ExecStart into this venv), the drop-in, then enable.
sed "s#/opt/exo-daemon/venv/#$venv/#g" "$repo/systemd/exo-daemon.service" >"$unit_dir/exo-daemon.service.new"
mv "$unit_dir/exo-daemon.service.new" "$unit_dir/exo-daemon.service"
if [ "$can_unit" = 1 ]; then
  install -m 0644 "$repo/systemd/exo-can0.service" "$unit_dir/exo-can0.service"
else
  units=(exo-daemon.service)
  systemctl disable exo-can0.service >/dev/null 2>&1 || true
  rm -f "$unit_dir/exo-can0.service"
fi
chmod 0644 "$unit_dir/exo-daemon.service"
install -d -m 0755 "$unit_dir/exo-daemon.service.d"
if [ "$realtime" = 1 ]; then
  install -m 0644 "$repo/systemd/exo-daemon.service.d/realtime.conf" "$unit_dir/exo-daemon.service.d/realtime.conf"
else
  rm -f "$unit_dir/exo-daemon.service.d/realtime.conf"
fi
if [ "$booted" = 1 ]; then
  systemctl daemon-reload
  command -v systemd-analyze >/dev/null && systemd-analyze verify "$unit_dir/exo-daemon.service" >/dev/null
fi
systemctl enable "${units[@]}" >/dev/null 2>&1 || die "systemctl enable ${units[*]} failed"
say "installed and enabled ${units[*]}"
if [ "$booted" = 1 ] && systemctl is-active --quiet exo-daemon.service; then
  say "restarting the running exo-daemon.service (the update takes effect)"
  systemctl restart exo-daemon.service
else
  say "start it with: systemctl start exo-daemon"
fi
