#!/bin/sh
# The Debian package: cpack -G DEB from the build tree into a scratch
# directory, then dpkg-deb -I (Package, Depends, maintainer scripts) and
# dpkg -x into a scratch root, checking every file is where Debian 12
# expects it and the extracted binaries run.
# usage: test_deb.sh BUILD_DIR INSTALL_PREFIX
set -u
B=$1 PREFIX=$2
for t in cpack dpkg-deb dpkg; do
  command -v $t >/dev/null 2>&1 || { echo "skip: no $t"; exit 77; }
done
[ "$PREFIX" = /usr ] || { echo "skip: configured with CMAKE_INSTALL_PREFIX=$PREFIX; the package needs /usr"; exit 77; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fail=0
ok() { echo "ok   $1"; }
bad() { echo "FAIL $1"; fail=1; }

if ! cpack -G DEB --config "$B/CPackConfig.cmake" -B "$tmp/out" >"$tmp/cpack.log" 2>&1; then
  cat "$tmp/cpack.log"; echo "FAIL cpack -G DEB"; exit 1
fi
deb=$(ls "$tmp"/out/retargetd_*.deb 2>/dev/null | head -1)
[ -n "$deb" ] && ok "cpack built $(basename "$deb")" || { bad "no retargetd_*.deb"; ls -R "$tmp/out"; exit 1; }

dpkg-deb -I "$deb" >"$tmp/info"
grep -q '^ Package: retargetd$' "$tmp/info" && ok "Package: retargetd" || bad "Package field"
dep=$(sed -n 's/^ Depends: //p' "$tmp/info")
for p in libc6 libprotobuf-c1 libjansson4 libsystemd0 libhidapi-hidraw0 libusb-1.0-0 libudev1 liblo7; do
  echo "$dep" | grep -q "$p" || bad "Depends lacks $p ($dep)"
done
echo "$dep" | grep -q libsystemd0 && ok "Depends: $dep"

dpkg-deb -e "$deb" "$tmp/ctl"
grep -q systemd-sysusers "$tmp/ctl/postinst" && grep -q 'udevadm control --reload' "$tmp/ctl/postinst" &&
  ok "postinst: systemd-sysusers, udevadm control --reload" || bad "postinst"
# units enabled the Debian way (also in a chroot), started with policy-rc.d honoured
grep -q 'deb-systemd-helper enable' "$tmp/ctl/postinst" && grep -q 'deb-systemd-invoke' "$tmp/ctl/postinst" &&
  grep -q 'deb-systemd-helper purge' "$tmp/ctl/postrm" &&
  ok "postinst/postrm: deb-systemd-helper enable/purge, deb-systemd-invoke" || bad "postinst: no deb-systemd-helper"
[ -x "$tmp/ctl/postrm" ] && [ -x "$tmp/ctl/prerm" ] && ok "prerm, postrm" || bad "prerm/postrm missing"
grep -qx /etc/retargetd/retargetd.conf "$tmp/ctl/conffiles" && ok "conffile /etc/retargetd/retargetd.conf" || bad "conffiles"
for s in postinst prerm postrm; do sh -n "$tmp/ctl/$s" || bad "$s: syntax"; done

R="$tmp/root"
dpkg -x "$deb" "$R"
ma=$(dpkg-architecture -qDEB_HOST_MULTIARCH 2>/dev/null || gcc -print-multiarch)
for f in usr/sbin/retargetd usr/bin/retargetctl usr/bin/retarget usr/bin/retarget-send usr/bin/retarget-sub \
         lib/systemd/system/retargetd.service lib/systemd/system/retargetd.socket \
         usr/lib/sysusers.d/retargetd.conf lib/udev/rules.d/70-retargetd.rules \
         etc/retargetd/retargetd.conf \
         usr/include/retargetd/rtc.h usr/lib/$ma/pkgconfig/libretarget-client.pc \
         usr/share/man/man8/retargetd.8.gz usr/share/man/man5/retargetd.conf.5.gz \
         usr/share/man/man1/retarget.1.gz usr/share/man/man1/retarget-send.1.gz \
         usr/share/man/man1/retarget-sub.1.gz usr/share/man/man1/retargetctl.1.gz \
         usr/share/doc/retargetd/PROTOCOL.md usr/share/doc/retargetd/HID.md; do
  [ -e "$R/$f" ] || bad "missing /$f"
done
ls "$R/usr/lib/$ma"/libretarget-client.so.* >/dev/null 2>&1 || bad "missing libretarget-client.so.*"
[ $fail = 0 ] && ok "every file in place (binaries, units, sysusers, udev, conf, man, header, .pc)"
find "$R" -path "$R/usr/local*" | grep -q . && bad "files under /usr/local"
grep -q '^ExecStart=/usr/sbin/retargetd' "$R/lib/systemd/system/retargetd.service" || bad "ExecStart is not /usr/sbin/retargetd"
"$R/usr/sbin/retargetd" --version >/dev/null && ok "extracted retargetd runs" || bad "extracted retargetd --version"
# the installed default configuration is accepted (a bad one is exit 2)
port=$(python3 -c 'import socket; s=socket.socket(socket.AF_INET,socket.SOCK_DGRAM); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
"$R/usr/sbin/retargetd" --config "$R/etc/retargetd/retargetd.conf" --listen "127.0.0.1:$port" \
  --control "$tmp/control" >"$tmp/d.log" 2>&1 &
dp=$!
i=0; while [ $i -lt 30 ] && ! grep -q listening "$tmp/d.log"; do sleep 0.1; i=$((i + 1)); done
if kill -0 $dp 2>/dev/null && grep -q listening "$tmp/d.log"; then
  kill -TERM $dp; wait $dp && ok "the installed retargetd.conf is accepted" || bad "daemon exit after SIGTERM"
else
  wait $dp; bad "the installed retargetd.conf: exit $?"; cat "$tmp/d.log"
fi
if command -v man >/dev/null 2>&1; then
  for m in "$R"/usr/share/man/man*/*.gz; do
    MANWIDTH=80 man -l "$m" >/dev/null 2>"$tmp/manerr" && ! [ -s "$tmp/manerr" ] || { bad "man $m"; cat "$tmp/manerr"; }
  done
  ok "man pages render"
fi
exit $fail
