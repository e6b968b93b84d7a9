#!/usr/bin/env bash
# The package as the mini-PC gets it (README, "Package"): made by cpack from
# the build in $1, installed with `apt install ./vodom_*.deb`, vodomd started
# from the installed config as the service user, a snapshot taken; then an
# upgrade to a newer version over the edited config and the journal, which
# must both be there afterwards, the snapshot with them. Everything installed
# is purged again at the end. Needs root and apt; skips (77) without them, or
# where vodom is installed already (the test would replace it).
set -euo pipefail
build="$(cd "$1" && pwd)"
skip() { echo "SKIP: $*"; exit 77; }
fail() { echo "FAIL: $*" >&2; exit 1; }
[ "$(id -u)" -eq 0 ] || skip "installing a package needs root"
command -v apt-get >/dev/null && command -v dpkg-deb >/dev/null || skip "no apt/dpkg on this machine"
if dpkg-query -W -f='${Status}' vodom 2>/dev/null | grep -q "ok installed"; then
  skip "vodom is installed on this machine; the test would replace it"
fi
state=/var/lib/vodomd
[ -e "$state" ] && skip "$state exists (an installed vodom's journal?); the test would use it"

getent passwd vodom >/dev/null && had_user=1 || had_user=0
work="$(mktemp -d)"
port=$((41000 + $$ % 20000))
daemon_pid=""
stop_daemon() {
  [ -n "$daemon_pid" ] || return 0
  kill -TERM "$daemon_pid" 2>/dev/null || true
  for _ in $(seq 100); do kill -0 "$daemon_pid" 2>/dev/null || break; sleep 0.1; done
  kill -0 "$daemon_pid" 2>/dev/null && fail "vodomd did not stop within 10 s of SIGTERM"
  wait "$daemon_pid" 2>/dev/null || true
  daemon_pid=""
}
cleanup() {
  local rc=$?
  stop_daemon || true
  dpkg --purge vodom-dbgsym vodom >/dev/null 2>&1 || echo "warning: could not purge vodom" >&2
  rm -rf "$state" /etc/vodom "$work"
  # The service user stays on a purge (Debian's way); one the test made goes.
  [ "$had_user" = 1 ] || userdel vodom 2>/dev/null || true
  exit $rc
}
trap cleanup EXIT
apt_install() {
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$@" >"$work/apt.log" 2>&1 ||
    { cat "$work/apt.log"; fail "apt-get install $*"; }
}
client() { /usr/bin/vodom "$@" --host 127.0.0.1 --port "$port"; }
start_daemon() {
  # What systemd's StateDirectory= would make, then vodomd as the unit starts it.
  install -d -o vodom -g vodom -m 0750 "$state"
  runuser -u vodom -- /usr/sbin/vodomd --config /etc/vodom/vodomd.conf >>"$work/vodomd.log" 2>&1 &
  daemon_pid=$!
  for _ in $(seq 300); do
    client health --json >/dev/null 2>&1 && return 0
    kill -0 "$daemon_pid" 2>/dev/null || { cat "$work/vodomd.log"; fail "vodomd exited at start"; }
    sleep 0.1
  done
  cat "$work/vodomd.log"
  fail "vodomd did not answer on port $port within 30 s"
}

echo "==> cpack -G DEB in $build"
(cd "$build" && cpack -G DEB -B "$work/pkg") >"$work/cpack.log" 2>&1 || { cat "$work/cpack.log"; fail "cpack"; }
deb="$(ls "$work"/pkg/vodom_*.deb)"
ddeb="$(ls "$work"/pkg/vodom-dbgsym_*.ddeb)"
version="$(dpkg-deb -f "$deb" Version)"
installed_kib="$(dpkg-deb -f "$deb" Installed-Size)"
echo "package $(basename "$deb"): $(($(stat -c %s "$deb") / 1024)) KiB, installs ${installed_kib} KiB;" \
  "debug symbols $(basename "$ddeb"): $(($(stat -c %s "$ddeb") / 1024)) KiB, installs $(dpkg-deb -f "$ddeb" Installed-Size) KiB"
# Unstripped, the two programs alone installed 168 MB; stripped they are a few.
[ "$installed_kib" -lt 20000 ] || fail "the package installs ${installed_kib} KiB: its binaries are not stripped"

echo "==> apt install ./$(basename "$deb")"
apt_install "$deb"
for program in /usr/sbin/vodomd /usr/bin/vodom; do
  readelf -S "$program" | grep -q '\.debug_info' && fail "$program carries its debug information"
  readelf -p .gnu_debuglink "$program" >/dev/null 2>&1 || fail "$program has no link to its debug symbols"
done
getent passwd vodom >/dev/null || fail "the package did not create the service user vodom"
[ -f /etc/vodom/vodomd.conf ] || fail "no /etc/vodom/vodomd.conf"
[ -f /lib/systemd/system/vodomd.service ] || fail "no systemd unit"

echo "==> the debug symbols, by build id"
apt_install "$ddeb"
build_id="$(readelf -n /usr/sbin/vodomd | sed -n 's/.*Build ID: \([0-9a-f]*\).*/\1/p')"
debug="/usr/lib/debug/.build-id/${build_id:0:2}/${build_id:2}.debug"
[ -f "$debug" ] || fail "no $debug for /usr/sbin/vodomd"
readelf -S "$debug" 2>/dev/null | grep -q '\.debug_info' || echo "note: $debug holds symbols only (a build without -g)"

echo "==> vodomd from the installed config (edited: a rendered scene, a test port)"
cat >>/etc/vodom/vodomd.conf <<EOF
# edited on this box
source = synthetic:static
loop = true
listen = 127.0.0.1:$port
http =
unix_socket =
EOF
cp /etc/vodom/vodomd.conf "$work/edited.conf"
start_daemon
# The first frames of the rendered scene take a moment on a busy machine.
for _ in $(seq 600); do
  client pose --json 2>/dev/null | grep -q '"state":"tracking"' && break
  sleep 0.1
done
client snapshot "before the upgrade" --now --json >"$work/snapshot.json" || fail "snapshot: $(cat "$work/snapshot.json")"
client snapshots --json >"$work/before.json"
grep -q '"before the upgrade"' "$work/before.json" || fail "the snapshot is not listed: $(cat "$work/before.json")"
stop_daemon

echo "==> upgrade to a newer version"
mkdir "$work/next"
dpkg-deb -R "$deb" "$work/next/root"
sed -i "s/^Version: .*/Version: ${version}+1/" "$work/next/root/DEBIAN/control"
dpkg-deb -b "$work/next/root" "$work/next/vodom_${version}+1_amd64.deb" >/dev/null
apt_install "$work/next/vodom_${version}+1_amd64.deb" vodom-dbgsym-
[ "$(dpkg-query -W -f='${Version}' vodom)" = "${version}+1" ] || fail "the upgrade did not install ${version}+1"
cmp -s /etc/vodom/vodomd.conf "$work/edited.conf" || fail "the upgrade changed the edited /etc/vodom/vodomd.conf"
start_daemon
client snapshots --json >"$work/after.json"
stop_daemon
cmp -s "$work/before.json" "$work/after.json" ||
  fail "the snapshots differ after the upgrade: before $(cat "$work/before.json"), after $(cat "$work/after.json")"
echo "the edited config and the journal's snapshot are kept across the upgrade to ${version}+1"
