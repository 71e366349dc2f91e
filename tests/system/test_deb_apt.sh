#!/usr/bin/env bash
# The Debian package on a fresh Debian 12: a minbase bookworm root (plain
# debootstrap --variant=minbase, nothing added; cached by debian_root.sh,
# shared with system_boot, and used through an overlay, so every run starts
# from the same fresh root), `apt-get install ./retargetd_*.deb` in it
# (pulling the runtime dependencies from Debian's archive), check the
# group, the binaries and the config, then purge it and check nothing is
# left. Making the root took 4-5 min beside other tests; a cached run skips
# that.
# usage: test_deb_apt.sh BUILD_DIR INSTALL_PREFIX
# Skips (77) without root, debootstrap, or a reachable Debian archive.
set -u
B=$1 PREFIX=$2
skip() { echo "skip: $*"; exit 77; }
[ "$(id -u)" -eq 0 ] || skip "needs root (chroot)"
for t in cpack debootstrap chroot flock timeout mount; do
  command -v $t >/dev/null 2>&1 || skip "no $t"
done
[ "$PREFIX" = /usr ] || skip "configured with CMAKE_INSTALL_PREFIX=$PREFIX"
tmp=$(mktemp -d "${TMPDIR:-/var/tmp}/rd-debapt.XXXXXX")
mounts=()
# debian_root, overlay, unmount_all
. "$(dirname "$0")/debian_root.sh"
cleanup() { # never rm -rf into a mount that is still there
  if unmount_all; then rm -rf "$tmp"; else echo "warning: left $tmp: still mounted"; fi
}
trap cleanup EXIT
fail=0
ok() { echo "ok   $1"; }
bad() { echo "FAIL $1"; fail=1; }

cpack -G DEB --config "$B/CPackConfig.cmake" -B "$tmp/out" >"$tmp/cpack.log" 2>&1 ||
  { cat "$tmp/cpack.log"; echo "FAIL cpack"; exit 1; }
deb=$(ls "$tmp"/out/retargetd_*.deb | head -1)

debian_root ""
overlay fresh
R=$tmp/fresh/root
cp "$deb" "$R/tmp/"
mount -t proc proc "$R/proc" && mounts+=("$R/proc")
in_root() { chroot "$R" env DEBIAN_FRONTEND=noninteractive PATH=/usr/sbin:/usr/bin:/sbin:/bin "$@"; }
if in_root sh -c "apt-get update -qq && apt-get install -y -qq /tmp/$(basename "$deb")" >"$tmp/apt.log" 2>&1; then
  ok "apt-get install ./$(basename "$deb")"
else
  tail -20 "$tmp/apt.log"; bad "apt-get install"
fi
in_root getent group retargetd >/dev/null && ok "group retargetd created" || bad "no group retargetd"
in_root /usr/sbin/retargetd --version | grep -q '^retargetd ' && ok "retargetd runs" || bad "retargetd --version"
in_root retarget --version >/dev/null && ok "retarget runs" || bad "retarget --version"
[ -f "$R/etc/retargetd/retargetd.conf" ] && ok "/etc/retargetd/retargetd.conf" || bad "config missing"
[ -f "$R/lib/systemd/system/retargetd.service" ] && ok "unit installed" || bad "unit missing"
if in_root apt-get purge -y -qq retargetd >"$tmp/purge.log" 2>&1; then ok "apt-get purge"; else tail -5 "$tmp/purge.log"; bad "purge"; fi
left=""
for f in /usr/sbin/retargetd /usr/bin/retarget /etc/retargetd /lib/systemd/system/retargetd.service \
  /lib/udev/rules.d/70-retargetd.rules /usr/lib/sysusers.d/retargetd.conf; do
  [ -e "$R$f" ] && left="$left $f"
done
[ -z "$left" ] && ok "nothing left after purge" || bad "left after purge:$left"
[ "$fail" -eq 0 ] && echo "test_deb_apt: ok"
exit "$fail"
