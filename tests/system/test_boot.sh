#!/usr/bin/env bash
# system_boot: the Debian package under a real systemd. A Debian 12 root
# (debootstrap, cached between runs) is booted with
# `systemd-nspawn --register=no --keep-unit -b` in a private network
# namespace (its own loopback: no clash with anything on this host's port
# 7650) and driven with nsenter into its PID 1. The .deb the tree's CPack
# rule builds is installed with apt, then: the service runs with its
# STATUS= line, a take sent with retarget-send comes back to retarget-sub,
# retargetctl status works for root and for a member of group retargetd
# and refuses anyone else clearly, SIGSTOP gets it restarted by the
# watchdog, a datagram starts it from its socket, a reload with a good and
# with a bad configuration (systemctl reload fails on the bad one, the old
# configuration stays, STATUS= says so), a configuration error at start is
# not retried and leaves the socket listening, stop, a reboot of the
# container (the units are enabled and come up), and purge leaves nothing.
# Before the boot, the package is also installed into a root with no
# systemd running (as an image is built): the units must end up enabled.
#
# usage: test_boot.sh BUILD_DIR INSTALL_PREFIX SOURCE_DIR
#
# The root: minbase bookworm with systemd, udev and the package's
# dependencies (read from the .deb), cached by debian_root.sh (shared with
# system_deb_apt) in $RD_TEST_CACHE (default
# ${XDG_CACHE_HOME:-/var/cache}/retargetd-tests), one directory per package
# list. Each run boots an overlay of it, so the cache is never changed. Building it fetches ~100 MB of Debian packages (133 s
# here); a warm run took 102 s alone on 2 loaded cores, 150-210 s beside
# other tests and builds.
#
# Exit status: 0 all checks passed, 1 a check failed, 77 skipped: not root,
# a tool missing (scripts/install-deps --tests installs systemd-container
# and debootstrap), no Debian mirror reachable to build the cache, or
# systemd-nspawn cannot boot a container on this host (the reason is
# printed). RD_BOOT_TIMEOUT (seconds, default 900) is the hard limit on the
# whole run.
set -u
B=$1 PREFIX=$2 SRC=$3
LIMIT=${RD_BOOT_TIMEOUT:-900}
t0=$SECONDS

skip() { echo "skip: $*"; exit 77; }
[ "$(id -u)" -eq 0 ] || skip "needs root (debootstrap, overlay mounts, systemd-nspawn)"
for t in cpack dpkg-deb debootstrap systemd-nspawn nsenter flock timeout chroot mount; do
	command -v $t >/dev/null 2>&1 || skip "no $t (scripts/install-deps --tests)"
done
[ "$PREFIX" = /usr ] || skip "configured with CMAKE_INSTALL_PREFIX=$PREFIX (the package needs /usr)"
[ -d /sys/fs/cgroup ] || skip "no /sys/fs/cgroup: systemd-nspawn cannot boot a container here"

pass=0 nfail=0
ok() { pass=$((pass + 1)); echo "ok   $*"; }
bad() { nfail=$((nfail + 1)); echo "FAIL $*"; }
# check DESC CMD...: one line, ok or FAIL
check() { local d=$1; shift; if "$@"; then ok "$d"; else bad "$d"; fi; }

tmp=$(mktemp -d "${TMPDIR:-/var/tmp}/rd-boot.XXXXXX")
name=rdboot-$$
ns="" pid1="" R="" R2=""
mounts=()
# debian_root, overlay, unmount_all
. "$SRC/tests/system/debian_root.sh"

cleanup() {
	trap - EXIT TERM INT
	[ -n "${watchdog:-}" ] && kill "$watchdog" 2>/dev/null
	if [ -n "$ns" ] && kill -0 "$ns" 2>/dev/null; then
		kill -TERM "$ns" 2>/dev/null # nspawn powers the container off
		for _ in $(seq 60); do kill -0 "$ns" 2>/dev/null || break; sleep 0.5; done
		if kill -0 "$ns" 2>/dev/null; then
			[ -n "$pid1" ] && kill -KILL "$pid1" 2>/dev/null
			kill -KILL "$ns" 2>/dev/null
		fi
		wait "$ns" 2>/dev/null
	fi
	rmdir "/run/systemd/nspawn/propagate/$name" 2>/dev/null
	# never rm -rf into a mount that is still there
	if ! unmount_all; then
		echo "warning: left $tmp: still mounted" >&3
	else
		rm -rf "$tmp"
	fi
}
# the traps write to fd 3, this script's stdout: a trap may run inside a
# function whose output is redirected to a log
exec 3>&1
trap cleanup EXIT
trap 'echo "FAIL interrupted" >&3; exit 1' INT
trap 'echo "FAIL hard timeout: the whole test took more than ${LIMIT} s" >&3; echo "$pass passed, $((nfail + 1)) failed" >&3; exit 1' TERM
# the hard limit: a sleeper that sends this script SIGTERM, and the command
# it waits for too (this script's children: timeout, nspawn), so that the
# trap runs now and not when that command ends
(
	trap 'kill "$s" 2>/dev/null; exit 0' TERM
	sleep "$LIMIT" &
	s=$!
	wait "$s" || exit 0
	kill -TERM $$
	for p in /proc/[0-9]*; do
		[ "${p#/proc/}" != "$BASHPID" ] && [ "$(awk '/^PPid:/ { print $2 }' "$p/status" 2>/dev/null)" = $$ ] &&
			kill -TERM "${p#/proc/}"
	done
) 2>/dev/null &
watchdog=$!

# wait_for SECONDS CMD...: poll CMD until it succeeds (0) or time is up (1)
wait_for() {
	local end=$((SECONDS + $1)); shift
	until "$@"; do
		[ $SECONDS -ge $end ] && return 1
		sleep 0.5
	done
}

# ------------------------------------------------------------- the .deb
cpack -G DEB --config "$B/CPackConfig.cmake" -B "$tmp/out" >"$tmp/cpack.log" 2>&1 ||
	{ tail -20 "$tmp/cpack.log"; echo "FAIL cpack"; exit 1; }
deb=$(ls "$tmp"/out/retargetd_*.deb 2>/dev/null | head -1)
[ -n "$deb" ] || { echo "FAIL cpack made no retargetd_*.deb"; exit 1; }
# the root needs what apt would pull: Depends and Recommends, unversioned
deps=$(dpkg-deb -f "$deb" Depends Recommends | sed 's/^[A-Za-z]*: //; s/([^)]*)//g; s/[|,]/\n/g' |
	awk '{ $1 = $1 } NF' | sort -u | tr '\n' ',')
include="systemd,systemd-sysv,udev,procps,${deps%,}"

# ---------------------------------------------------------- the cache
# (debian_root.sh: one cached root per package list, shared with
# system_deb_apt; overlays of it)
root_setup() { # DIR: a new cached root
	echo rdboot >"$1/etc/hostname"
	# nothing in the background that takes the dpkg lock or the network
	for u in apt-daily.timer apt-daily-upgrade.timer dpkg-db-backup.timer e2scrub_all.timer; do
		ln -sf /dev/null "$1/etc/systemd/system/$u"
	done
}
debian_root "$include" root_setup

# --------------------------------------- installed as an image is built
# chroot, no systemd running: postinst must enable the units all the same
overlay image
R2=$tmp/image/root
mount -t proc proc "$R2/proc" && mounts+=("$R2/proc")
mkdir -p "$R2/var/tmp/rd" && cp "$deb" "$R2/var/tmp/rd/"
if timeout 300 chroot "$R2" env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin DEBIAN_FRONTEND=noninteractive \
	apt-get install -y -q "/var/tmp/rd/$(basename "$deb")" >"$tmp/image-apt.log" 2>&1; then
	ok "image (chroot, no systemd running): apt-get install ./$(basename "$deb")"
else
	tail -20 "$tmp/image-apt.log"; bad "image: apt-get install"
fi
en=$(systemctl --root="$R2" is-enabled retargetd.service retargetd.socket 2>&1 | tr '\n' ' ')
check "image: retargetd.service and retargetd.socket enabled ($en)" [ "$en" = "enabled enabled " ]

# ---------------------------------------------------------------- boot
overlay boot
R=$tmp/boot/root
mkdir -p "$R/var/tmp/rd"
cp "$deb" "$SRC/tests/data/cmu-mb_13_29-short.bvh" "$R/var/tmp/rd/"

# in_c [-t SECONDS] CMD...: run CMD in the container (its namespaces, root)
in_c() {
	local t=120
	[ "$1" = -t ] && { t=$2; shift 2; }
	timeout "$t" nsenter -t "$pid1" -a env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin LANG=C.UTF-8 \
		DEBIAN_FRONTEND=noninteractive "$@"
}
# prop UNIT PROPERTY: one property's value
prop() { in_c systemctl show -p "$2" --value "$1"; }

# find_pid1: the container's systemd (nspawn's child running systemd), or
# nspawn gone (then pid1 stays empty); 1 while neither
find_pid1() {
	local p
	pid1=""
	kill -0 "$ns" 2>/dev/null || return 0
	for p in /proc/[0-9]*; do
		if [ "$(awk '/^PPid:/ { print $2 }' "$p/status" 2>/dev/null)" = "$ns" ] &&
			[ "$(cat "$p/comm" 2>/dev/null)" = systemd ]; then
			pid1=${p#/proc/}
			return 0
		fi
	done
	return 1
}
booted() {
	local s
	s=$(in_c -t 20 systemctl is-system-running 2>/dev/null)
	[ "$s" = running ] || [ "$s" = degraded ]
}
# boot LOG: start the container, wait until systemd has finished booting
boot() {
	ns="" pid1=""
	systemd-nspawn --register=no --keep-unit -b -D "$R" -M "$name" --private-network \
		--console=read-only >"$1" 2>&1 </dev/null &
	ns=$!
	wait_for 120 find_pid1
	if [ -z "$pid1" ]; then
		kill -0 "$ns" 2>/dev/null || { wait "$ns"; ns=""; }
		return 1
	fi
	wait_for 240 booted
}
tb=$SECONDS
if ! boot "$tmp/console1.log"; then
	sed 's/\x1b\[[0-9;]*m//g' "$tmp/console1.log" | tail -15
	if [ -z "$ns" ] || [ -z "$pid1" ]; then
		reason=$(grep -m1 -iE 'fail|error|not supported|permission' "$tmp/console1.log")
		skip "systemd-nspawn cannot boot a container here: ${reason:-it exited at once}"
	fi
	skip "systemd-nspawn started but systemd inside never finished booting (is-system-running: $(in_c -t 10 systemctl is-system-running 2>&1))"
fi
ok "booted the container (systemd $(in_c systemctl --version | awk 'NR == 1 { print $2 }'), PID 1 is $pid1 here) in $((SECONDS - tb)) s"

# ------------------------------------------------- apt under systemd
if in_c -t 300 apt-get install -y -q "/var/tmp/rd/$(basename "$deb")" >"$tmp/apt.log" 2>&1; then
	ok "apt-get install ./$(basename "$deb") in the booted container"
else
	tail -20 "$tmp/apt.log"; bad "apt-get install"
fi

running() { [ "$(prop retargetd ActiveState)/$(prop retargetd SubState)" = active/running ]; }
status_re='^[0-9]+ streams, [0-9]+ subscribers, [0-9]+ dropped; UDP 127\.0\.0\.1:7650$'
status_ok() { prop retargetd StatusText | grep -Eq "$status_re"; }
if wait_for 60 running && wait_for 10 status_ok; then
	ok "started on install: active (running), STATUS=\"$(prop retargetd StatusText)\""
else
	in_c systemctl status --no-pager -l retargetd | tail -15
	bad "not running after install: $(prop retargetd ActiveState)/$(prop retargetd SubState) $(prop retargetd Result)"
fi
in_c systemctl status --no-pager retargetd | grep -q 'Active: active (running)' &&
	ok "systemctl status: Active: active (running)" || bad "systemctl status does not say active (running)"
en=$(in_c systemctl is-enabled retargetd.service retargetd.socket 2>&1 | tr '\n' ' ')
check "retargetd.service and retargetd.socket enabled ($en)" [ "$en" = "enabled enabled " ]

# who it runs as, and who may reach its control socket
main=$(prop retargetd MainPID)
ids=$(in_c awk '/^Uid:/ { u = $2 } /^Gid:/ { g = $2 } END { print u, g }' "/proc/$main/status")
gid=$(in_c getent group retargetd | cut -d: -f3)
if [ -n "$gid" ] && [ "${ids% *}" != 0 ] && [ "${ids#* }" = "$gid" ]; then
	ok "runs as a dynamic user (uid ${ids% *}) in group retargetd (gid $gid), not root"
else
	bad "runs as uid/gid '$ids', group retargetd is '$gid'"
fi
perm=$(in_c stat -c '%a %G' /run/retargetd /run/retargetd/control | tr '\n' ' ')
check "/run/retargetd and its control socket: $perm(want 750, 660, group retargetd)" \
	[ "$perm" = "750 retargetd 660 retargetd " ]

in_c useradd -m -G retargetd alice && in_c useradd -m bob ||
	bad "useradd alice (in group retargetd), bob"
out=$(in_c retargetctl status 2>&1)
check "retargetctl status as root: $(echo "$out" | head -1 | cut -c1-60)..." \
	grep -q "^retargetd [0-9.]*, pid $main, " <<<"$out"
out=$(in_c runuser -u alice -- retargetctl status 2>&1)
check "retargetctl status as alice (group retargetd)" grep -q "^retargetd [0-9.]*, pid $main, " <<<"$out"
out=$(in_c runuser -u bob -- retargetctl status 2>&1); rc=$?
if [ $rc -eq 1 ] && grep -q "permission denied" <<<"$out" && grep -q "group 'retargetd'" <<<"$out"; then
	ok "retargetctl status as bob (not in the group): exit 1, \"$(head -1 <<<"$out" | cut -c1-90)...\""
else
	bad "retargetctl as bob: exit $rc: $out"
fi

# an upgrade (the same package again): postinst restarts it, still enabled
if in_c -t 300 apt-get install -y -q --reinstall "/var/tmp/rd/$(basename "$deb")" >"$tmp/apt2.log" 2>&1; then
	newpid() { local m; m=$(prop retargetd MainPID); [ "$m" != "$main" ] && [ "$m" != 0 ] && running; }
	en=$(in_c systemctl is-enabled retargetd.service retargetd.socket 2>&1 | tr '\n' ' ')
	if wait_for 60 newpid && [ "$en" = "enabled enabled " ]; then
		ok "reinstall (as an upgrade): restarted (pid $main -> $(prop retargetd MainPID)), still enabled"
	else
		bad "reinstall: pid $main -> $(prop retargetd MainPID), $(prop retargetd ActiveState), enabled: $en"
	fi
	main=$(prop retargetd MainPID)
else
	tail -20 "$tmp/apt2.log"; bad "apt-get install --reinstall"
fi

# ------------------------------------------------------ a take, both ways
counter() { in_c retargetctl counters | awk -v k="$1" '$1 == k { print $2 }'; }
is_counter() { [ "$(counter "$1")" = "$2" ]; }
rm -f "$R/var/tmp/rd/out.jsonl"
in_c retarget-sub --from 127.0.0.1:7650 --stream boot --jsonl /var/tmp/rd/out.jsonl --timeout 2 -q \
	>"$tmp/sub.log" 2>&1 &
sub=$!
if wait_for 30 is_counter subscribers 1; then
	in_c retarget-send /var/tmp/rd/cmu-mb_13_29-short.bvh --to 127.0.0.1:7650 --stream boot --count 120 -q \
		>"$tmp/send.log" 2>&1 || bad "retarget-send exited $?: $(cat "$tmp/send.log")"
	wait "$sub"; rc=$?
	fin=$(counter stream.boot.frames_in) sent=$(counter stream.boot.poses_sent)
	got=$(wc -l <"$R/var/tmp/rd/out.jsonl" 2>/dev/null || echo 0)
	seqok=$(grep -o '"sequence":[0-9]*' "$R/var/tmp/rd/out.jsonl" 2>/dev/null | cut -d: -f2 |
		awk 'NR > 1 && $1 <= p { bad = 1 } { p = $1 } END { print bad ? "no" : "yes" }')
	if [ $rc -eq 0 ] && [ "$fin" = 120 ] && [ "${sent:-0}" -gt 0 ] && [ "$got" = "$sent" ] && [ "$seqok" = yes ]; then
		ok "take: 120 frames sent with retarget-send, $fin in; $sent poses published, all $got received by retarget-sub in order"
	else
		bad "take: sub exit $rc, frames in '$fin' of 120, poses sent '$sent', received $got, in order: $seqok; $(cat "$tmp/sub.log")"
	fi
else
	bad "retarget-sub never subscribed: $(cat "$tmp/sub.log")"
	kill "$sub" 2>/dev/null; wait "$sub" 2>/dev/null
fi

# ------------------------------------------------------------ watchdog
nr0=$(prop retargetd NRestarts)
tw=$SECONDS
in_c kill -STOP "$main"
restarted() { local m; m=$(prop retargetd MainPID); [ "$m" != "$main" ] && [ "$m" != 0 ] && running; }
if wait_for 120 restarted; then
	nr=$(prop retargetd NRestarts)
	if in_c journalctl -u retargetd --no-pager -o cat | grep -q 'Watchdog timeout' && [ "$nr" = $((nr0 + 1)) ]; then
		ok "SIGSTOP: watchdog timeout, restarted (pid $main -> $(prop retargetd MainPID), NRestarts $nr) within $((SECONDS - tw)) s"
	else
		bad "SIGSTOP: restarted, but NRestarts $nr0 -> $nr, journal: $(in_c journalctl -u retargetd --no-pager -o cat | tail -5)"
	fi
else
	bad "SIGSTOP: not restarted within 120 s: $(prop retargetd ActiveState) $(prop retargetd Result)"
	in_c kill -CONT "$main" 2>/dev/null
fi

# ---------------------------------------------------- socket activation
in_c systemctl stop retargetd.service 2>/dev/null # (its warning: the socket can still start it)
stopped() { [ "$(prop retargetd ActiveState)" = inactive ]; }
if wait_for 30 stopped && [ "$(in_c systemctl is-active retargetd.socket)" = active ]; then
	ok "systemctl stop retargetd.service: inactive, retargetd.socket still listening"
else
	bad "stop: service $(prop retargetd ActiveState), socket $(in_c systemctl is-active retargetd.socket)"
fi
out=$(in_c retargetctl status 2>&1); rc=$?
check "retargetctl with the service stopped: exit 1, \"$(head -1 <<<"$out" | cut -c1-80)\"" \
	[ $rc -eq 1 ] && grep -q "is it running" <<<"$out"
in_c retarget-sub --from 127.0.0.1:7650 --timeout 3 -q >"$tmp/sub2.log" 2>&1 &
sub=$!
if wait_for 60 running && wait_for 30 is_counter subscribers 1; then
	m=$(prop retargetd MainPID)
	if in_c journalctl -u retargetd --no-pager -o cat _PID="$m" | grep -q 'socket activation: UDP 127.0.0.1:7650 from systemd'; then
		ok "a subscriber's datagram started it from retargetd.socket (pid $m took the socket) and is served"
	else
		bad "started, but pid $m did not take the socket from systemd"
	fi
else
	bad "socket activation: $(prop retargetd ActiveState), subscribers '$(counter subscribers)'"
fi
wait "$sub" 2>/dev/null

# --------------------------------------------------------------- reload
conf=$R/etc/retargetd/retargetd.conf
cp "$conf" "$tmp/shipped.conf"
main=$(prop retargetd MainPID)
printf '[daemon]\nbudget_ms = 7.5\n' >"$conf"
if in_c systemctl reload retargetd >"$tmp/reload.log" 2>&1 &&
	in_c retargetctl status | grep -q '^budget 7.50 ms' && is_counter reloads 1 &&
	[ "$(prop retargetd MainPID)" = "$main" ]; then
	ok "good configuration: systemctl reload succeeds, budget 7.50 ms in effect, same pid"
else
	bad "good reload: $(cat "$tmp/reload.log"); $(in_c retargetctl status | sed -n 2p)"
fi
printf '[daemon]\nbudget_ms = banana\n' >"$conf"
in_c systemctl reload retargetd >"$tmp/reload.log" 2>&1; rc=$?
if [ $rc -ne 0 ] && running && [ "$(prop retargetd MainPID)" = "$main" ] &&
	in_c retargetctl status | grep -q '^budget 7.50 ms' && is_counter reloads 1; then
	ok "bad configuration: systemctl reload fails (exit $rc), still running with the old one (budget 7.50 ms)"
else
	bad "bad reload: exit $rc, $(prop retargetd ActiveState), $(in_c retargetctl status | sed -n 2p)"
fi
refused() { prop retargetd StatusText | grep -q 'RELOAD REFUSED: /etc/retargetd/retargetd.conf:2: \[daemon\] budget_ms'; }
if wait_for 10 refused; then
	ok "STATUS= after the refused reload: \"$(prop retargetd StatusText | cut -c1-150)...\""
else
	bad "STATUS= does not show the refused reload: $(prop retargetd StatusText)"
fi
in_c systemctl status --no-pager -l retargetd >"$tmp/status.txt" 2>&1
check "systemctl status shows the refusal (Status: and retargetctl's error in the log lines)" \
	grep -q 'Status: ".*RELOAD REFUSED' "$tmp/status.txt" && grep -q 'retargetctl\[[0-9]*\]: error: /etc/retargetd/retargetd.conf:2' "$tmp/status.txt"
printf '[daemon]\nbudget_ms = 6\n' >"$conf"
if in_c systemctl reload retargetd >/dev/null 2>&1 && wait_for 10 status_ok &&
	in_c retargetctl status | grep -q '^budget 6.00 ms'; then
	ok "fixed configuration: reload succeeds, STATUS= back to normal"
else
	bad "reload after the fix: $(prop retargetd StatusText)"
fi

# ---------------------------------------------- configuration error at start
printf '[daemon]\nbudget_ms = banana\n' >"$conf"
exits() { in_c journalctl -u retargetd --no-pager -o cat | grep -c 'code=exited, status=2/INVALIDARGUMENT'; }
n0=$(exits)
in_c systemctl restart retargetd >/dev/null 2>&1; rc=$?
st="$(prop retargetd ActiveState) $(prop retargetd Result) $(prop retargetd ExecMainStatus) $(prop retargetd NRestarts)"
if [ $rc -ne 0 ] && [ "$st" = "failed exit-code 2 0" ] &&
	in_c journalctl -u retargetd --no-pager -o cat | grep -q '^/etc/retargetd/retargetd.conf:2: \[daemon\] budget_ms'; then
	ok "bad configuration at start: systemctl restart fails, failed with status 2, the journal names retargetd.conf:2"
else
	bad "bad configuration at start: exit $rc, state '$st'"
fi
# not retried: RestartSec=1s, so a retry would come within 5 s
not_failed() { [ "$(prop retargetd ActiveState)" != failed ] || [ "$(prop retargetd NRestarts)" != 0 ]; }
if wait_for 5 not_failed; then
	bad "the configuration error was retried: $(prop retargetd ActiveState), NRestarts $(prop retargetd NRestarts)"
else
	ok "not retried: still failed, NRestarts 0, after 5 s (5 times RestartSec)"
fi
check "retargetd.socket still listening after the failed start" [ "$(in_c systemctl is-active retargetd.socket)" = active ]
# a datagram now: one start attempt (FlushPending=yes), not a loop
n1=$(exits)
in_c bash -c 'echo x >/dev/udp/127.0.0.1/7650'
one_more() { [ "$(exits)" -ge $((n1 + 1)) ]; }
if wait_for 30 one_more && ! wait_for 3 eval '[ "$(exits)" -gt $((n1 + 1)) ]' &&
	[ "$(in_c systemctl is-active retargetd.socket)" = active ]; then
	ok "a datagram meanwhile: one more attempt ($((n1 - n0)) -> $(($(exits) - n0)) exits with status 2), the socket keeps listening"
else
	bad "a datagram meanwhile: exits $((n1 - n0)) -> $(($(exits) - n0)), socket $(in_c systemctl is-active retargetd.socket)"
fi
cp "$tmp/shipped.conf" "$conf"
if in_c systemctl restart retargetd >/dev/null 2>&1 && wait_for 30 running; then
	ok "after fixing the file: systemctl restart retargetd runs again"
else
	bad "restart after the fix: $(prop retargetd ActiveState)"
fi

# --------------------------------------------------------------- reboot
in_c systemctl reboot >/dev/null 2>&1
gone() { ! kill -0 "$ns" 2>/dev/null; }
if wait_for 120 gone; then
	wait "$ns" 2>/dev/null
	ok "systemctl reboot: the container went down"
	tb=$SECONDS
	if boot "$tmp/console2.log"; then
		ok "booted again in $((SECONDS - tb)) s"
		if wait_for 60 running && wait_for 10 status_ok; then
			ok "after the reboot: active (running), STATUS=\"$(prop retargetd StatusText)\""
		else
			bad "after the reboot: $(prop retargetd ActiveState)/$(prop retargetd SubState)"
		fi
		en="$(in_c systemctl is-enabled retargetd.service retargetd.socket 2>&1 | tr '\n' ' ')"
		en="$en$(in_c systemctl is-active retargetd.socket)"
		check "after the reboot: units enabled, socket listening ($en)" [ "$en" = "enabled enabled active" ]
		in_c runuser -u alice -- retargetctl status 2>&1 | grep -q '^retargetd ' &&
			ok "after the reboot: retargetctl status as alice" || bad "after the reboot: retargetctl as alice"
	else
		sed 's/\x1b\[[0-9;]*m//g' "$tmp/console2.log" | tail -15
		bad "the container did not boot again"
	fi
else
	bad "systemctl reboot: the container is still up after 120 s"
fi

# ------------------------------------------------------- stop and purge
if [ -n "$pid1" ] && kill -0 "$ns" 2>/dev/null; then
	in_c systemctl stop retargetd.socket retargetd.service
	st="$(prop retargetd ActiveState) $(in_c systemctl is-active retargetd.socket)"
	if [ "$st" = "inactive inactive" ] && ! in_c test -e /run/retargetd && ! in_c pgrep -x retargetd >/dev/null; then
		ok "systemctl stop: service and socket inactive, /run/retargetd gone, no retargetd process"
	else
		bad "stop: $st; $(in_c ls -d /run/retargetd 2>&1) $(in_c pgrep -ax retargetd)"
	fi
	if in_c -t 300 apt-get purge -y -q retargetd >"$tmp/purge.log" 2>&1; then
		ok "apt-get purge retargetd"
	else
		tail -10 "$tmp/purge.log"; bad "apt-get purge"
	fi
	left=""
	for f in /usr/sbin/retargetd /usr/bin/retargetctl /usr/bin/retarget /etc/retargetd \
		/lib/systemd/system/retargetd.service /lib/systemd/system/retargetd.socket \
		/lib/udev/rules.d/70-retargetd.rules /usr/lib/sysusers.d/retargetd.conf; do
		[ -e "$R$f" ] && left="$left $f"
	done
	left="$left $(in_c find /etc /var/lib /run /usr/share/doc -name '*retargetd*' 2>/dev/null | tr '\n' ' ')"
	ls=$(prop retargetd.service LoadState)
	if [ -z "${left// /}" ] && [ "$ls" = not-found ]; then
		ok "nothing left after purge (files, enablement links, state, units: $ls; the group stays, by design)"
	else
		bad "left after purge:$left (unit $ls)"
	fi
else
	bad "stop and purge: no container to run them in"
fi

echo "system_boot: $((SECONDS - t0)) s"
echo "$pass passed, $nfail failed"
[ $nfail -eq 0 ]
