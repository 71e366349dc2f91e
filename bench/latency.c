/* retargetd-latency: end-to-end latency of a running retargetd on
 * loopback, for N actors streaming at R Hz.
 *
 *   retargetd-latency --to HOST:PORT --bvh TAKE.bvh [--actors N] [--rate HZ]
 *                     [--seconds S] [--warmup S] [--content rot|pos|both]
 *                     [--sync] [--control PATH] [--prefix NAME]
 *
 * Each actor is its own UDP socket (as separate capture devices would be)
 * replaying the take's FK positions back and forth, as stream PREFIX000,
 * PREFIX001, ... (default "actor"); actors are spread evenly
 * over the frame period (--sync: all at the same instant, the worst case).
 * One subscriber receives every stream. Latency is send -> receipt of the
 * complete pose, both on this host's CLOCK_MONOTONIC (capture_ns is the
 * send time). Frames sent during --warmup (cold starts) are not measured;
 * "dropped" is frames sent in the measured window whose pose never came.
 * With --control, the daemon's own counters (overruns, deadline misses,
 * receive->publish p99) are read at the end.
 *
 * Self-contained on rtw_* (proto/), like the integration tests: it needs
 * nothing but the daemon.
 */
#include <arpa/inet.h>
#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <time.h>
#include <unistd.h>

#include "rt_bvh.h"
#include "rt_math.h"
#include "rt_wire.h"

#define MAX_ACTORS 256
#define MAX_SEQ (1 << 20)

typedef struct actor {
	int fd;
	char name[48];
	uint64_t session;
	uint64_t seq;
	int64_t next_ns;
	uint64_t first_measured, last_sent; /* sequence window measured */
	int measuring;
	unsigned char *got; /* by sequence */
	long received;
} actor;

static int64_t now_ns(void)
{
	struct timespec t;
	clock_gettime(CLOCK_MONOTONIC, &t);
	return (int64_t)t.tv_sec * 1000000000 + t.tv_nsec;
}

static struct sockaddr_in daemon_addr;
static rt_bvh take;
static int nann;
static char names[RTW_MAX_JOINTS][RTW_MAX_NAME + 1];
static int parents[RTW_MAX_JOINTS];
static float offsets[RTW_MAX_JOINTS][3];
static uint32_t skel_hash;
static float (*frames)[RTW_MAX_JOINTS][3];

/* -0 travels as +0 (proto3 omits zero fields): hash what arrives */
static float wire_float(double v)
{
	float f = (float)v;
	return f == 0 ? 0.0f : f;
}

static void load_take(const char *path)
{
	rt_err err;
	if (rt_bvh_load(path, &take, &err)) {
		fprintf(stderr, "retargetd-latency: %s\n", err.msg);
		exit(2);
	}
	const rt_skeleton *k = &take.skel;
	int endj[RT_MAX_JOINTS];
	for (int j = 0; j < k->njoints; j++, nann++) {
		snprintf(names[nann], sizeof names[nann], "%s", k->joints[j].name);
		parents[nann] = k->joints[j].parent;
		for (int i = 0; i < 3; i++)
			offsets[nann][i] = wire_float(k->joints[j].offset[i]);
	}
	for (int j = 0; j < k->njoints; j++) {
		endj[j] = -1;
		if (!k->joints[j].has_end || rt_v3norm(k->joints[j].end_offset) == 0)
			continue;
		endj[j] = nann;
		snprintf(names[nann], sizeof names[nann], "%s_end", k->joints[j].name);
		parents[nann] = j;
		for (int i = 0; i < 3; i++)
			offsets[nann][i] = wire_float(k->joints[j].end_offset[i]);
		nann++;
	}
	const char *np[RTW_MAX_JOINTS];
	for (int j = 0; j < nann; j++)
		np[j] = names[j];
	skel_hash = rtw_skeleton_hash(nann, np, parents, (const float(*)[3])offsets);
	frames = calloc((size_t)take.nframes, sizeof *frames);
	double p[RT_MAX_JOINTS][3], e[RT_MAX_JOINTS][3];
	for (int f = 0; f < take.nframes; f++) {
		rt_skel_fk(k, take.motion + (size_t)f * (size_t)k->nchannels, p, NULL, e);
		for (int j = 0; j < k->njoints; j++) {
			for (int i = 0; i < 3; i++)
				frames[f][j][i] = (float)p[j][i];
			if (endj[j] >= 0)
				for (int i = 0; i < 3; i++)
					frames[f][endj[j]][i] = (float)e[j][i];
		}
	}
}

static int sock(void)
{
	int fd = socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
	int big = 8 << 20;
	setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &big, sizeof big);
	setsockopt(fd, SOL_SOCKET, SO_SNDBUF, &big, sizeof big);
	if (fd < 0 || connect(fd, (struct sockaddr *)&daemon_addr, sizeof daemon_addr)) {
		perror("retargetd-latency: socket");
		exit(1);
	}
	return fd;
}

static int emit(void *ctx, const uint8_t *dg, size_t len)
{
	int fd = *(int *)ctx;
	if (send(fd, dg, len, 0) != (ssize_t)len && errno != ECONNREFUSED)
		return -1;
	return 0;
}

static void announce(actor *a)
{
	Retargetd__V1__Joint jv[RTW_MAX_JOINTS], *jp[RTW_MAX_JOINTS];
	for (int j = 0; j < nann; j++) {
		Retargetd__V1__Joint ji = RETARGETD__V1__JOINT__INIT;
		ji.name = names[j];
		ji.parent = parents[j];
		ji.ox = offsets[j][0];
		ji.oy = offsets[j][1];
		ji.oz = offsets[j][2];
		jv[j] = ji;
		jp[j] = &jv[j];
	}
	Retargetd__V1__Announce an = RETARGETD__V1__ANNOUNCE__INIT;
	an.stream = a->name;
	an.session = a->session;
	an.units = RETARGETD__V1__UNITS__UNITS_CMU;
	an.njoints = (uint32_t)nann;
	an.n_joints = (size_t)nann;
	an.joints = jp;
	an.skeleton_hash = skel_hash;
	an.frame_time = (float)take.frame_time;
	rtw_packet p;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_ANNOUNCE;
	p.announce = &an;
	rtw_split(&p, emit, &a->fd);
}

/* Frames 1 .. n-1 forwards then backwards, over and over: continuous
 * motion, as a live actor's. Looping the take as it is would jump back to
 * frame 0 (CMU's T-pose reference) every two seconds, and the solver's
 * cut handling (a cold re-solve, up to 1000 iterations) would dominate the
 * tail of the latency distribution with something no live stream does. */
static int frame_of(uint64_t seq)
{
	int n = take.nframes - 1; /* frames 1 .. n */
	if (n < 2)
		return 0;
	uint64_t k = seq % (uint64_t)(2 * (n - 1));
	return 1 + (int)(k < (uint64_t)n ? k : (uint64_t)(2 * (n - 1)) - k);
}

static void send_frame(actor *a, int64_t t)
{
	Retargetd__V1__Frame fr = RETARGETD__V1__FRAME__INIT;
	fr.stream = a->name;
	fr.session = a->session;
	fr.sequence = a->seq;
	fr.capture_ns = t;
	fr.njoints = (uint32_t)nann;
	fr.n_positions = (size_t)nann * 3;
	fr.positions = &frames[frame_of(a->seq)][0][0];
	fr.skeleton_hash = skel_hash;
	rtw_packet p;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_FRAME;
	p.frame = &fr;
	rtw_split(&p, emit, &a->fd);
	a->last_sent = a->seq++;
}

/* ------------------------------------------------------------ subscriber */

static int sub_fd;
static uint64_t cookie;
static unsigned content = 3;
static int64_t last_sub_ns;

static void subscribe(void)
{
	Retargetd__V1__Subscribe sb = RETARGETD__V1__SUBSCRIBE__INIT;
	sb.content = content;
	sb.cookie = cookie;
	sb.client_version = RTW_VERSION;
	static const uint8_t pad[RTW_SUBSCRIBE_MIN];
	rtw_packet p;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_SUBSCRIBE;
	p.subscribe = &sb;
	uint8_t buf[RTW_MAX_DATAGRAM];
	size_t n = rtw_encode(&p, buf, sizeof buf);
	sb.padding.len = n < RTW_SUBSCRIBE_MIN ? RTW_SUBSCRIBE_MIN - n : 0;
	sb.padding.data = (uint8_t *)pad;
	n = rtw_encode(&p, buf, sizeof buf);
	if (send(sub_fd, buf, n, 0) < 0 && errno != ECONNREFUSED)
		perror("retargetd-latency: subscribe");
	last_sub_ns = now_ns();
}

/* latency samples (us) of the measured window */
static double *lat;
static long nlat, lat_cap;
static actor actors[MAX_ACTORS];
static int nactors;
static rtw_asm *pose_asm; /* one per actor */
static rtw_arena arena;
static long poses_total, targets;

static const char *prefix = "actor";

static actor *actor_of(const char *stream)
{
	/* PREFIX NNN */
	size_t pl = strlen(prefix);
	if (strncmp(stream, prefix, pl))
		return NULL;
	int k = atoi(stream + pl);
	return k >= 0 && k < nactors ? &actors[k] : NULL;
}

static void receive(void)
{
	uint8_t buf[2048];
	for (;;) {
		ssize_t n = recv(sub_fd, buf, sizeof buf, MSG_DONTWAIT);
		if (n < 0)
			return;
		int64_t t = now_ns();
		rtw_packet *p;
		if (rtw_decode(&arena, buf, (size_t)n, &p) != RTW_OK)
			continue;
		if (p->body_case == RETARGETD__V1__PACKET__BODY_COOKIE) {
			cookie = p->cookie->cookie;
			subscribe();
		} else if (p->body_case == RETARGETD__V1__PACKET__BODY_TARGET) {
			targets++;
		} else if (p->body_case == RETARGETD__V1__PACKET__BODY_POSE) {
			actor *a = actor_of(p->pose->stream);
			if (!a)
				continue;
			rtw_asm *as = &pose_asm[a - actors];
			if (rtw_asm_add(as, p) != RTW_ASM_COMPLETE)
				continue;
			poses_total++;
			uint64_t q = as->sequence;
			if (q < MAX_SEQ && !a->got[q]) {
				a->got[q] = 1;
				a->received++;
				if (a->measuring && q >= a->first_measured) {
					if (nlat == lat_cap) {
						lat_cap = lat_cap ? 2 * lat_cap : 65536;
						lat = realloc(lat, sizeof *lat * (size_t)lat_cap);
					}
					lat[nlat++] = (double)(t - as->capture_ns) * 1e-3;
				}
			}
		}
	}
}

static int cmp(const void *x, const void *y)
{
	double a = *(const double *)x, b = *(const double *)y;
	return (a > b) - (a < b);
}

static double pct(double q)
{
	if (!nlat)
		return 0;
	long i = (long)ceil(q * (double)nlat) - 1;
	return lat[i < 0 ? 0 : i >= nlat ? nlat - 1 : i];
}

/* ------------------------------------------------------------ control */

static char *control(const char *path, const char *cmd)
{
	struct sockaddr_un sa = {.sun_family = AF_UNIX};
	if (strlen(path) >= sizeof sa.sun_path)
		return NULL;
	memcpy(sa.sun_path, path, strlen(path) + 1);
	int fd = socket(AF_UNIX, SOCK_STREAM, 0);
	if (fd < 0 || connect(fd, (struct sockaddr *)&sa, sizeof sa)) {
		if (fd >= 0)
			close(fd);
		return NULL;
	}
	if (write(fd, cmd, strlen(cmd)) < 0) {
		close(fd);
		return NULL;
	}
	size_t cap = 1 << 20, len = 0;
	char *b = malloc(cap);
	ssize_t k;
	while (len < cap - 1 && (k = read(fd, b + len, cap - 1 - len)) > 0)
		len += (size_t)k;
	b[len] = 0;
	close(fd);
	return b;
}

/* sum (or max) of stream.PREFIX*.KEY over this run's streams */
static double sum_counter(const char *text, const char *key, int max)
{
	double v = 0;
	size_t kl = strlen(key), pl = strlen(prefix);
	for (const char *l = text; l && *l;) {
		const char *nl = strchr(l, '\n');
		const char *sp = strchr(l, ' ');
		if (!strncmp(l, "stream.", 7) && !strncmp(l + 7, prefix, pl) && sp && (!nl || sp < nl) && (size_t)(sp - l) > kl &&
		    !strncmp(sp - kl, key, kl) && sp[-(long)kl - 1] == '.') {
			double x = strtod(sp + 1, NULL);
			v = max ? fmax(v, x) : v + x;
		}
		l = nl ? nl + 1 : NULL;
	}
	return v;
}

int main(int argc, char **argv)
{
	const char *to = "127.0.0.1:7650", *bvh = NULL, *ctl = NULL;
	double rate = 120, seconds = 10, warmup = 2;
	int sync = 0;
	nactors = 1;
	static const struct option lo[] = {
		{"to", required_argument, 0, 't'},     {"bvh", required_argument, 0, 'b'},
		{"actors", required_argument, 0, 'n'}, {"rate", required_argument, 0, 'r'},
		{"seconds", required_argument, 0, 's'}, {"warmup", required_argument, 0, 'w'},
		{"content", required_argument, 0, 'c'}, {"sync", no_argument, 0, 'S'},
		{"control", required_argument, 0, 'C'}, {"help", no_argument, 0, 'h'},
		{"prefix", required_argument, 0, 'p'},
		{0, 0, 0, 0},
	};
	int o;
	while ((o = getopt_long(argc, argv, "t:b:n:r:s:w:c:SC:hp:", lo, NULL)) != -1) {
		switch (o) {
		case 't': to = optarg; break;
		case 'b': bvh = optarg; break;
		case 'n': nactors = atoi(optarg); break;
		case 'r': rate = atof(optarg); break;
		case 's': seconds = atof(optarg); break;
		case 'w': warmup = atof(optarg); break;
		case 'c':
			content = !strcmp(optarg, "rot") ? 1 : !strcmp(optarg, "pos") ? 2 : 3;
			break;
		case 'S': sync = 1; break;
		case 'C': ctl = optarg; break;
		case 'p': prefix = optarg; break;
		default:
			fprintf(stderr, "usage: retargetd-latency --to HOST:PORT --bvh TAKE.bvh [--actors N] "
					"[--rate HZ] [--seconds S] [--warmup S] [--content rot|pos|both] "
					"[--sync] [--control PATH] [--prefix NAME]\n");
			return o == 'h' ? 0 : 2;
		}
	}
	if (!bvh || nactors < 1 || nactors > MAX_ACTORS || !(rate > 0) || !(seconds > 0)) {
		fprintf(stderr, "retargetd-latency: need --bvh, 1..%d actors, a rate and a duration\n",
			MAX_ACTORS);
		return 2;
	}
	char host[64] = "127.0.0.1";
	int port = 7650;
	const char *colon = strrchr(to, ':');
	if (colon) {
		snprintf(host, sizeof host, "%.*s", (int)(colon - to), to);
		port = atoi(colon + 1);
	}
	daemon_addr.sin_family = AF_INET;
	daemon_addr.sin_port = htons((uint16_t)port);
	if (inet_pton(AF_INET, host, &daemon_addr.sin_addr) != 1) {
		fprintf(stderr, "retargetd-latency: --to: IPv4 address expected\n");
		return 2;
	}
	load_take(bvh);
	pose_asm = calloc((size_t)nactors, sizeof *pose_asm);
	sub_fd = sock();
	subscribe();

	const int64_t period = (int64_t)(1e9 / rate);
	int64_t t0 = now_ns() + 50000000; /* time for the cookie round trip */
	for (int i = 0; i < nactors; i++) {
		actor *a = &actors[i];
		snprintf(a->name, sizeof a->name, "%.24s%03d", prefix, i);
		a->fd = sock();
		a->session = ((uint64_t)getpid() << 32) ^ ((uint64_t)i * 0x9e3779b97f4a7c15ull) ^ (uint64_t)t0;
		if (!a->session)
			a->session = 1;
		a->got = calloc(MAX_SEQ, 1);
		a->next_ns = t0 + (sync ? 0 : period * i / nactors);
		announce(a);
	}
	const int64_t measure_from = t0 + (int64_t)(warmup * 1e9);
	const int64_t end = measure_from + (int64_t)(seconds * 1e9);
	int64_t last_announce = now_ns();
	for (;;) {
		int64_t t = now_ns();
		if (t >= end)
			break;
		int64_t next = end;
		for (int i = 0; i < nactors; i++) {
			actor *a = &actors[i];
			if (t >= a->next_ns) {
				if (!a->measuring && t >= measure_from) {
					a->measuring = 1;
					a->first_measured = a->seq;
				}
				send_frame(a, now_ns());
				a->next_ns += period;
				if (a->next_ns < t) /* we fell behind: do not burst */
					a->next_ns = t + period;
			}
			if (a->next_ns < next)
				next = a->next_ns;
		}
		if (t - last_announce > 2000000000LL) {
			for (int i = 0; i < nactors; i++)
				announce(&actors[i]);
			last_announce = t;
		}
		if (cookie && t - last_sub_ns > 1000000000LL)
			subscribe();
		receive();
		int64_t wait = next - now_ns();
		if (wait > 0) {
			struct pollfd pf = {.fd = sub_fd, .events = POLLIN};
			struct timespec ts = {wait / 1000000000, wait % 1000000000};
			ppoll(&pf, 1, &ts, NULL);
		}
	}
	/* the last poses in flight */
	int64_t drain_end = now_ns() + 200000000;
	while (now_ns() < drain_end) {
		struct pollfd pf = {.fd = sub_fd, .events = POLLIN};
		struct timespec ts = {0, 10000000};
		ppoll(&pf, 1, &ts, NULL);
		receive();
	}

	long sent = 0, missing = 0;
	for (int i = 0; i < nactors; i++) {
		actor *a = &actors[i];
		if (!a->measuring)
			continue;
		for (uint64_t q = a->first_measured; q <= a->last_sent && q < MAX_SEQ; q++) {
			sent++;
			missing += !a->got[q];
		}
	}
	qsort(lat, (size_t)nlat, sizeof *lat, cmp);
	printf("actors %3d  rate %.0f Hz  %s  measured %.0f s: frames %ld, poses %ld, dropped %ld "
	       "(%.3f%%); send->receipt us p50 %.0f p99 %.0f max %.0f",
	       nactors, rate, sync ? "sync  " : "spread", seconds, sent, nlat, missing,
	       sent ? 100.0 * (double)missing / (double)sent : 0.0, pct(0.5), pct(0.99),
	       nlat ? lat[nlat - 1] : 0.0);
	if (ctl) {
		char *c = control(ctl, "counters\n");
		if (c) {
			printf("; daemon: overrun %.0f, late %.0f, deadline misses %.0f, receive->publish "
			       "p99 (worst stream) %.0f us",
			       sum_counter(c, "drop.overrun", 0), sum_counter(c, "drop.late", 0),
			       sum_counter(c, "deadline_misses", 0),
			       sum_counter(c, "latency_us_p99", 1));
			free(c);
		}
	}
	printf("\n");
	return 0;
}
