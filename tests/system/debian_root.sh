# Sourced by the system tests (bash) that need a Debian 12 root: one cached
# debootstrap per package list, shared by every run and every test, and
# writable overlays of it. The sourcing script defines skip (exit 77), ok,
# and tmp (its scratch directory), and mounts=() (what its cleanup unmounts,
# last first).
#
# The cache: $RD_TEST_CACHE (default ${XDG_CACHE_HOME:-/var/cache}/retargetd-tests),
# one directory per key (CACHE_VERSION and the --include list; bump
# CACHE_VERSION or delete the directory to refresh it). A root not used for
# 7 days is removed when another is made (a package list changed); the
# roots in use (system_boot's, system_deb_apt's) stay.

RD_ROOT_CACHE_VERSION=1

# debian_root INCLUDE [SETUP]: sets base to the cached minbase bookworm
# root with the packages INCLUDE (comma-separated, may be empty), making it
# first if need be (debootstrap; SETUP DIR, a function, then runs on the
# new root before it is marked complete). Skips (77) when no Debian mirror
# can be reached to make it.
debian_root() {
	local include=$1 setup=${2:-} cache_root key mirror t old
	cache_root=${RD_TEST_CACHE:-${XDG_CACHE_HOME:-/var/cache}/retargetd-tests}
	key=bookworm-v$RD_ROOT_CACHE_VERSION-$(printf '%s' "$include" | sha256sum | cut -c1-12)
	base=$cache_root/$key
	mkdir -p "$cache_root" || skip "cannot create the cache $cache_root"
	exec 9>"$cache_root/.lock"
	flock 9 # one debootstrap at a time, by any run
	if [ -f "$base/.complete" ]; then
		ok "cached Debian 12 root $key${include:+ (with $include)}"
	else
		mirror=$(sed -n 's/^URIs: *//p' /etc/apt/sources.list.d/debian.sources 2>/dev/null | head -1)
		[ -n "$mirror" ] || mirror=http://deb.debian.org/debian
		rm -rf "$base.new"
		t=$SECONDS
		if ! timeout 1200 debootstrap --variant=minbase ${include:+--include="$include"} bookworm \
			"$base.new" "$mirror" >"$tmp/debootstrap.log" 2>&1; then
			tail -5 "$tmp/debootstrap.log"
			rm -rf "$base.new"
			flock -u 9
			skip "debootstrap could not fetch bookworm from $mirror"
		fi
		[ -z "$setup" ] || "$setup" "$base.new"
		chroot "$base.new" apt-get clean >/dev/null 2>&1
		echo "$include" >"$base.new/.complete"
		for old in "$cache_root"/bookworm-v*; do
			[ -d "$old" ] && [ "$old" != "$base.new" ] &&
				[ -z "$(find "$old.used" "$old/.complete" -mtime -7 2>/dev/null)" ] && rm -rf "$old" "$old.used"
		done
		mv "$base.new" "$base"
		ok "made the Debian 12 root $key in $((SECONDS - t)) s"
	fi
	touch "$base.used" # used now (the age the clean-up above reads)
	flock -u 9
}

# overlay NAME: a writable view of the cached root at $tmp/NAME/root (the
# cache is its lower layer and never written)
overlay() {
	local d=$tmp/$1
	mkdir -p "$d/upper" "$d/work" "$d/root"
	if mount -t overlay overlay -o "lowerdir=$base,upperdir=$d/upper,workdir=$d/work" "$d/root" 2>/dev/null; then
		mounts+=("$d/root")
	else
		cp -a "$base/." "$d/root/" # no overlayfs here: a copy
	fi
}

# unmount_all: what overlay (and the caller) mounted, last first; then 0
# when nothing is left mounted under $tmp (so it may be removed)
unmount_all() {
	local i
	for ((i = ${#mounts[@]} - 1; i >= 0; i--)); do
		umount "${mounts[$i]}" 2>/dev/null || umount -l "${mounts[$i]}" 2>/dev/null
	done
	mounts=()
	! awk -v t="$tmp/" 'index($2, t) == 1 { found = 1 } END { exit !found }' /proc/self/mounts
}
