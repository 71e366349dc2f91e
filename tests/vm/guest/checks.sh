#!/bin/sh
# The vm_devices checks, run by /init inside the guest (busybox sh). Each
# prints one line "CHECK name PASS|FAIL detail"; a failure's output follows,
# indented. The emulators (vm-suit) log to /tmp/*.log, printed at the end
# when something failed.
# shellcheck disable=SC1091
. /opt/rt/env
. /opt/rt/lib.sh

# probe NAME COMMAND...: a check of the kernel devices and the emulators
# through hidapi/libusb directly (vm-probe.c). In a sanitizer build these
# are left out: they do not run the daemon's code, the release build runs
# them, and every sanitized process start costs ~1 s under TCG.
probe() {
	[ "${RT_SANITIZE:-0}" = 1 ] && return 0 # none sets up what a later check needs
	check "$@"
}

# ------------------------------------------------------------ uhid -> hidraw
# A suit through /dev/uhid: hid-generic binds it and a hidraw node appears;
# hidapi (hidraw backend) finds it by VID:PID and serial, reads its feature
# reports and a stream of well-formed frames.
start_suit uhid1 --uhid --serial VM-UHID-1 --rate 30
check uhid_hidraw_node wait_hidraw VM-UHID-1 5
probe hidapi_hidraw_uhid vm-hidraw read --serial VM-UHID-1 --reports 130 --feature \
	--set-config 30 --timeout-ms 15000

# unplug and replug: the libudev monitor sees the hidraw node go and come
# back (systemd-udevd relays the kernel's events), and hidapi reads again
uhid_replug() {
	rm -f /tmp/mon.ready
	vm-hidraw monitor --subsystem hidraw --expect remove,add --ready /tmp/mon.ready \
		--timeout-ms 15000 >/tmp/mon.out 2>&1 &
	mon=$!
	wait_file /tmp/mon.ready 5 || { kill $mon; echo "the monitor did not start"; return 1; }
	kill -USR1 "$(suit_pid uhid1)"
	sleep 0.5
	kill -USR2 "$(suit_pid uhid1)"
	wait $mon || { cat /tmp/mon.out; return 1; }
	cat /tmp/mon.out
	wait_hidraw VM-UHID-1 5 >/dev/null &&
		vm-hidraw read --serial VM-UHID-1 --reports 65 --timeout-ms 10000
}
probe uhid_unplug_replug_udev uhid_replug

# ------------------------------------------------- USB: f_hid on dummy_hcd
# A configfs gadget with the suit's VID:PID, strings and report descriptor:
# it enumerates like real hardware (usbcore -> usbhid -> hidraw).
check usb_hid_gadget_enumerates gadget_hid suit-hid VM-USBHID-1 dummy_udc.0
start_suit usbhid1 --hidg /dev/hidg0 --serial VM-USBHID-1 --rate 15
check usb_hid_hidraw_node wait_hidraw VM-USBHID-1 10
probe hidapi_hidraw_usb vm-hidraw read --serial VM-USBHID-1 --reports 65 --max-gaps 3 \
	--timeout-ms 20000

# the shipped udev rule (systemd/udev/70-retargetd.rules): the suit's
# hidraw and USB device nodes belong to group retargetd, mode 0660
udev_rule() {
	udevadm settle -t 5
	node=$(hidraw_of VM-USBHID-1) || return 1
	usb=$(usb_dev_of_hidraw "$node") || return 1
	a=$(stat -c '%G %a' "/dev/$node") b=$(stat -c '%G %a' "$usb")
	echo "/dev/$node: $a, $usb: $b"
	[ "$a" = "retargetd 660" ] && [ "$b" = "retargetd 660" ]
}
probe udev_rule_group_access udev_rule

# hidapi's libusb backend (it detaches usbhid, reads the interrupt endpoint
# itself, converts the USB strings with iconv) and usbhid back afterwards
hidapi_libusb() {
	vm-libusb read --serial VM-USBHID-1 --reports 65 --max-gaps 3 --timeout-ms 20000 || return 1
	wait_hidraw VM-USBHID-1 5 >/dev/null || { echo "usbhid did not come back"; return 1; }
}
probe hidapi_libusb_usb hidapi_libusb

# unplug and replug the USB suit (unbind and rebind the gadget): libusb's
# hot-plug callback sees LEFT then ARRIVED, the hidraw node comes back
usb_replug() {
	rm -f /tmp/hp.ready
	vm-libusb hotplug --expect left,arrived --ready /tmp/hp.ready --timeout-ms 15000 \
		>/tmp/hp.out 2>&1 &
	hp=$!
	wait_file /tmp/hp.ready 5 || { kill $hp; echo "hotplug listener did not start"; return 1; }
	gadget_unbind suit-hid
	sleep 0.5
	gadget_bind suit-hid dummy_udc.0
	wait $hp || { cat /tmp/hp.out; return 1; }
	cat /tmp/hp.out
	wait_hidraw VM-USBHID-1 10 >/dev/null &&
		vm-hidraw read --serial VM-USBHID-1 --reports 65 --max-gaps 3 --timeout-ms 15000
}
probe usb_unplug_replug_hotplug usb_replug

# ------------------------------------ USB: FunctionFS vendor class, libusb
check usb_vendor_gadget_enumerates gadget_ffs suit-vendor VM-VENDOR-1 dummy_udc.1 usbvendor1
probe libusb_vendor vm-libusb vendor --serial VM-VENDOR-1 --reports 65 --max-gaps 3 \
	--timeout-ms 20000

# ------------------------------------------------------------ the daemon
. /opt/rt/daemon.sh

stop_suits
finish
exit 0
