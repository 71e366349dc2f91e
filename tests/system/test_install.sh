#!/bin/sh
# cmake --install: with --prefix DIR everything stays under DIR; with the
# prefix /usr (staged with DESTDIR) the units and udev rule land in /lib,
# the config in /etc, sysusers in /usr/lib/sysusers.d.
# usage: test_install.sh BUILD_DIR
set -u
B=$1
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fail=0
bad() { echo "FAIL $1"; fail=1; }
check() { for f in "$@"; do [ -e "$f" ] || bad "missing $f"; done; }

cmake --install "$B" --prefix "$tmp/p" >"$tmp/log1" 2>&1 || { cat "$tmp/log1"; exit 1; }
check "$tmp/p/sbin/retargetd" "$tmp/p/bin/retargetctl" "$tmp/p/lib/systemd/system/retargetd.service" \
      "$tmp/p/lib/systemd/system/retargetd.socket" "$tmp/p/lib/udev/rules.d/70-retargetd.rules" \
      "$tmp/p/lib/sysusers.d/retargetd.conf" "$tmp/p/etc/retargetd/retargetd.conf" \
      "$tmp/p/share/man/man8/retargetd.8.gz" "$tmp/p/include/retargetd/rtc.h"
[ $fail = 0 ] && echo "ok   --prefix DIR: everything under DIR"

DESTDIR="$tmp/d" cmake --install "$B" --prefix /usr >"$tmp/log2" 2>&1 || { cat "$tmp/log2"; exit 1; }
check "$tmp/d/usr/sbin/retargetd" "$tmp/d/lib/systemd/system/retargetd.service" \
      "$tmp/d/lib/udev/rules.d/70-retargetd.rules" "$tmp/d/usr/lib/sysusers.d/retargetd.conf" \
      "$tmp/d/etc/retargetd/retargetd.conf" "$tmp/d/usr/share/man/man5/retargetd.conf.5.gz"
[ $fail = 0 ] && echo "ok   --prefix /usr (DESTDIR): /lib, /etc, /usr/lib/sysusers.d"
exit $fail
