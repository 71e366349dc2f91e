#!/bin/sh
# The daemon's checks (sourced by checks.sh once the emulators are proven):
# retargetd with a [device] section per emulated suit, retarget-sub on
# loopback, retargetctl counters. The suits still running from checks.sh:
#   VM-UHID-1    uhid -> hid-generic -> hidraw (hidapi)   section suit_uhid
#   VM-USBHID-1  f_hid gadget -> usbhid -> hidraw         section suit_usb
#   VM-VENDOR-1  FunctionFS vendor class -> libusb        section suit_vendor
# and three started here that go bad after 3 good frames:
#   VM-UHID-GARBAGE  uhid: reports with a count over 11 (and random slots)
#   VM-UHID-BIG      uhid: 200-byte reports
#   VM-VENDOR-BAD    FunctionFS: 20-byte reports and report id 0x55 in turn
#                    (the kernel drops both before hidraw; libusb passes
#                    every byte)
# Every section has rate_hz = 5: the daemon sets each suit's frame rate
# (feature report 0x04; a vendor request for the libusb one). The solver is
# slow under QEMU's software emulation (tens of ms a frame, the guest's one
# CPU shared with the emulators): so each check lets only the suits it is
# about stream (only SUIT...: the others pause, their devices still plugged
# in and answering, as a suit that stops measuring), and the frame budget
# is 1 s instead of 5 ms: these checks are about the devices, and under
# emulation a 5 ms deadline cuts every solve short (the preconditioner's
# build alone takes longer), so the poses would say how fast QEMU is rather
# than whether the measurements arrived intact.
RDLOG=/tmp/retargetd.log

section() { # NAME SERIAL
	printf '\n[device %s]\nmatch = 1209:7650\nserial = %s\nskeleton = /opt/rt/data/wearer.bvh\nunits = cmu\nrate_hz = 5\n' "$1" "$2"
}
{
	printf '[daemon]\nbudget_ms = 1000\n\n[devices]\nrescan_ms = 500\n'
	section suit_uhid VM-UHID-1
	section suit_usb VM-USBHID-1
	section suit_vendor VM-VENDOR-1
	section bad_garbage VM-UHID-GARBAGE
	section bad_big VM-UHID-BIG
	section bad_vendor VM-VENDOR-BAD
} >/tmp/retargetd.conf

# counter KEY: one of retargetctl's counters (device.NAME.KEY,
# stream.NAME.KEY, devices.KEY), through vm-ctl
counter() { vm-ctl "$CTL" get "$1"; }
ctr() { counter "device.$1.$2"; }
# wait_counter KEY MIN SECONDS: until the counter is at least MIN
wait_counter() { vm-ctl "$CTL" wait "$1" "$2" "$3"; }
wait_ctr() { wait_counter "device.$1.$2" "$3" "$4"; }
# wait_log REGEX SECONDS: until a line of the daemon's log matches; prints it
wait_log() {
	n=$(($2 * 5))
	while ! grep -E "$1" "$RDLOG" >/dev/null; do
		n=$((n - 1))
		[ $n -le 0 ] && { echo "no log line matching '$1' after $2 s"; return 1; }
		sleep 0.2
	done
	grep -E "$1" "$RDLOG" | tail -n 1
}
# sub STREAM COUNT FILE: retarget-sub for COUNT poses of STREAM, as JSON lines
sub() {
	timeout 30 retarget-sub --stream "$1" --count "$2" --timeout 10 --jsonl "$3" -q
}
# sub_summary FILE: "N poses in S session(s)"
sub_summary() {
	echo "$(wc -l <"$1") poses in $(sub_sessions "$1") session(s)"
}
sub_sessions() { grep -o '"session":"[0-9a-f]*"' "$1" | sort -u | wc -l; }
# pose_check FILE: every pose is a body: 31 finite joint positions whose
# largest extent is a person's height (CMU 13_29: ~30 units, 1.7 m);
# prints the extents seen
pose_check() {
	awk '{
		s = $0
		if (!sub(/.*"positions":\[\[/, "", s) || !sub(/\]\],"solver".*/, "", s)) { bad = "no positions"; exit }
		n = split(s, p, /\],\[/)
		if (n != 31) { bad = n " joints"; exit }
		for (a = 1; a <= 3; a++) { lo[a] = 1e30; hi[a] = -1e30 }
		for (j = 1; j <= n; j++) {
			split(p[j], c, ",")
			for (a = 1; a <= 3; a++) {
				if (c[a] !~ /^-?[0-9.]+(e[-+]?[0-9]+)?$/) { bad = "not a number: " c[a]; exit }
				if (c[a] + 0 < lo[a]) lo[a] = c[a] + 0
				if (c[a] + 0 > hi[a]) hi[a] = c[a] + 0
			}
		}
		e = 0
		for (a = 1; a <= 3; a++) if (hi[a] - lo[a] > e) e = hi[a] - lo[a]
		if (e < 20 || e > 45) { bad = "extent " e; exit }
		if (!nmin || e < min) min = e
		if (e > max) max = e
		nmin++
	}
	END {
		if (bad != "" || !nmin) { print "implausible pose: " (bad != "" ? bad : "none"); exit 1 }
		printf "body extent %.1f-%.1f units", min, max
	}' "$1"
}

# only SUIT...: let these suits (start_suit names) play, pause the others
only() {
	for p in /tmp/*.pid; do
		n=${p##*/}
		n=${n%.pid}
		case " $* " in
		*" $n "*) rm -f "/tmp/$n.pause" ;;
		*) : >"/tmp/$n.pause" ;;
		esac
	done
}
uptime_s() { cut -d' ' -f1 /proc/uptime; }

only # the suits start paused: the daemon's first scan opens all three
t_start=$(uptime_s)
# (its exit status is kept in /tmp/retargetd.rc: the checks run in subshells)
sh -c 'retargetd --config /tmp/retargetd.conf --control "$1" >"$2" 2>&1 &
	echo $! >/tmp/retargetd.pid
	wait $!
	echo $? >/tmp/retargetd.rc' sh "$CTL" "$RDLOG" &
wait_file /tmp/retargetd.pid 5
RDPID=$(cat /tmp/retargetd.pid)

connected() {
	wait_log "listening on" 20 >/dev/null || return 1
	t_listen=$(uptime_s)
	wait_ctr suit_uhid connected 1 20 && wait_ctr suit_usb connected 1 10 &&
		wait_ctr suit_vendor connected 1 10 || { tail -n 20 "$RDLOG"; return 1; }
	echo "suit_uhid through $(ctr suit_uhid backend), suit_usb through $(ctr suit_usb backend), suit_vendor through $(ctr suit_vendor backend) (started at ${t_start}s, listening at ${t_listen}s, all connected at $(uptime_s)s)"
}
check daemon_devices_connected connected

# the suits' frames reach a subscriber on loopback, through each path, at
# the rate the daemon asked for
frames() { # SECTION SUIT-LOG
	sub "$1" 4 "/tmp/sub-$1.jsonl" || { echo "retarget-sub failed"; return 1; }
	grep -q "configuration set: rate 5 Hz" "/tmp/$2.log" || { echo "the daemon did not set the rate"; return 1; }
	body=$(pose_check "/tmp/sub-$1.jsonl") || { echo "$body"; return 1; }
	echo "$1: $(sub_summary "/tmp/sub-$1.jsonl"), $body; device frames $(ctr "$1" frames), malformed $(ctr "$1" malformed); rate set to 5 Hz"
	[ "$(ctr "$1" malformed)" = 0 ]
}
only uhid1
check daemon_frames_uhid frames suit_uhid uhid1
only usbhid1
check daemon_frames_usb_hid frames suit_usb usbhid1
only usbvendor1
check daemon_frames_usb_vendor frames suit_vendor usbvendor1

# unplug and replug, each path: the daemon logs the disconnection, reopens
# the device when it is back (a new session of the same stream), and a
# subscriber that stayed on gets poses from both sessions
replug() { # SECTION UNPLUG-COMMAND REPLUG-COMMAND
	c0=$(ctr "$1" connects) d0=$(ctr "$1" disconnects) p0=$(counter "stream.$1.poses_sent")
	f=/tmp/replug-$1.jsonl
	timeout 40 retarget-sub --stream "$1" --timeout 10 --jsonl "$f" -q >/dev/null 2>&1 &
	sp=$!
	wait_counter "stream.$1.poses_sent" $((p0 + 2)) 10 || return 1
	$2
	wait_ctr "$1" disconnects $((d0 + 1)) 10 || return 1
	line=$(wait_log "device $1 .*disconnected" 2) || return 1
	sleep 0.3
	$3
	wait_ctr "$1" connects $((c0 + 1)) 10 || { tail -n 20 "$RDLOG"; return 1; }
	p1=$(counter "stream.$1.poses_sent")
	wait_counter "stream.$1.poses_sent" $((p1 + 2)) 10 || return 1
	kill -TERM $sp # it writes its file and exits
	wait $sp
	echo "$1: disconnects $(ctr "$1" disconnects), connects $(ctr "$1" connects); subscriber: $(sub_summary "$f"); log: ${line#retargetd: }"
	[ "$(sub_sessions "$f")" -ge 2 ]
}
uhid_out() { kill -USR1 "$(suit_pid uhid1)"; }
uhid_in() { kill -USR2 "$(suit_pid uhid1)"; }
usb_out() { gadget_unbind suit-hid; }
usb_in() { gadget_bind suit-hid dummy_udc.0; }
vendor_out() { gadget_unbind suit-vendor; }
vendor_in() { gadget_bind suit-vendor dummy_udc.1; }
only uhid1
check daemon_replug_uhid replug suit_uhid uhid_out uhid_in
only usbhid1
check daemon_replug_usb_hid replug suit_usb usb_out usb_in
only usbvendor1
check daemon_replug_usb_vendor replug suit_vendor vendor_out vendor_in
only uhid1

# devices that turn bad are dropped with a clear log line, and the daemon
# goes on: the good suit's subscriber keeps getting poses meanwhile. All
# three bad suits at once, each checked.
bad_start() { # SECTION SERIAL MODE
	start_suit "$1" --uhid --serial "$2" --rate 30 --bad "$3" --bad-after 3
}
bad_device() { # SECTION REASON
	wait_ctr "$1" connects 1 10 || return 1
	wait_ctr "$1" dropped 1 10 || { tail -n 20 "$RDLOG"; return 1; }
	line=$(wait_log "device $1 .*dropped:" 2) || return 1
	[ "$(ctr "$1" "bad.$2")" -gt 0 ] || { echo "no '$2' counted"; return 1; }
	echo "$1: frames $(ctr "$1" frames), malformed $(ctr "$1" malformed) ($2 $(ctr "$1" "bad.$2")); log: ${line#retargetd: }"
}
beside() {
	wait_file /tmp/beside.rc 30 && [ "$(cat /tmp/beside.rc)" = 0 ] ||
		{ echo "the good suit's subscriber failed: $(sub_summary /tmp/beside.jsonl)"; return 1; }
	[ "$(ctr suit_uhid connected)" = 1 ] || { echo "suit_uhid lost"; return 1; }
	[ "$(ctr suit_uhid malformed)" = 0 ] || { echo "suit_uhid has malformed reports"; return 1; }
	kill -0 "$RDPID" || { echo "retargetd died"; return 1; }
	echo "suit_uhid: $(sub_summary /tmp/beside.jsonl) while three bad suits were dropped"
}
# dropped means ignored while it stays plugged in (rescans and hot-plug
# events of the others come and go)
stays_dropped() {
	sleep 1.2 # > 2 x rescan_ms
	for d in bad_garbage bad_big bad_vendor; do
		[ "$(ctr $d connects)" = 1 ] && [ "$(ctr $d connected)" = 0 ] ||
			{ echo "$d: connects $(ctr $d connects), connected $(ctr $d connected)"; return 1; }
	done
	b=$(counter devices.banned)
	echo "devices.banned $b, each bad suit connected once"
	[ "$b" = 3 ]
}
(
	sub suit_uhid 6 /tmp/beside.jsonl
	echo $? >/tmp/beside.rc
) &
bad_start bad_garbage VM-UHID-GARBAGE garbage
bad_start bad_big VM-UHID-BIG oversized
gadget_ffs suit-vbad VM-VENDOR-BAD dummy_udc.2 bad_vendor --bad mixed --bad-after 3 >/tmp/vbad-gadget.log 2>&1
check daemon_drops_garbage bad_device bad_garbage count
check daemon_drops_oversized bad_device bad_big oversized
vendor_bad() {
	out=$(bad_device bad_vendor report_id) || { echo "$out"; return 1; }
	[ "$(ctr bad_vendor bad.short)" -gt 0 ] || { echo "$out"; echo "no 'short' counted"; return 1; }
	echo "short $(ctr bad_vendor bad.short) as well; $out"
}
check daemon_drops_vendor_short_bad_id vendor_bad
check daemon_serves_others_meanwhile beside
only bad_garbage bad_big bad_vendor # no solving: the daemon's loop answers at once
check daemon_dropped_stays_dropped stays_dropped

# a dropped device is used again once unplugged and plugged in (and, still
# sending garbage, dropped again)
rebanned() {
	kill -USR1 "$(suit_pid bad_garbage)"
	line=$(wait_log "unplugged: it was dropped" 5) || return 1
	kill -USR2 "$(suit_pid bad_garbage)"
	wait_ctr bad_garbage connects 2 10 && wait_ctr bad_garbage dropped 2 10 || return 1
	echo "bad_garbage: connects $(ctr bad_garbage connects), dropped $(ctr bad_garbage dropped) times; log: ${line#retargetd: }"
}
check daemon_dropped_until_replug rebanned
only uhid1 usbhid1 usbvendor1

# the daemon stops cleanly (and, in a sanitizer build, without a report)
stop_daemon() {
	retargetctl --control "$CTL" status >/tmp/retargetd-status.log 2>&1
	kill -TERM "$RDPID"
	wait_file /tmp/retargetd.rc 10 || { echo "retargetd did not stop"; return 1; }
	rc=$(cat /tmp/retargetd.rc)
	if grep -q -E 'Sanitizer|runtime error' "$RDLOG"; then
		grep -E -A5 'Sanitizer|runtime error' "$RDLOG" | head -n 30
		return 1
	fi
	echo "retargetd exit status $rc"
	[ "$rc" = 0 ]
}
check daemon_clean_stop stop_daemon
