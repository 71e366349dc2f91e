/* vm-ctl: the daemon's counters for the guest checks, without a process
 * start per look (retargetctl does the same for people; this one polls).
 *
 *   vm-ctl SOCKET get KEY...              each KEY's value, one a line ("-": none)
 *   vm-ctl SOCKET wait KEY MIN SECONDS    until KEY >= MIN (polling every 100 ms)
 *
 * KEY is a name of `retargetctl counters` (device.NAME.connects,
 * stream.NAME.poses_sent, devices.banned, ...). The protocol is the
 * control socket's: connect, write "counters\n", read until it closes.
 * Built without the sanitizers even in a sanitized build: started dozens of
 * times per run, and a sanitized process start costs ~1 s under QEMU's
 * software emulation.
 */
#include <errno.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <time.h>
#include <unistd.h>

static char buf[1 << 20];

/* the counters into buf; 0 or -1 */
static int fetch(const char *path)
{
	struct sockaddr_un sa = {.sun_family = AF_UNIX};
	if (strlen(path) >= sizeof sa.sun_path)
		return -1;
	strcpy(sa.sun_path, path);
	int fd = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
	if (fd < 0)
		return -1;
	if (connect(fd, (struct sockaddr *)&sa, sizeof sa) || write(fd, "counters\n", 9) != 9) {
		close(fd);
		return -1;
	}
	size_t n = 0;
	for (;;) {
		struct pollfd p = {.fd = fd, .events = POLLIN};
		if (poll(&p, 1, 3000) <= 0)
			break;
		ssize_t k = read(fd, buf + n, sizeof buf - 1 - n);
		if (k < 0 && errno == EINTR)
			continue;
		if (k <= 0)
			break;
		n += (size_t)k;
	}
	close(fd);
	buf[n] = 0;
	return n ? 0 : -1;
}

/* the value of key in buf, or NULL */
static const char *value(const char *key, char *out, size_t cap)
{
	size_t kl = strlen(key);
	for (const char *l = buf; *l; l = strchr(l, '\n') ? strchr(l, '\n') + 1 : l + strlen(l)) {
		if (!strncmp(l, key, kl) && l[kl] == ' ') {
			const char *v = l + kl + 1;
			size_t vl = strcspn(v, "\n");
			snprintf(out, cap, "%.*s", (int)(vl < cap ? vl : cap - 1), v);
			return out;
		}
	}
	return NULL;
}

static double now_s(void)
{
	struct timespec t;
	clock_gettime(CLOCK_MONOTONIC, &t);
	return (double)t.tv_sec + t.tv_nsec * 1e-9;
}

int main(int argc, char **argv)
{
	char v[256];
	if (argc >= 4 && !strcmp(argv[2], "get")) {
		int rc = fetch(argv[1]) ? 1 : 0;
		for (int i = 3; i < argc; i++) {
			const char *x = rc ? NULL : value(argv[i], v, sizeof v);
			printf("%s\n", x ? x : "-");
		}
		return rc;
	}
	if (argc == 6 && !strcmp(argv[2], "wait")) {
		long min = atol(argv[4]);
		double end = now_s() + atof(argv[5]);
		const char *x = NULL;
		for (;;) {
			x = fetch(argv[1]) ? NULL : value(argv[3], v, sizeof v);
			if (x && atol(x) >= min)
				return 0;
			if (now_s() > end)
				break;
			usleep(100000);
		}
		printf("%s is %s, not >= %ld, after %s s\n", argv[3], x ? x : "missing", min, argv[5]);
		return 1;
	}
	fprintf(stderr, "usage: vm-ctl SOCKET get KEY... | vm-ctl SOCKET wait KEY MIN SECONDS\n");
	return 2;
}
