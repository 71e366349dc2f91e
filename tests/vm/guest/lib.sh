#!/bin/sh
# Helpers for the vm_devices guest checks (busybox sh).
REC=/opt/rt/data/suit.rec
GADGETS=/sys/kernel/config/usb_gadget
CTL=/run/retargetd.ctl # the daemon's control socket (daemon.sh)
failed=0

# check NAME COMMAND...: run it, print "CHECK NAME PASS|FAIL <last line>";
# on failure the whole output follows, indented
check() {
	name=$1
	shift
	t0=$(cut -d' ' -f1 /proc/uptime)
	out=$("$@" 2>&1)
	rc=$?
	dt=$(awk -v a="$t0" -v b="$(cut -d' ' -f1 /proc/uptime)" 'BEGIN { printf "%.1f", b - a }')
	last=$(printf '%s\n' "$out" | grep -v '^$' | tail -n 1)
	if [ $rc = 0 ]; then
		echo "CHECK $name PASS [${dt}s] $last"
	else
		failed=$((failed + 1))
		echo "CHECK $name FAIL [${dt}s] (exit $rc) $last"
		printf '%s\n' "$out" | sed 's/^/    /'
	fi
}

# wait_file FILE SECONDS
wait_file() {
	n=$(($2 * 10))
	while [ ! -e "$1" ]; do
		n=$((n - 1))
		[ $n -le 0 ] && return 1
		sleep 0.1
	done
}

# start_suit NAME ARGS...: a vm-suit playing the recording, logging to
# /tmp/NAME.log
start_suit() {
	name=$1
	shift
	vm-suit --rec "$REC" --pause-file "/tmp/$name.pause" "$@" >"/tmp/$name.log" 2>&1 &
	echo $! >"/tmp/$name.pid"
}
suit_pid() { cat "/tmp/$1.pid"; }
stop_suits() {
	for p in /tmp/*.pid; do
		[ -e "$p" ] && kill "$(cat "$p")" 2>/dev/null
	done
	sleep 0.3
}

# hidraw_of SERIAL: the hidraw node whose HID device has this uniq (uhid) or
# USB serial (usbhid)
hidraw_of() {
	for d in /sys/class/hidraw/hidraw*; do
		[ -e "$d/device/uevent" ] || continue
		if grep -qx "HID_UNIQ=$1" "$d/device/uevent"; then
			echo "${d##*/}"
			return 0
		fi
	done
	return 1
}

# wait_hidraw SERIAL SECONDS: prints "hidrawN HID_ID=..."
wait_hidraw() {
	n=$(($2 * 10))
	while ! node=$(hidraw_of "$1"); do
		n=$((n - 1))
		if [ $n -le 0 ]; then
			echo "no hidraw node for $1 after $2 s"
			ls /sys/class/hidraw 2>&1
			return 1
		fi
		sleep 0.1
	done
	[ -c "/dev/$node" ] || { echo "/dev/$node missing"; return 1; }
	echo "$node $(grep HID_ID "/sys/class/hidraw/$node/device/uevent") $(grep HID_NAME "/sys/class/hidraw/$node/device/uevent")"
}

# usb_dev_of_hidraw NODE: /dev/bus/usb/BBB/DDD of the USB device behind it
usb_dev_of_hidraw() {
	d=$(readlink -f "/sys/class/hidraw/$1/device")
	while [ "$d" != / ] && [ ! -e "$d/busnum" ]; do d=${d%/*}; done
	[ -e "$d/busnum" ] || { echo "$1 is not on USB"; return 1; }
	printf '/dev/bus/usb/%03d/%03d\n' "$(cat "$d/busnum")" "$(cat "$d/devnum")"
}

# gadget_common NAME SERIAL PRODUCT: a configfs gadget with the suit's
# VID:PID (1209:7650) and strings, one configuration
gadget_common() {
	g=$GADGETS/$1
	mkdir "$g" || return 1
	echo 0x1209 >"$g/idVendor"
	echo 0x7650 >"$g/idProduct"
	echo 0x0100 >"$g/bcdDevice"
	echo 0x0200 >"$g/bcdUSB"
	mkdir "$g/strings/0x409"
	echo "retargetd test" >"$g/strings/0x409/manufacturer"
	echo "$3" >"$g/strings/0x409/product"
	echo "$2" >"$g/strings/0x409/serialnumber"
	mkdir "$g/configs/c.1" "$g/configs/c.1/strings/0x409"
	echo "suit" >"$g/configs/c.1/strings/0x409/configuration"
	echo 100 >"$g/configs/c.1/MaxPower"
}
gadget_bind() { echo "$2" >"$GADGETS/$1/UDC"; }
gadget_unbind() { echo "" >"$GADGETS/$1/UDC"; }

# wait_usb SERIAL SECONDS: the host side enumerated a device with this serial
wait_usb() {
	n=$(($2 * 10))
	while :; do
		for d in /sys/bus/usb/devices/*; do
			if [ -e "$d/serial" ] && [ "$(cat "$d/serial")" = "$1" ]; then
				echo "${d##*/}: $(cat "$d/idVendor"):$(cat "$d/idProduct") \"$(cat "$d/manufacturer")\" \"$(cat "$d/product")\" $(cat "$d/speed") Mb/s"
				return 0
			fi
		done
		n=$((n - 1))
		[ $n -le 0 ] && { echo "no USB device with serial $1 after $2 s"; return 1; }
		sleep 0.1
	done
}

# gadget_hid NAME SERIAL UDC: f_hid with the report descriptor of proto/HID.md
gadget_hid() {
	gadget_common "$1" "$2" "suit (usb hid)" || return 1
	f=$GADGETS/$1/functions/hid.usb0
	mkdir "$f" || return 1
	echo 0 >"$f/protocol"
	echo 0 >"$f/subclass"
	echo 64 >"$f/report_length"
	# no interrupt OUT endpoint: SET_REPORT (the configuration feature
	# report) then reaches /dev/hidg0 instead of being stalled
	[ -e "$f/no_out_endpoint" ] && echo 1 >"$f/no_out_endpoint"
	vm-suit --descriptor >"$f/report_desc" || return 1
	ln -s "$f" "$GADGETS/$1/configs/c.1/" || return 1
	gadget_bind "$1" "$3" || return 1
	wait_usb "$2" 10
}

# gadget_ffs NAME SERIAL UDC SUITNAME [VM-SUIT ARGS]: a FunctionFS function
# mounted at /dev/ffs-NAME, its descriptors written by vm-suit --ffs
# (logging to /tmp/SUITNAME.log), then bound
gadget_ffs() {
	g_name=$1 g_serial=$2 g_udc=$3 g_suit=$4
	shift 4
	gadget_common "$g_name" "$g_serial" "suit (vendor class)" || return 1
	f=$GADGETS/$g_name/functions/ffs.$g_name
	mkdir "$f" || return 1
	mkdir -p "/dev/ffs-$g_name"
	mount -t functionfs "$g_name" "/dev/ffs-$g_name" || return 1
	start_suit "$g_suit" --ffs "/dev/ffs-$g_name" --serial "$g_serial" --rate 15 "$@"
	wait_file "/dev/ffs-$g_name/ep1" 5 || { cat "/tmp/$g_suit.log"; return 1; }
	ln -s "$f" "$GADGETS/$g_name/configs/c.1/" || return 1
	sleep 0.2 # vm-suit writes its descriptors before ep1 exists; let it settle
	gadget_bind "$g_name" "$g_udc" || return 1
	wait_usb "$g_serial" 10
}

finish() {
	if [ "$failed" != 0 ]; then
		[ -S "$CTL" ] &&
			retargetctl --control "$CTL" status >/tmp/retargetd-status.log 2>&1
		echo "--- $failed check(s) failed: logs"
		for f in /tmp/*.log /var/log/*.log; do
			[ -e "$f" ] || continue
			echo "--- $f"
			tail -n 40 "$f"
		done
		echo "--- dmesg"
		dmesg | tail -n 60
	fi
}
