/* rdt-tool: helpers for the command-line integration test (test_cli.sh).
 *
 *   rdt-tool bvhcmp REF.bvh GOT.bvh [TOL [FROM]]
 *       same joints (names, parents, order), same frame count, and every
 *       frame's (from frame FROM on, default 0) FK joint positions within
 *       TOL (default 0.01) of the body height (the target's longest
 *       chain); prints the figures, and the maximum before FROM
 *   rdt-tool subset SRC.bvh POSES.jsonl OUT.bvh
 *       the frames of SRC whose sequence numbers appear in retarget-sub's
 *       JSON lines, in that order (what the daemon actually solved)
 *   rdt-tool proxy LISTEN_PORT DAEMON_PORT DROP DUP REORDER SECONDS
 *       UDP proxy: datagrams towards the daemon are dropped, duplicated or
 *       held back behind the next one with the given probabilities (%);
 *       replies come back unchanged; prints what it did at the end
 *   rdt-tool flood DAEMON_PORT SECONDS
 *       garbage datagrams from one socket: random bytes, oversized, wrong
 *       version, truncated packets, frames of unannounced streams
 *   rdt-tool posecmp REF.jsonl GOT.jsonl M_PER_UNIT aligned|room TOL_M [FROM [MIN]]
 *       two retarget-sub JSON-line recordings of the same take (the same
 *       target skeleton): for every sequence in both (from sequence FROM on,
 *       default 0) the mean distance between their joint positions, in
 *       metres (M_PER_UNIT: metres per stream unit), after the best rigid
 *       motion of GOT's pose onto REF's (rotation without reflection, and
 *       translation; "aligned") or as they are ("room"); prints the mean,
 *       p95 and max over frames; exit 0 if the mean is at most TOL_M and at
 *       least 90% of REF's frames from FROM on are in GOT (with MIN: at least
 *       MIN frames are in both, for two recordings that each lost frames of
 *       their own, e.g. as overrun on a loaded machine)
 *   rdt-tool suitref SRC.bvh M_PER_UNIT SCALE NOISE_MM DROPOUT ANCHORS SEED OUT.jsonl
 * [SOLVED.jsonl] what retargetd should publish for `retarget-send SRC --distances default
 * --noise-mm NOISE_MM --dropout DROPOUT [--anchors ANCHORS]
 *       --seed SEED` (ANCHORS "none" for no --anchors; NOISE_MM "uwb" for
 *       --noise-model uwb) into a daemon run with
 *       --scale SCALE ("none": none): the same simulated measurements, as
 *       the wire carries them (floats), retargeted in-process by the core
 *       on the rig the daemon builds (the announced skeleton, legs from its
 *       rest pose) at the take's frame times, without a deadline; the poses
 *       as retarget-sub --jsonl writes them (sequence and positions only).
 *       With SOLVED.jsonl (the daemon's poses) every frame's measurements
 *       are taken in but only the frames solved there are solved, as the
 *       daemon does when frames come faster than it solves them
 *   rdt-tool port
 *       a free UDP port on 127.0.0.1
 *   rdt-tool nocookie DAEMON_PORT COUNT
 *       COUNT padded Subscribes 100 ms apart, never echoing the cookie;
 *       exit 0 if exactly one Cookie (smaller than the Subscribe) came
 *       back for each and nothing else
 */
#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "rt_bvh.h"
#include "rt_math.h"
#include "rt_rig.h"
#include "rt_sensor_model.h"
#include "rt_suit.h"
#include "rt_wire.h"

static int64_t now_ns(void)
{
	struct timespec t;
	clock_gettime(CLOCK_MONOTONIC, &t);
	return (int64_t)t.tv_sec * 1000000000 + t.tv_nsec;
}

static struct sockaddr_in lo(int port)
{
	struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons((uint16_t)port),
				.sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
	return a;
}

static unsigned rnd(unsigned *x)
{
	*x = *x * 1103515245u + 12345u;
	return *x >> 8;
}

/* ------------------------------------------------------------- bvhcmp */

static int bvhcmp(const char *ref, const char *got, double tol, int from)
{
	static rt_bvh a, b;
	rt_err err;
	if (rt_bvh_load(ref, &a, &err) || rt_bvh_load(got, &b, &err)) {
		fprintf(stderr, "bvhcmp: %s\n", err.msg);
		return 1;
	}
	if (a.skel.njoints != b.skel.njoints) {
		fprintf(stderr, "bvhcmp: %d joints vs %d\n", a.skel.njoints, b.skel.njoints);
		return 1;
	}
	for (int j = 0; j < a.skel.njoints; j++)
		if (strcmp(a.skel.joints[j].name, b.skel.joints[j].name) ||
		    a.skel.joints[j].parent != b.skel.joints[j].parent) {
			fprintf(stderr, "bvhcmp: joint %d: %s vs %s\n", j, a.skel.joints[j].name,
				b.skel.joints[j].name);
			return 1;
		}
	if (a.nframes != b.nframes) {
		fprintf(stderr, "bvhcmp: %d frames vs %d\n", a.nframes, b.nframes);
		return 1;
	}
	/* body height as the core measures it: the longest chain */
	static rt_rig rig;
	int map[RT_MAX_JOINTS];
	for (int j = 0; j < a.skel.njoints; j++)
		map[j] = j;
	if (rt_rig_build(&rig, &a.skel, &a.skel, map, &err)) {
		fprintf(stderr, "bvhcmp: %s\n", err.msg);
		return 1;
	}
	double h = rig.height_tgt, worst = 0, sum = 0, before = 0;
	int wf = 0;
	static double pa[RT_MAX_JOINTS][3], pb[RT_MAX_JOINTS][3];
	for (int f = 0; f < a.nframes; f++) {
		rt_skel_fk(&a.skel, a.motion + (size_t)f * (size_t)a.skel.nchannels, pa, NULL, NULL);
		rt_skel_fk(&b.skel, b.motion + (size_t)f * (size_t)b.skel.nchannels, pb, NULL, NULL);
		double m = 0;
		for (int j = 0; j < a.skel.njoints; j++) {
			double d = sqrt(pow(pa[j][0] - pb[j][0], 2) + pow(pa[j][1] - pb[j][1], 2) +
					pow(pa[j][2] - pb[j][2], 2));
			m = fmax(m, d);
		}
		if (getenv("RDT_VERBOSE"))
			printf("frame %d: %.4f%%\n", f, 100 * m / rig.height_tgt);
		if (f < from) {
			before = fmax(before, m);
			continue;
		}
		if (m > worst) {
			worst = m;
			wf = f;
		}
		sum += m;
	}
	rt_rig_free(&rig);
	int nf = a.nframes;
	rt_bvh_free(&a);
	rt_bvh_free(&b);
	printf("bvhcmp: %d joints, %d frames; joint positions (FK)%s: max %.4f%% (frame %d), mean "
	       "%.4f%% of the body height %.3f; tolerance %.2f%%",
	       rig.tgt.njoints, nf, from ? " from the frame given" : "", 100 * worst / h, wf,
	       nf > from ? 100 * sum / (nf - from) / h : 0.0, h, 100 * tol);
	if (from)
		printf("; frames 0-%d: max %.4f%%", from - 1, 100 * before / h);
	printf("\n");
	return worst <= tol * h ? 0 : 1;
}

/* ------------------------------------------------------------- subset */

static int subset(const char *src, const char *jsonl, const char *out)
{
	static rt_bvh b;
	rt_err err;
	if (rt_bvh_load(src, &b, &err)) {
		fprintf(stderr, "subset: %s\n", err.msg);
		return 1;
	}
	FILE *f = fopen(jsonl, "r");
	if (!f) {
		perror(jsonl);
		return 1;
	}
	size_t nc = (size_t)b.skel.nchannels;
	double *m = calloc((size_t)b.nframes * 4 + 1, nc * sizeof(double));
	int n = 0;
	static char line[1 << 16];
	while (fgets(line, sizeof line, f)) {
		const char *q = strstr(line, "\"sequence\":");
		if (!q)
			continue;
		long s = strtol(q + 11, NULL, 10);
		if (s < 0 || s >= b.nframes || n >= b.nframes * 4) {
			fprintf(stderr, "subset: sequence %ld out of the take\n", s);
			return 1;
		}
		memcpy(m + (size_t)n * nc, b.motion + (size_t)s * nc, nc * sizeof(double));
		n++;
	}
	fclose(f);
	FILE *o = fopen(out, "w");
	int bad = !o || rt_bvh_write(o, &b.skel, m, n, b.frame_time);
	if ((o && fclose(o)) || bad) {
		fprintf(stderr, "subset: cannot write %s\n", out);
		n = 0;
	} else {
		printf("subset: %d frames\n", n);
	}
	free(m);
	rt_bvh_free(&b);
	return n ? 0 : 1;
}

/* ------------------------------------------------------------ posecmp */

#define PC_FRAMES 8192

typedef struct pc_take {
	int nj;
	unsigned char have[PC_FRAMES];
	double (*pos)[RT_MAX_JOINTS][3];
} pc_take;

/* "sequence" and "positions" of every line (retarget-sub --jsonl) */
static int pc_read(const char *path, pc_take *t)
{
	FILE *f = fopen(path, "r");
	if (!f) {
		perror(path);
		return -1;
	}
	t->pos = calloc(PC_FRAMES, sizeof *t->pos);
	static char line[1 << 18];
	while (fgets(line, sizeof line, f)) {
		const char *q = strstr(line, "\"sequence\":"), *p = strstr(line, "\"positions\":[");
		if (!q || !p)
			continue;
		long seq = strtol(q + 11, NULL, 10);
		if (seq < 0 || seq >= PC_FRAMES)
			continue;
		p += 13;
		int j = 0;
		while (*p == '[' || *p == ',') {
			if (*p == ',')
				p++;
			if (*p != '[' || j >= RT_MAX_JOINTS)
				break;
			char *e;
			for (int k = 0; k < 3; k++) {
				t->pos[seq][j][k] = strtod(p + 1, &e);
				p = e;
			}
			if (*p != ']')
				break;
			p++;
			j++;
		}
		if (!t->nj)
			t->nj = j;
		if (j == t->nj && j > 0)
			t->have[seq] = 1;
	}
	fclose(f);
	return t->nj ? 0 : -1;
}

static int cmp_d(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return x < y ? -1 : x > y;
}

static int posecmp(const char *ref, const char *got, double mpu, const char *mode, double tol,
                   int from, int min)
{
	static pc_take a, b;
	int aligned = !strcmp(mode, "aligned");
	if (!aligned && strcmp(mode, "room")) {
		fprintf(stderr, "posecmp: mode '%s' is not aligned or room\n", mode);
		return 2;
	}
	if (pc_read(ref, &a) || pc_read(got, &b) || a.nj != b.nj) {
		fprintf(stderr, "posecmp: %s, %s: no poses, or %d vs %d joints\n", ref, got, a.nj,
		        b.nj);
		return 1;
	}
	static double err[PC_FRAMES];
	int n = 0, nref = 0, worst = -1;
	for (int f = from; f < PC_FRAMES; f++) {
		if (!a.have[f])
			continue;
		nref++;
		if (!b.have[f])
			continue;
		const int nj = a.nj;
		double ca[3] = {0, 0, 0}, cb[3] = {0, 0, 0}, q[4] = {1, 0, 0, 0};
		static double ac[RT_MAX_JOINTS][3], bc[RT_MAX_JOINTS][3];
		if (aligned)
			for (int j = 0; j < nj; j++)
				for (int k = 0; k < 3; k++) {
					ca[k] += a.pos[f][j][k] / nj;
					cb[k] += b.pos[f][j][k] / nj;
				}
		for (int j = 0; j < nj; j++)
			for (int k = 0; k < 3; k++) {
				ac[j][k] = a.pos[f][j][k] - ca[k];
				bc[j][k] = b.pos[f][j][k] - cb[k];
			}
		if (aligned) /* GOT onto REF */
			rt_best_rotation(nj, (const double(*)[3])bc, (const double(*)[3])ac, NULL,
			                 q);
		double e = 0;
		for (int j = 0; j < nj; j++) {
			double v[3];
			rt_qrot(v, q, bc[j]);
			e += rt_v3dist(v, ac[j]);
		}
		err[n] = e / nj * mpu;
		if (getenv("RDT_VERBOSE"))
			printf("sequence %d: %.3f mm\n", f, 1e3 * err[n]);
		if (worst < 0 || err[n] > err[worst])
			worst = n;
		n++;
	}
	if (!n) {
		fprintf(stderr, "posecmp: no sequence in both\n");
		return 1;
	}
	double mean = 0, mx = err[worst];
	for (int i = 0; i < n; i++)
		mean += err[i] / n;
	qsort(err, (size_t)n, sizeof err[0], cmp_d);
	printf(
	    "posecmp (%s): %d of %d frames from %d; mean joint error %.2f mm (p95 %.2f, max %.2f); "
	    "tolerance %.2f mm\n",
	    mode, n, nref, from, 1e3 * mean, 1e3 * err[(int)(0.95 * (n - 1))], 1e3 * mx, 1e3 * tol);
	if (min > 0 && n < min)
		printf("posecmp: %d frames in both, fewer than %d\n", n, min);
	return mean <= tol && (min > 0 ? n >= min : n * 10 >= nref * 9) ? 0 : 1;
}

/* ------------------------------------------------------------ suitref */

/* v as a float on the wire carries it. Through a volatile: GCC 12.2 at
 * -O2 turns (double)(float)x in a vectorized loop into x (seen on the
 * offsets, anchors and distances below: only the loop's scalar tail was
 * rounded). */
static double as_float(double v)
{
	volatile float f = (float)v;
	return f;
}

static int suitref(const char *src, double mpu, const char *scale, double noise_mm, double dropout,
                   const char *anchors, unsigned long long seed, const char *out,
                   const char *solved)
{
	static pc_take sv;
	if (solved && pc_read(solved, &sv))
		return 1;
	static rt_bvh b;
	static rt_skeleton wire, tgt;
	static rt_rig rig;
	static rt_suit suit;
	static rt_dist_meas m[RT_SUIT_MAX_MEAS];
	static double pos[RT_MAX_JOINTS][3], end[RT_MAX_JOINTS][3], pts[RT_MAX_POINTS][3];
	rt_err err;
	if (rt_bvh_load(src, &b, &err)) {
		fprintf(stderr, "suitref: %s\n", err.msg);
		return 1;
	}
	/* the skeleton as announced: offsets rounded to floats, End Sites
	 * only where their offset is not zero (retarget-send sends those) */
	wire = b.skel;
	for (int j = 0; j < wire.njoints; j++) {
		rt_joint *J = &wire.joints[j];
		for (int i = 0; i < 3; i++) {
			J->offset[i] = as_float(J->offset[i]);
			J->end_offset[i] = as_float(J->end_offset[i]);
		}
		if (rt_v3norm(J->end_offset) == 0)
			J->has_end = 0;
	}
	tgt = wire;
	if (strcmp(scale, "none") && rt_skel_scale_arg(&tgt, scale, &err) < 0) {
		fprintf(stderr, "suitref: %s\n", err.msg);
		return 1;
	}
	int map[RT_MAX_JOINTS];
	for (int j = 0; j < tgt.njoints; j++)
		map[j] = j;
	if (rt_rig_build(&rig, &wire, &tgt, map, &err)) {
		fprintf(stderr, "suitref: %s\n", err.msg);
		return 1;
	}
	rt_skel_fk(&wire, NULL, pos, NULL, end);
	rt_rig_src_points(&rig, (const double(*)[3])pos, (const double(*)[3])end, pts);
	rt_rig_set_reference(&rig, (const double(*)[3])pts);
	if (rt_suit_layout(&suit, &b.skel, "default", &err) ||
	    (strcmp(anchors, "none") && rt_suit_anchors(&suit, anchors, 1 / mpu, &err))) {
		fprintf(stderr, "suitref: %s\n", err.msg);
		return 1;
	}
	double anc[RT_MAX_ANCHORS][3];
	for (int k = 0; k < suit.nanchors; k++)
		for (int i = 0; i < 3; i++)
			anc[k][i] = as_float(suit.anchor[k][i]);
	rt_retarget_opts o;
	rt_retarget_opts_default(&o);
	o.budget_ms = 0;
	rt_retargeter r;
	if (rt_retargeter_init(&r, &rig, &o, &err) ||
	    rt_retargeter_set_anchors(&r, suit.nanchors, (const double(*)[3])anc, &err) ||
	    /* as the daemon: the announced frame time (float on the wire) */
	    rt_retargeter_set_frame_time(&r, (float)b.frame_time, &err)) {
		fprintf(stderr, "suitref: %s\n", err.msg);
		return 1;
	}
	/* noise_mm < 0: the UWB model, as retarget-send --noise-model uwb */
	static rt_sensor sensor;
	rt_noise_spec ns = {noise_mm < 0 ? RT_NOISE_UWB : RT_NOISE_GAUSS,
			    noise_mm > 0 ? noise_mm * 1e-3 / mpu : 0, dropout, 1 / mpu, b.frame_time,
			    seed};
	if (rt_sensor_init(&sensor, &suit, &b.skel, &ns, &err)) {
		fprintf(stderr, "suitref: %s\n", err.msg);
		return 1;
	}
	double *tf = calloc((size_t)tgt.nchannels + 1, sizeof *tf);
	FILE *f = fopen(out, "w");
	if (!f) {
		perror(out);
		return 1;
	}
	int64_t t0 = 1000000000000LL;
	for (int fr = 0; fr < b.nframes; fr++) {
		rt_skel_fk(&b.skel, b.motion + (size_t)fr * (size_t)b.skel.nchannels, pos, NULL,
		           end);
		int n = rt_sensor_measure(&sensor, &suit, (const double(*)[3])pos, m, RT_SUIT_MAX_MEAS);
		for (int i = 0; i < n; i++) {
			m[i].d = as_float(m[i].d);
			m[i].conf = as_float(m[i].conf);
		}
		int64_t t = t0 + (int64_t)(fr * b.frame_time * 1e9);
		/* as the daemon: every frame's measurements and its solve are
		 * stamped with the frame's index (frames not solved are steps
		 * of the temporal model without a measurement) */
		rt_retargeter_set_frame_index(&r, fr);
		if (rt_retarget_dist_update(&r, m, n, t, &err)) {
			fprintf(stderr, "suitref: frame %d: %s\n", fr, err.msg);
			return 1;
		}
		if (solved && (fr >= PC_FRAMES || !sv.have[fr]))
			continue;
		rt_retargeter_set_frame_index(&r, fr);
		if (rt_retarget_dist_solve(&r, t, tf, NULL)) {
			fprintf(stderr, "suitref: frame %d: the solve failed\n", fr);
			return 1;
		}
		rt_skel_fk(&tgt, tf, pos, NULL, NULL);
		fprintf(f, "{\"sequence\":%d,\"positions\":[", fr);
		for (int j = 0; j < tgt.njoints; j++)
			fprintf(f, "%s[%.7g,%.7g,%.7g]", j ? "," : "", pos[j][0], pos[j][1],
			        pos[j][2]);
		fprintf(f, "]}\n");
	}
	int bad = fclose(f);
	rt_retargeter_free(&r);
	rt_rig_free(&rig);
	free(tf);
	rt_bvh_free(&b);
	return bad ? 1 : 0;
}

/* -------------------------------------------------------------- proxy */

#define MAXC 16

static int proxy(int lport, int dport, int pdrop, int pdup, int preorder, double secs)
{
	int ls = socket(AF_INET, SOCK_DGRAM, 0);
	struct sockaddr_in la = lo(lport), da = lo(dport);
	if (bind(ls, (struct sockaddr *)&la, sizeof la)) {
		perror("proxy: bind");
		return 1;
	}
	struct {
		struct sockaddr_in peer;
		int up; /* socket towards the daemon */
		uint8_t held[2048];
		ssize_t held_len;
	} c[MAXC];
	int nc = 0;
	long in = 0, dropped = 0, duplicated = 0, reordered = 0;
	unsigned seed = 12345;
	int64_t end = now_ns() + (int64_t)(secs * 1e9);
	uint8_t buf[2048];
	while (now_ns() < end) {
		struct pollfd pf[MAXC + 1];
		pf[0].fd = ls;
		pf[0].events = POLLIN;
		for (int i = 0; i < nc; i++) {
			pf[i + 1].fd = c[i].up;
			pf[i + 1].events = POLLIN;
		}
		if (poll(pf, (nfds_t)nc + 1, 50) <= 0)
			continue;
		if (pf[0].revents & POLLIN) {
			struct sockaddr_in from;
			socklen_t fl = sizeof from;
			ssize_t n = recvfrom(ls, buf, sizeof buf, 0, (struct sockaddr *)&from, &fl);
			if (n >= 0) {
				int k = 0;
				while (k < nc && (c[k].peer.sin_port != from.sin_port ||
						  c[k].peer.sin_addr.s_addr != from.sin_addr.s_addr))
					k++;
				if (k == nc && nc < MAXC) {
					c[k].peer = from;
					c[k].up = socket(AF_INET, SOCK_DGRAM, 0);
					connect(c[k].up, (struct sockaddr *)&da, sizeof da);
					c[k].held_len = 0;
					nc++;
				}
				if (k < nc) {
					in++;
					unsigned r = rnd(&seed) % 100;
					if (r < (unsigned)pdrop) {
						dropped++;
					} else if (r < (unsigned)(pdrop + preorder) && !c[k].held_len) {
						memcpy(c[k].held, buf, (size_t)n);
						c[k].held_len = n;
						reordered++;
					} else {
						send(c[k].up, buf, (size_t)n, 0);
						if (r < (unsigned)(pdrop + preorder + pdup)) {
							send(c[k].up, buf, (size_t)n, 0);
							duplicated++;
						}
						if (c[k].held_len) {
							send(c[k].up, c[k].held, (size_t)c[k].held_len, 0);
							c[k].held_len = 0;
						}
					}
				}
			}
		}
		for (int i = 0; i < nc; i++)
			if (pf[i + 1].revents & POLLIN) {
				ssize_t n = recv(c[i].up, buf, sizeof buf, 0);
				if (n >= 0)
					sendto(ls, buf, (size_t)n, 0, (struct sockaddr *)&c[i].peer,
					       sizeof c[i].peer);
			}
	}
	printf("proxy: %ld datagrams towards the daemon: %ld dropped, %ld duplicated, %ld reordered\n",
	       in, dropped, duplicated, reordered);
	return 0;
}

/* -------------------------------------------------------------- flood */

static int flood(int dport, double secs)
{
	int s = socket(AF_INET, SOCK_DGRAM, 0);
	struct sockaddr_in da = lo(dport);
	connect(s, (struct sockaddr *)&da, sizeof da);
	unsigned seed = 99;
	uint8_t buf[2000];
	long n = 0;
	int64_t end = now_ns() + (int64_t)(secs * 1e9);
	while (now_ns() < end) {
		for (int k = 0; k < 100; k++, n++) {
			unsigned r = rnd(&seed) % 100;
			size_t len = 1 + rnd(&seed) % 1400;
			for (size_t i = 0; i < len; i++)
				buf[i] = (uint8_t)rnd(&seed);
			if (r < 50) {
				send(s, buf, len, 0);
			} else if (r < 60) {
				send(s, buf, 1500 + rnd(&seed) % 400, 0);
			} else {
				/* well-formed packets the daemon must refuse */
				Retargetd__V1__Frame fr = RETARGETD__V1__FRAME__INIT;
				float pos[6] = {0, 1, 2, 3, 4, 5};
				char name[16];
				snprintf(name, sizeof name, "ghost%u", rnd(&seed) % 8);
				fr.stream = name;
				fr.session = 1;
				fr.sequence = (uint64_t)n;
				fr.njoints = 2;
				fr.n_positions = 6;
				fr.positions = pos;
				rtw_packet p;
				rtw_packet_init(&p);
				p.body_case = RETARGETD__V1__PACKET__BODY_FRAME;
				p.frame = &fr;
				if (r < 70)
					p.version = 7;
				if (r >= 80 && r < 90)
					pos[4] = NAN;
				uint8_t e[256];
				size_t el = rtw_encode(&p, e, sizeof e);
				if (r >= 90 && el > 4)
					el -= 3; /* truncated */
				send(s, e, el, 0);
			}
		}
		struct timespec ts = {0, 1000000}; /* ~100k datagrams/s */
		nanosleep(&ts, NULL);
	}
	printf("flood: %ld garbage datagrams\n", n);
	return 0;
}

/* ----------------------------------------------------------- nocookie */

static int nocookie(int dport, int count)
{
	int s = socket(AF_INET, SOCK_DGRAM, 0);
	struct sockaddr_in da = lo(dport);
	connect(s, (struct sockaddr *)&da, sizeof da);
	static rtw_arena arena;
	long got = 0, cookies = 0;
	size_t reqlen = 0, maxcookie = 0;
	for (int i = 0; i < count; i++) {
		Retargetd__V1__Subscribe sb = RETARGETD__V1__SUBSCRIBE__INIT;
		sb.client_version = 1;
		static const uint8_t pad[64];
		sb.padding.data = (uint8_t *)pad;
		sb.padding.len = 58;
		rtw_packet p;
		rtw_packet_init(&p);
		p.body_case = RETARGETD__V1__PACKET__BODY_SUBSCRIBE;
		p.subscribe = &sb;
		uint8_t b[256];
		reqlen = rtw_encode(&p, b, sizeof b);
		send(s, b, reqlen, 0);
		int64_t end = now_ns() + 100000000;
		while (now_ns() < end) {
			struct pollfd pf = {.fd = s, .events = POLLIN};
			if (poll(&pf, 1, 10) <= 0)
				continue;
			uint8_t r[2048];
			ssize_t n = recv(s, r, sizeof r, 0);
			if (n < 0)
				continue;
			got++;
			rtw_packet *q;
			if (rtw_decode(&arena, r, (size_t)n, &q) == RTW_OK &&
			    q->body_case == RETARGETD__V1__PACKET__BODY_COOKIE) {
				cookies++;
				if ((size_t)n > maxcookie)
					maxcookie = (size_t)n;
			}
		}
	}
	printf("nocookie: %d Subscribes of %zu bytes; received %ld datagrams, %ld Cookies (at most "
	       "%zu bytes)\n",
	       count, reqlen, got, cookies, maxcookie);
	return got == count && cookies == count && maxcookie < reqlen ? 0 : 1;
}

int main(int argc, char **argv)
{
	if (argc == 2 && !strcmp(argv[1], "port")) {
		int fd = socket(AF_INET, SOCK_DGRAM, 0);
		struct sockaddr_in a = lo(0);
		socklen_t l = sizeof a;
		if (fd < 0 || bind(fd, (struct sockaddr *)&a, sizeof a) ||
		    getsockname(fd, (struct sockaddr *)&a, &l))
			return 1;
		printf("%d\n", ntohs(a.sin_port));
		return 0;
	}
	if (argc >= 4 && !strcmp(argv[1], "bvhcmp"))
		return bvhcmp(argv[2], argv[3], argc > 4 ? atof(argv[4]) : 0.01,
			      argc > 5 ? atoi(argv[5]) : 0);
	if (argc >= 7 && argc <= 9 && !strcmp(argv[1], "posecmp"))
		return posecmp(argv[2], argv[3], atof(argv[4]), argv[5], atof(argv[6]),
		               argc > 7 ? atoi(argv[7]) : 0, argc > 8 ? atoi(argv[8]) : 0);
	if ((argc == 10 || argc == 11) && !strcmp(argv[1], "suitref"))
		return suitref(argv[2], atof(argv[3]), argv[4],
		               strcmp(argv[5], "uwb") ? atof(argv[5]) : -1, atof(argv[6]),
		               argv[7], strtoull(argv[8], NULL, 0), argv[9],
		               argc > 10 ? argv[10] : NULL);
	if (argc == 5 && !strcmp(argv[1], "subset"))
		return subset(argv[2], argv[3], argv[4]);
	if (argc == 8 && !strcmp(argv[1], "proxy"))
		return proxy(atoi(argv[2]), atoi(argv[3]), atoi(argv[4]), atoi(argv[5]),
			     atoi(argv[6]), atof(argv[7]));
	if (argc == 4 && !strcmp(argv[1], "flood"))
		return flood(atoi(argv[2]), atof(argv[3]));
	if (argc == 4 && !strcmp(argv[1], "nocookie"))
		return nocookie(atoi(argv[2]), atoi(argv[3]));
	fprintf(stderr,
	        "usage: rdt-tool bvhcmp|subset|posecmp|suitref|proxy|flood|nocookie|port ... "
	        "(see rdt_tool.c)\n");
	return 2;
}
