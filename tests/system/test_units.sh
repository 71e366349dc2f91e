#!/bin/sh
# The systemd files: systemd-analyze verify on retargetd.service and
# retargetd.socket, the exposure score of `systemd-analyze security
# --offline=true` (must be <= 2.0), the settings issue 6 asks for, the
# sysusers.d file through systemd-sysusers --root, and the udev rule.
# usage: test_units.sh SYSTEMD_DIR RETARGETD RETARGETCTL
set -u
SD=$(readlink -f "$1") RD=$(readlink -f "$2") CTL=$(readlink -f "$3")
command -v systemd-analyze >/dev/null 2>&1 || { echo "skip: no systemd-analyze"; exit 77; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fail=0
ok() { echo "ok   $1"; }
bad() { echo "FAIL $1"; fail=1; }

# verify: ExecStart and ExecReload must exist, so point them at the build
sed "s|/usr/sbin/retargetd|$RD|; s|/usr/bin/retargetctl|$CTL|" "$SD/retargetd.service" >"$tmp/retargetd.service"
cp "$SD/retargetd.socket" "$tmp/"
if systemd-analyze verify --man=no "$tmp/retargetd.service" "$tmp/retargetd.socket" >"$tmp/verify" 2>&1 &&
   ! [ -s "$tmp/verify" ]; then
  ok "systemd-analyze verify: no complaints"
else
  bad "systemd-analyze verify:"; cat "$tmp/verify"
fi

systemd-analyze security --offline=true "$SD/retargetd.service" >"$tmp/sec" 2>&1
score=$(sed -n 's/.*Overall exposure level for retargetd.service: \([0-9.]*\).*/\1/p' "$tmp/sec")
if [ -n "$score" ] && awk -v s="$score" 'BEGIN { exit !(s <= 2.0) }'; then
  ok "exposure $score <= 2.0"
else
  bad "exposure '$score' (want <= 2.0)"; cat "$tmp/sec"
fi

# the user is not named after the group (issue 11: 217/USER), the group is
# the one of sysusers.d and the udev rule; exit 2 (bad configuration) is
# not retried; systemctl reload waits for the daemon's verdict
for kv in Type=notify WatchdogSec= DynamicUser=yes User=_retargetd Group=retargetd \
          RestartPreventExitStatus=2 'ExecReload=/usr/bin/retargetctl reload' \
          ConfigurationDirectory=retargetd RuntimeDirectory=retargetd StateDirectory=retargetd \
          ProtectSystem=strict ProtectHome=yes PrivateTmp=yes NoNewPrivileges=yes \
          'RestrictAddressFamilies=AF_UNIX AF_INET AF_INET6 AF_NETLINK' DevicePolicy=closed \
          'DeviceAllow=char-hidraw rw' 'DeviceAllow=char-usb_device rw' CapabilityBoundingSet= \
          MemoryDenyWriteExecute=yes; do
  grep -qx "$kv.*" "$SD/retargetd.service" || bad "retargetd.service lacks $kv"
done
grep -qx 'ListenDatagram=127.0.0.1:7650' "$SD/retargetd.socket" && ok "socket: ListenDatagram=127.0.0.1:7650" || bad "socket: no ListenDatagram=127.0.0.1:7650"
grep -qx 'FlushPending=yes' "$SD/retargetd.socket" && ok "socket: FlushPending=yes" || bad "socket: no FlushPending=yes"
grep -q '^SupplementaryGroups=' "$SD/retargetd.service" && bad "SupplementaryGroups= is back (Group=retargetd is the group)"

# sysusers: the group is created in a scratch root
if command -v systemd-sysusers >/dev/null 2>&1; then
  mkdir -p "$tmp/root/etc"
  if systemd-sysusers --root="$tmp/root" "$SD/sysusers.d/retargetd.conf" >"$tmp/sysusers" 2>&1 &&
     grep -q '^retargetd:' "$tmp/root/etc/group"; then
    ok "systemd-sysusers creates group retargetd"
  else
    bad "systemd-sysusers:"; cat "$tmp/sysusers"
  fi
fi

# udev: group retargetd, mode 0660, never 0666
R="$SD/udev/70-retargetd.rules"
grep -v '^#' "$R" | grep -q 'MODE="0666"' && bad "udev rule grants 0666"
n=$(grep -v '^#' "$R" | grep -c 'GROUP="retargetd", MODE="0660"')
[ "$n" -ge 1 ] && ok "udev: $n rule(s) with GROUP=retargetd MODE=0660" || bad "udev: no GROUP=retargetd MODE=0660 rule"
if command -v udevadm >/dev/null 2>&1 && udevadm verify --help >/dev/null 2>&1; then
  udevadm verify "$R" && ok "udevadm verify" || bad "udevadm verify"
fi
exit $fail
