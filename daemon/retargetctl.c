/* retargetctl: ask a running retargetd what it is doing.
 *
 *   retargetctl [--control PATH] status | counters | reload
 *
 * "status" is for people: per stream frames in/out, drops by reason,
 * deadline misses, solve time and receive->publish latency percentiles,
 * and the subscribers with what they get. "counters" prints the same
 * figures as "name value" lines, for scripts. "reload" has the daemon
 * re-read its configuration and waits for the verdict (the unit's
 * ExecReload=).
 * Exit status: 0 ok, 2 bad usage, 1 daemon not reachable, 3 reload refused.
 */
#include <errno.h>
#include <getopt.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#ifndef RD_DEFAULT_CONTROL
#define RD_DEFAULT_CONTROL "/run/retargetd/control"
#endif
/* the operators' group: the control socket's group under the unit */
#ifndef RD_GROUP
#define RD_GROUP "retargetd"
#endif

static const char usage_text[] =
	"Usage: retargetctl [--control PATH] COMMAND\n"
	"\n"
	"Commands:\n"
	"  status     streams (frames in/out, drops by reason, deadline misses, solve\n"
	"             time and receive->publish latency p50/p99) and subscribers\n"
	"  counters   the same figures as 'name value' lines, for scripts\n"
	"  reload     re-read the configuration (as SIGHUP) and wait for the verdict:\n"
	"             exit 3 when the daemon refused it and kept the old one\n"
	"\n"
	"  -c, --control PATH  the daemon's control socket (default " RD_DEFAULT_CONTROL ")\n"
	"  -h, --help          this help\n"
	"  -V, --version       print the version\n"
	"\n"
	"Root and the members of group " RD_GROUP " may use the daemon's socket.\n"
	"Exit status: 0 ok, 2 bad usage, 1 the daemon could not be reached,\n"
	"3 reload refused (the daemon runs on with its previous configuration).\n";

/* Why connect() failed, in words an operator can act on. */
static void cannot_reach(const char *path, int e)
{
	if (e == EACCES || e == EPERM)
		fprintf(stderr,
			"retargetctl: %s: permission denied: only root and the members of group "
			"'%s' may use retargetd's control socket\n"
			"  (add yourself: sudo usermod -aG %s \"$USER\", then log in again)\n",
			path, RD_GROUP, RD_GROUP);
	else if (e == ENOENT || e == ECONNREFUSED)
		fprintf(stderr,
			"retargetctl: cannot reach retargetd at %s: %s\n"
			"  (is it running? systemctl status retargetd)\n",
			path, strerror(e));
	else
		fprintf(stderr, "retargetctl: cannot reach retargetd at %s: %s\n", path, strerror(e));
}

int main(int argc, char **argv)
{
	static const struct option lo[] = {
		{"control", required_argument, 0, 'c'},
		{"help", no_argument, 0, 'h'},
		{"version", no_argument, 0, 'V'},
		{0, 0, 0, 0},
	};
	const char *path = RD_DEFAULT_CONTROL;
	int o;
	opterr = 0;
	while ((o = getopt_long(argc, argv, ":c:hV", lo, NULL)) != -1) {
		switch (o) {
		case 'c': path = optarg; break;
		case 'h': fputs(usage_text, stdout); return 0;
		case 'V': printf("retargetctl (retargetd) %s\n", RD_VERSION); return 0;
		case ':':
			fprintf(stderr, "retargetctl: option '%s' needs an argument\n", argv[optind - 1]);
			return 2;
		default:
			fprintf(stderr, "retargetctl: unknown option '%s'\nTry 'retargetctl --help'.\n",
				argv[optind - 1]);
			return 2;
		}
	}
	if (optind + 1 != argc || (strcmp(argv[optind], "status") && strcmp(argv[optind], "counters") &&
				   strcmp(argv[optind], "reload"))) {
		fprintf(stderr, "retargetctl: expected one command, status, counters or reload\n"
				"Try 'retargetctl --help'.\n");
		return 2;
	}
	int reload = !strcmp(argv[optind], "reload");
	struct sockaddr_un sa;
	memset(&sa, 0, sizeof sa);
	sa.sun_family = AF_UNIX;
	if (strlen(path) >= sizeof sa.sun_path) {
		fprintf(stderr, "retargetctl: %s: path too long\n", path);
		return 2;
	}
	strcpy(sa.sun_path, path);
	int fd = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
	if (fd < 0 || connect(fd, (struct sockaddr *)&sa, sizeof sa)) {
		cannot_reach(path, errno);
		return 1;
	}
	char cmd[32];
	int n = snprintf(cmd, sizeof cmd, "%s\n", argv[optind]);
	if (write(fd, cmd, (size_t)n) != n) {
		fprintf(stderr, "retargetctl: %s: %s\n", path, strerror(errno));
		return 1;
	}
	char buf[8192];
	size_t total = 0;
	/* a reload reads the configuration and its profiles' files first */
	int wait_s = reload ? 30 : 3;
	int refused = 0;
	for (;;) {
		struct pollfd p = {.fd = fd, .events = POLLIN};
		int r = poll(&p, 1, wait_s * 1000);
		if (r == 0) {
			fprintf(stderr, "retargetctl: %s: no answer within %d s\n", path, wait_s);
			return 1;
		}
		ssize_t k = read(fd, buf, sizeof buf);
		if (k < 0) {
			if (errno == EINTR)
				continue;
			fprintf(stderr, "retargetctl: %s: %s\n", path, strerror(errno));
			return 1;
		}
		if (k == 0)
			break;
		if (!total && reload && (size_t)k >= 6 && !memcmp(buf, "error:", 6))
			refused = 1;
		fwrite(buf, 1, (size_t)k, refused ? stderr : stdout);
		total += (size_t)k;
	}
	close(fd);
	if (!total) {
		fprintf(stderr, "retargetctl: %s: the daemon closed the connection without an answer\n",
			path);
		return 1;
	}
	return refused ? 3 : 0;
}
