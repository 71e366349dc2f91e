/* The receive -> solve -> publish path allocates nothing: the daemon runs
 * under an LD_PRELOAD shim counting malloc/calloc/realloc, once streaming
 * 241 frames to a subscriber and once 723 (the take three times), each
 * with one announcement and one subscription, of positions and of a
 * simulated suit's distances (with anchors, noise and dropouts), with VMC
 * out on (--vmc-out to a socket of ours: the bundles are counted); the two
 * counts must be equal. */
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>

#include "rdt.h"

static long run(const char *exe, const char *bvh, int frames)
{
	/* a Marionette: a socket that takes the VMC bundles */
	int mfd = socket(AF_INET, SOCK_DGRAM | SOCK_NONBLOCK, 0);
	struct sockaddr_in ma = {.sin_family = AF_INET, .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
	socklen_t ml = sizeof ma;
	if (mfd < 0 || bind(mfd, (struct sockaddr *)&ma, sizeof ma) ||
	    getsockname(mfd, (struct sockaddr *)&ma, &ml))
		return -1;
	char vmc[64];
	snprintf(vmc, sizeof vmc, "127.0.0.1:%d", ntohs(ma.sin_port));
	const char *args[] = {"--vmc-out", vmc, NULL};
	rdt_daemon d;
	if (rdt_daemon_start(&d, exe, args))
		return -1;
	rdt_sub u;
	rdt_sub_open(&u, d.port, NULL, 0, 0);
	rdt_sub_pump(&u, 100);
	rdt_sender s;
	if (rdt_sender_open(&s, bvh, "actor", d.port))
		return -1;
	rdt_sender_announce(&s);
	static rdt_sender sd;
	static rt_suit suit;
	rt_err err;
	if (rdt_sender_open(&sd, bvh, "suit", d.port) ||
	    rt_suit_layout(&suit, &sd.bvh.skel, "default", &err) ||
	    rt_suit_anchors(&suit, "default", 1 / 0.056444, &err))
		return -1;
	rdt_sender_suit_anchors(&sd, &suit);
	rt_suit_rng g;
	rt_suit_rng_seed(&g, 1);
	rdt_sub_pump(&u, 50);
	for (int f = 0; f < frames; f++) {
		int k = 1 + f % (s.bvh.nframes - 1);
		rdt_sender_frame(&s, k, (uint64_t)f, rdt_now_ns(), NULL, NULL);
		rdt_sender_suit(&sd, &suit, k, 0.005 / 0.056444, 0.1, &g, (uint64_t)f, NULL, NULL);
		rdt_sub_pump(&u, 2);
	}
	rdt_sub_pump(&u, 200);
	rdt_sstream *st = rdt_sub_stream(&u, "actor"), *sst = rdt_sub_stream(&u, "suit");
	rdt_note("%d frames sent, %ld poses received, %ld of the suit", frames, st ? st->poses : 0,
	         sst ? sst->poses : 0);
	/* the point is the path being used, not every frame (a loaded
	 * machine may overrun some) */
	RDT_CHECK(st && st->poses >= frames / 2, "poses %ld", st ? st->poses : 0);
	RDT_CHECK(sst && sst->poses >= frames / 2, "suit poses %ld", sst ? sst->poses : 0);
	long bundles = 0;
	char b[65536];
	while (recv(mfd, b, sizeof b, 0) > 0)
		bundles++;
	close(mfd);
	rdt_note("%ld VMC bundles received", bundles);
	RDT_CHECK(bundles > 0, "VMC out sent nothing");
	rdt_sender_close(&s);
	rdt_sender_close(&sd);
	rdt_sub_close(&u, 1);
	/* the count is written at exit, to the log rdt_daemon_stop removes:
	 * read it first by keeping a copy */
	char keep[200];
	snprintf(keep, sizeof keep, "%s.keep", d.log);
	kill(d.pid, SIGTERM);
	int st_;
	waitpid(d.pid, &st_, 0);
	d.pid = 0;
	rename(d.log, keep);
	rdt_daemon_stop(&d);
	FILE *f = fopen(keep, "r");
	long n = -1;
	char line[512];
	while (f && fgets(line, sizeof line, f))
		if (!strncmp(line, "ALLOCS ", 7))
			n = atol(line + 7);
	if (f)
		fclose(f);
	unlink(keep);
	return n;
}

int main(int argc, char **argv)
{
	if (argc < 5) {
		fprintf(stderr, "usage: %s RETARGETD DATA_DIR RETARGETCTL PRELOAD.so\n", argv[0]);
		return 2;
	}
	char bvh[1024], env[1100];
	snprintf(bvh, sizeof bvh, "%s/cmu-mb_13_29-short.bvh", argv[2]);
	snprintf(env, sizeof env, "LD_PRELOAD=%s", argv[4]);
	rdt_daemon_env = env;
	long a = run(argv[1], bvh, 241), b = run(argv[1], bvh, 723);
	rdt_note("allocations: %ld with 241 frames, %ld with 723", a, b);
	RDT_CHECK(a > 0 && b > 0, "no count (the shim did not load?)");
	RDT_CHECK(a == b, "%ld allocations more for 482 more frames", b - a);
	return rdt_failures ? 1 : 0;
}
