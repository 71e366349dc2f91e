#!/usr/bin/env bash
# vm-run.sh MANIFEST WORKDIR: the vm_devices test, host side.
#
# Boots Debian's own kernel in QEMU (software emulation, TCG) with a small
# initramfs holding busybox, the kernel modules the test needs, systemd-udevd,
# our binaries and their shared libraries, and runs tests/vm/guest/checks.sh
# in it against real kernel devices: uhid (/dev/uhid -> hid-generic ->
# hidraw) and USB gadgets on dummy_hcd (f_hid -> usbhid -> hidraw; a
# FunctionFS vendor-class interface for libusb). The guest prints one line
# per check, "CHECK name PASS|FAIL detail", then "VM-DONE"; this script
# counts them and prints "N passed, M failed".
#
# The kernel and udev packages are fetched with `apt-get download` into
# WORKDIR/cache and unpacked there, never installed: the kernel ABI
# (linux-image-amd64's dependency) is resolved now, so a security update is
# picked up by the next run; udev is the version of the host's libudev1.
#
# MANIFEST (written by tests/vm/CMakeLists.txt), one entry a line:
#   guest DIR          the guest scripts (tests/vm/guest)
#   bin PATH           an executable, copied to /opt/rt/bin (+ its libraries)
#   file SRC DEST      a file, copied to DEST in the guest
#   env NAME=VALUE     put in /opt/rt/env, which the guest sources
#
# Exit status: 0 all checks passed, 1 a failure, 77 QEMU cannot run here.
# RT_VM_TIMEOUT (seconds, default 210) is the hard limit on the VM; the
# guest ends its checks 20 s before that (counted from its boot), so that a
# hang still ends with the logs.
# (The VM typically runs 30-60 s; the limit is for a host whose cores are
# taken by other work, where software emulation is 3-4 times slower.)
set -euo pipefail

manifest=$1
work=$2
cache=$work/cache
timeout_s=${RT_VM_TIMEOUT:-210}

say() { echo "vm_devices: $*"; }
skip() { say "SKIP: $*"; exit 77; }
die() { say "FAIL: $*"; exit 1; }
now() { date +%s.%N; }
elapsed() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }

t_start=$(now)

# ----------------------------------------------------------------- QEMU
qemu=$(command -v qemu-system-x86_64 || true)
[ -n "$qemu" ] || skip "qemu-system-x86_64 is not installed (scripts/install-deps --tests installs qemu-system-x86)"
"$qemu" -version >/dev/null 2>&1 || skip "qemu-system-x86_64 does not run here"
arch=$(dpkg --print-architecture 2>/dev/null || uname -m)
case $arch in amd64 | x86_64) ;; *) skip "the guest runs this host's binaries on an amd64 kernel: not on $arch" ;; esac
for tool in busybox cpio gzip objcopy readelf xz dpkg-deb apt-get apt-cache ldd timeout flock; do
	command -v "$tool" >/dev/null || die "$tool is missing (run scripts/install-deps --tests)"
done
bb=$(command -v busybox)

mkdir -p "$cache"
exec 9>"$cache/.lock"
flock 9 # one fetch at a time per cache (two ctest runs in one build tree)

# ------------------------------------------------------------- packages
apt_updated=0
apt_update() {
	[ "$apt_updated" = 1 ] && return 0
	apt_updated=1
	say "refreshing the package lists (apt-get update)"
	apt-get update -qq >/dev/null 2>&1 || true
}

# download PKG[=VERSION] into DIR; prints the .deb's path
download() {
	local spec=$1 dir=$2
	rm -rf "$dir" && mkdir -p "$dir"
	(cd "$dir" && apt-get download -q -o APT::Sandbox::User=root "$spec" >/dev/null 2>"$dir/err") || {
		cat "$dir/err" >&2
		return 1
	}
	ls "$dir"/*.deb
}

kernel_package() {
	apt-cache depends linux-image-amd64 2>/dev/null |
		awk '$1 ~ /Depends:$/ && $2 ~ /^linux-image-[0-9]/ { print $2; exit }'
}

# fetch_kernel: the current kernel package unpacked in $cache (kdir)
fetch_kernel() {
	local deb
	kpkg=$(kernel_package)
	[ -n "$kpkg" ] || return 1
	kver=$(apt-cache policy "$kpkg" 2>/dev/null | awk '/Candidate:/ { print $2; exit }')
	[ -n "$kver" ] && [ "$kver" != "(none)" ] || return 1
	kdir=$cache/kernel/$kpkg=$kver
	[ -f "$kdir/.done" ] && return 0
	say "fetching $kpkg $kver (not installed: unpacked into $cache)"
	deb=$(download "$kpkg=$kver" "$cache/dl") || return 1
	rm -rf "$cache/kernel" && mkdir -p "$kdir.tmp"
	# only the kernel and the modules the test can need (decompressing the
	# package is most of the cost; ~24 MB are written)
	dpkg-deb --fsys-tarfile "$deb" |
		tar -x -C "$kdir.tmp" --wildcards \
			'*/boot/vmlinuz-*' '*/modules/*/kernel/drivers/hid/*' \
			'*/modules/*/kernel/drivers/usb/*' '*/modules/*/kernel/fs/configfs/*' ||
		die "unpacking $deb failed"
	rm -rf "$cache/dl"
	touch "$kdir.tmp/.done" && mv "$kdir.tmp" "$kdir"
}

t_fetch=$(now)
kdir=""
# stale package lists name a kernel the archive no longer has: update, retry
if ! fetch_kernel && ! { apt_update && fetch_kernel; }; then
	# no package lists and no network: a kernel fetched earlier will do
	kdir=$(find "$cache/kernel" -mindepth 1 -maxdepth 1 -type d 2>/dev/null | head -1 || true)
	[ -n "$kdir" ] && [ -f "$kdir/.done" ] ||
		die "cannot fetch the kernel (linux-image-amd64's dependency, apt-get download)"
	say "warning: cannot fetch the current kernel; using the one fetched before, $kdir"
fi
vmlinuz=$(ls "$kdir"/boot/vmlinuz-* | head -1)
abi=${vmlinuz##*/vmlinuz-}
# Boot the uncompressed kernel through its PVH entry point when it has one
# (Debian's does): under TCG that saves the bzImage's real-mode setup and
# its decompression, ~8 s of a ~14 s boot. Made once per kernel.
kernel=$vmlinuz
if [ ! -e "$kdir/vmlinux.pvh" ] && [ ! -e "$kdir/vmlinux.none" ]; then
	for magic in '\xfd7zXZ\x00:xz' '\x28\xb5\x2f\xfd:zstd' '\x1f\x8b\x08\x00:gzip'; do
		off=$(LC_ALL=C grep -obUaP "${magic%:*}" "$vmlinuz" 2>/dev/null | head -1 | cut -d: -f1 || true)
		[ -n "$off" ] || continue
		tail -c +$((off + 1)) "$vmlinuz" | ${magic#*:} -dc >"$kdir/vmlinux.tmp" 2>/dev/null || true
		# PVH: the Xen ELF note XEN_ELFNOTE_PHYS32_ENTRY (18)
		if readelf -n "$kdir/vmlinux.tmp" 2>/dev/null | grep -q 'Unknown note type: (0x00000012)'; then
			mv "$kdir/vmlinux.tmp" "$kdir/vmlinux.pvh"
			break
		fi
	done
	rm -f "$kdir/vmlinux.tmp"
	[ -e "$kdir/vmlinux.pvh" ] || touch "$kdir/vmlinux.none"
fi
[ -e "$kdir/vmlinux.pvh" ] && kernel=$kdir/vmlinux.pvh
moddir=""
for d in "$kdir"/lib/modules/"$abi" "$kdir"/usr/lib/modules/"$abi"; do
	[ -d "$d" ] && moddir=$d && break
done
[ -n "$moddir" ] || die "no modules for $abi in $kdir"

uver=$(dpkg-query -W -f='${Version}' libudev1 2>/dev/null || true)
udir=$cache/udev/${uver:-any}
if [ ! -f "$udir/.done" ]; then
	say "fetching udev ${uver:-(candidate)} (not installed)"
	deb=$(download "udev${uver:+=$uver}" "$cache/dl") ||
		{ apt_update; deb=$(download udev "$cache/dl"); } ||
		die "apt-get download udev failed"
	rm -rf "$cache/udev" && mkdir -p "$udir.tmp"
	dpkg-deb --fsys-tarfile "$deb" | tar -x -C "$udir.tmp" --wildcards '*bin/udevadm' ||
		die "unpacking $deb failed"
	rm -rf "$cache/dl"
	touch "$udir.tmp/.done" && mv "$udir.tmp" "$udir"
fi
udevadm=$(find "$udir" -path '*bin/udevadm' -type f | head -1)
[ -n "$udevadm" ] || die "no udevadm in the udev package"
d_fetch=$(elapsed "$t_fetch")

# ------------------------------------------------------------ initramfs
t_initrd=$(now)
root=$work/root
rm -rf "$root"
mkdir -p "$root"/usr/bin "$root"/usr/sbin "$root"/usr/lib/x86_64-linux-gnu "$root"/usr/lib64 \
	"$root"/opt/rt/bin "$root"/opt/rt/data "$root"/modules "$root"/etc \
	"$root"/proc "$root"/sys "$root"/dev "$root"/run "$root"/tmp "$root"/var
# merged /usr, as Debian 12 lays it out (ldd prints /lib/... paths)
for d in bin sbin lib lib64; do ln -s usr/$d "$root/$d"; done

declare -A copied=()
# copy_libs FILE: the shared libraries FILE needs (ldd), at the same paths
copy_libs() {
	local f=$1 lib
	ldd "$f" >"$work/ldd.out" 2>&1 || return 0 # static
	if grep -q 'not found' "$work/ldd.out"; then
		cat "$work/ldd.out" >&2
		die "$f needs a library this host does not have"
	fi
	for lib in $(awk '/=>/ { print $3 } !/=>/ && $1 ~ /^\// { print $1 }' "$work/ldd.out"); do
		[ -n "${copied[$lib]:-}" ] && continue
		copied[$lib]=1
		mkdir -p "$root$(dirname "$lib")"
		cp -L "$lib" "$root$lib"
	done
}
install_file() { # SRC DEST
	mkdir -p "$root$(dirname "$2")"
	cp -L "$1" "$root$2"
}

install_file "$bb" /usr/bin/busybox
copy_libs "$bb"
install_file "$udevadm" /usr/bin/udevadm
copy_libs "$udevadm"
mkdir -p "$root"/usr/lib/systemd "$root"/etc/udev/rules.d "$root"/usr/lib/udev/rules.d
ln -s ../../bin/udevadm "$root"/usr/lib/systemd/systemd-udevd
# hidapi's libusb backend converts USB strings with iconv (gconv modules)
gconv=$(dirname "$(find /usr/lib/x86_64-linux-gnu/gconv -name gconv-modules.cache | head -1)")
[ -d "$gconv" ] || die "no glibc gconv modules on this host"
for f in gconv-modules.cache UTF-16.so; do
	install_file "$gconv/$f" "$gconv/$f"
	copy_libs "$gconv/$f"
done
printf 'root:x:0:0:root:/root:/bin/sh\n' >"$root"/etc/passwd
printf 'root:x:0:\nretargetd:x:990:\n' >"$root"/etc/group
printf 'passwd: files\ngroup: files\n' >"$root"/etc/nsswitch.conf

guest=""
: >"$root"/opt/rt/env
while read -r kind a b; do
	case $kind in
	'' | '#'*) ;;
	guest) guest=$a ;;
	bin)
		[ -x "$a" ] || die "$a is not built (cmake --build first)"
		install_file "$a" "/opt/rt/bin/$(basename "$a")"
		copy_libs "$a"
		;;
	file) install_file "$a" "$b" ;;
	env) printf '%s\n' "$a" >>"$root"/opt/rt/env ;;
	*) die "manifest: unknown entry '$kind'" ;;
	esac
done <"$manifest"
[ -n "$guest" ] || die "manifest names no guest scripts"
echo "RT_GUEST_TIMEOUT=$((timeout_s - 20))" >>"$root"/opt/rt/env
# the sanitizers' options, as the host's ctest run has them
# (and RT_VM_ONLY: a guest script to run instead of checks.sh, to debug)
for v in ASAN_OPTIONS UBSAN_OPTIONS LSAN_OPTIONS RT_VM_ONLY; do
	[ -n "${!v:-}" ] && printf "%s='%s'\n" "$v" "${!v}" >>"$root"/opt/rt/env
done
install_file "$guest/init" /init
chmod 755 "$root"/init
for f in "$guest"/*.sh; do install_file "$f" "/opt/rt/$(basename "$f")"; done

# modules, with their dependencies first (read from each .modinfo: the
# package has no modules.dep), in load order
declare -A modpath=() loaded=()
while IFS= read -r f; do
	n=$(basename "$f")
	n=${n%%.ko*}
	modpath[${n//-/_}]=$f
done < <(find "$moddir" -name '*.ko*')
: >"$root"/modules/load
add_module() { # NAME [PARAMS]
	local n=${1//-/_} f dep deps
	[ -n "${loaded[$n]:-}" ] && return 0
	f=${modpath[$n]:-}
	[ -n "$f" ] || die "kernel module $1 not found in $abi"
	case $f in
	*.ko) cp "$f" "$root/modules/$n.ko" ;;
	*.ko.xz) xz -dc "$f" >"$root/modules/$n.ko" ;;
	*.ko.zst) zstd -qdc "$f" >"$root/modules/$n.ko" ;;
	*.ko.gz) gzip -dc "$f" >"$root/modules/$n.ko" ;;
	*) die "module $f: unknown compression" ;;
	esac
	deps=$(objcopy -O binary --only-section=.modinfo "$root/modules/$n.ko" /dev/stdout |
		tr '\0' '\n' | sed -n 's/^depends=//p' | tr ',' ' ')
	for dep in $deps; do add_module "$dep"; done
	loaded[$n]=1
	shift
	echo "$n $*" >>"$root"/modules/load
}
add_module configfs
add_module hid
add_module hid_generic
add_module uhid
add_module usbcore
add_module usbhid
add_module dummy_hcd num=3 # UDCs for the f_hid gadget and two FunctionFS ones
add_module libcomposite
add_module usb_f_hid
add_module usb_f_fs

initrd=$work/initrd.gz
(cd "$root" && find . | LC_ALL=C sort | cpio -o -H newc --quiet | gzip -1) >"$initrd"
d_initrd=$(elapsed "$t_initrd")

# ------------------------------------------------------------------ boot
t_boot=$(now)
glog=$work/guest.log
say "booting $abi ($(basename "$kernel")) in QEMU (TCG, hard limit ${timeout_s}s); guest log: $glog"
set +e
timeout -k 5 "$timeout_s" "$qemu" -nodefaults -display none -no-reboot \
	-machine pc -cpu qemu64 -m 512 -smp 1 -serial stdio \
	-kernel "$kernel" -initrd "$initrd" \
	-append "console=ttyS0 panic=-1 quiet loglevel=4 rdinit=/init" \
	</dev/null >"$glog" 2>&1
qrc=$?
set -e
d_boot=$(elapsed "$t_boot")
tr -d '\r' <"$glog" >"$glog.txt" && mv "$glog.txt" "$glog"

grep '^CHECK ' "$glog" | sed 's/^/  /' || true
pass=$(grep -c '^CHECK [^ ]* PASS' "$glog" || true)
fail=$(grep -c '^CHECK [^ ]* FAIL' "$glog" || true)
problem=""
if [ "$qrc" = 124 ] || [ "$qrc" = 137 ]; then
	problem="the VM was killed after ${timeout_s}s"
elif ! grep -q '^VM-DONE' "$glog"; then
	problem="the guest stopped before the end of the checks (QEMU exit status $qrc)"
elif [ "$pass" = 0 ]; then
	problem="no check ran"
fi
if [ -n "$problem" ] || [ "$fail" != 0 ]; then
	say "guest log (last 150 lines of $glog):"
	tail -n 150 "$glog" | sed 's/^/  | /'
fi
[ -n "$problem" ] && { say "$problem"; fail=$((fail + 1)); }
say "times: fetch ${d_fetch}s, initramfs ${d_initrd}s ($(du -k "$initrd" | cut -f1) KiB), VM ${d_boot}s, total $(elapsed "$t_start")s"
echo "$pass passed, $fail failed"
[ "$fail" = 0 ]
