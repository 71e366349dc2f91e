/* retarget-sub --vmc: listen as a VMC Marionette and record what the
 * Performers send (proto/VMC.md).
 *
 * Datagrams are read from a UDP socket of our own (so the sender's address
 * is known: one performer per address) and decoded by liblo
 * (lo_server_dispatch_data: bundles, nested bundles, type checking). Every
 * bundle with bones is one frame: a JSON line {"from", "bundle", "t",
 * "root", "bones": {NAME: [px, py, pz, qx, qy, qz, qw]}} as sent (Unity's
 * axes); --record writes the first performer's frames as BVH: its skeleton
 * from the first frame's bones (Unity's humanoid tree, the local positions
 * as offsets), right-handed by negating X, metres, ZXY rotations, the root
 * transform folded into the hips.
 */
#include "vmc_recv.h"

#include <arpa/inet.h>
#include <errno.h>
#include <lo/lo.h>
#include <math.h>
#include <netdb.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "outfile.h"
#include "rt_avatar.h"
#include "rt_bvh.h"
#include "rt_math.h"
#include "rtc.h"
#include "tool.h"
#include "vmc_send.h"

typedef struct bone_val {
	int have;
	float v[7];
} bone_val;

typedef struct rx {
	/* the bundle being decoded */
	int in_bundle, depth;
	int have_root, nbones;
	float root[7];
	float t;
	int have_t;
	bone_val bone[RT_HB_COUNT];
	long unknown, messages;
	/* the recording */
	FILE *jf;
	char from[80];
	char perf[80]; /* the recorded performer */
	long bundles;
	int skel_done;
	rt_skeleton sk;
	int hb_joint[RT_HB_COUNT]; /* bone -> joint of sk */
	double *frames;
	long nframes, cap;
	int64_t first_ns, last_ns;
	int recording;
} rx;

static int bone_of_unity(const char *name)
{
	char u[40];
	for (int b = 0; b < RT_HB_COUNT; b++) {
		vmc_unity_name(b, u, sizeof u);
		if (!strcmp(u, name))
			return b;
	}
	return -1;
}

/* Unity's humanoid tree: the candidates for b's parent, nearest first. */
static int parent_candidates(int b, int *c)
{
	int n = 0;
	switch (b) {
	case RT_HB_HIPS: return 0;
	case RT_HB_SPINE: c[n++] = RT_HB_HIPS; break;
	case RT_HB_CHEST: c[n++] = RT_HB_SPINE; break;
	case RT_HB_UPPER_CHEST: c[n++] = RT_HB_CHEST; break;
	case RT_HB_NECK:
	case RT_HB_LEFT_SHOULDER:
	case RT_HB_RIGHT_SHOULDER:
		c[n++] = RT_HB_UPPER_CHEST;
		c[n++] = RT_HB_CHEST;
		c[n++] = RT_HB_SPINE;
		break;
	case RT_HB_HEAD:
		c[n++] = RT_HB_NECK;
		c[n++] = RT_HB_UPPER_CHEST;
		c[n++] = RT_HB_CHEST;
		break;
	case RT_HB_LEFT_EYE:
	case RT_HB_RIGHT_EYE:
	case RT_HB_JAW: c[n++] = RT_HB_HEAD; break;
	case RT_HB_LEFT_UPPER_LEG:
	case RT_HB_RIGHT_UPPER_LEG: c[n++] = RT_HB_HIPS; break;
	case RT_HB_LEFT_UPPER_ARM:
	case RT_HB_RIGHT_UPPER_ARM:
		c[n++] = b - 1; /* the shoulder */
		c[n++] = RT_HB_UPPER_CHEST;
		c[n++] = RT_HB_CHEST;
		break;
	default:
		if (b >= RT_HB_FINGERS) {
			/* three bones a finger, five fingers a hand */
			int k = (b - RT_HB_FINGERS) % 3,
			    hand = b - RT_HB_FINGERS < 15 ? RT_HB_LEFT_HAND : RT_HB_RIGHT_HAND;
			c[n++] = k ? b - 1 : hand;
		} else {
			c[n++] = b - 1; /* the limbs' chains: lower leg, foot, toes, arm, hand */
		}
	}
	return n;
}

static int on_bundle_start(lo_timetag tt, void *u)
{
	(void)tt;
	rx *r = u;
	if (r->depth++ == 0) {
		r->in_bundle = 1;
		r->have_root = r->nbones = r->have_t = 0;
		for (int b = 0; b < RT_HB_COUNT; b++)
			r->bone[b].have = 0;
	}
	return 0;
}

static void to_rh(const float *v, double p[3], double q[4])
{
	/* Unity (left-handed) to right-handed, facing +Z: X negated */
	p[0] = -v[0];
	p[1] = v[1];
	p[2] = v[2];
	q[0] = v[6];
	q[1] = v[3];
	q[2] = -v[4];
	q[3] = -v[5];
}

static void build_skeleton(rx *r)
{
	rt_skeleton *s = &r->sk;
	memset(s, 0, sizeof *s);
	for (int b = 0; b < RT_HB_COUNT; b++)
		r->hb_joint[b] = -1;
	for (int b = 0; b < RT_HB_COUNT; b++) {
		if (!r->bone[b].have)
			continue;
		int c[3], n = parent_candidates(b, c), p = -1;
		for (int i = 0; i < n && p < 0; i++)
			p = r->hb_joint[c[i]];
		if (b != RT_HB_HIPS && p < 0)
			continue;
		if (b == RT_HB_HIPS && s->njoints)
			continue;
		rt_joint *J = &s->joints[s->njoints];
		vmc_unity_name(b, J->name, sizeof J->name);
		J->parent = p;
		double q[4];
		to_rh(r->bone[b].v, J->offset, q);
		if (b == RT_HB_HIPS)
			J->offset[0] = J->offset[1] = J->offset[2] = 0;
		static const unsigned char root[6] = {RT_CH_XPOS, RT_CH_YPOS, RT_CH_ZPOS,
		                                      RT_CH_ZROT, RT_CH_XROT, RT_CH_YROT};
		J->nchan = b == RT_HB_HIPS ? 6 : 3;
		memcpy(J->chan, b == RT_HB_HIPS ? root : root + 3, (size_t)J->nchan);
		J->chan_base = s->nchannels;
		s->nchannels += J->nchan;
		r->hb_joint[b] = s->njoints++;
	}
	r->skel_done = r->hb_joint[RT_HB_HIPS] == 0;
}

static void add_frame(rx *r)
{
	if (!r->skel_done)
		build_skeleton(r);
	if (!r->skel_done)
		return;
	const rt_skeleton *s = &r->sk;
	if (r->nframes == r->cap) {
		long nc = r->cap ? r->cap * 2 : 256;
		double *nf = realloc(r->frames, (size_t)nc * (size_t)s->nchannels * sizeof *nf);
		if (!nf)
			return;
		r->frames = nf;
		r->cap = nc;
	}
	double *f = r->frames + (size_t)r->nframes * (size_t)s->nchannels;
	if (r->nframes)
		memcpy(f, f - s->nchannels,
		       sizeof *f * (size_t)s->nchannels); /* a bone missing keeps its last */
	else
		memset(f, 0, sizeof *f * (size_t)s->nchannels);
	for (int b = 0; b < RT_HB_COUNT; b++) {
		const int j = r->hb_joint[b];
		if (j < 0 || !r->bone[b].have)
			continue;
		double p[3], q[4];
		to_rh(r->bone[b].v, p, q);
		if (b == RT_HB_HIPS && r->have_root) {
			double rp[3], rq[4], t[3], o[4];
			to_rh(r->root, rp, rq);
			rt_qrot(t, rq, p);
			for (int i = 0; i < 3; i++)
				p[i] = rp[i] + t[i];
			rt_qmul(o, rq, q);
			memcpy(q, o, sizeof q);
		}
		if (b == RT_HB_HIPS)
			for (int i = 0; i < 3; i++)
				f[s->joints[j].chan_base + i] = p[i];
		rt_joint_set_rotation(&s->joints[j], q, f);
	}
	r->nframes++;
}

static int on_bundle_end(void *u)
{
	rx *r = u;
	if (--r->depth > 0)
		return 0;
	r->in_bundle = 0;
	if (!r->nbones)
		return 0;
	r->bundles++;
	if (r->jf) {
		fprintf(r->jf, "{\"from\":\"%s\",\"bundle\":%ld,", r->from, r->bundles - 1);
		if (r->have_t)
			fprintf(r->jf, "\"t\":%.9g,", r->t);
		if (r->have_root) {
			fprintf(r->jf, "\"root\":[");
			for (int i = 0; i < 7; i++)
				fprintf(r->jf, "%s%.9g", i ? "," : "", r->root[i]);
			fprintf(r->jf, "],");
		}
		fprintf(r->jf, "\"bones\":{");
		int first = 1;
		for (int b = 0; b < RT_HB_COUNT; b++) {
			if (!r->bone[b].have)
				continue;
			char u8[40];
			vmc_unity_name(b, u8, sizeof u8);
			fprintf(r->jf, "%s\"%s\":[", first ? "" : ",", u8);
			for (int i = 0; i < 7; i++)
				fprintf(r->jf, "%s%.9g", i ? "," : "", r->bone[b].v[i]);
			fprintf(r->jf, "]");
			first = 0;
		}
		fprintf(r->jf, "}}\n");
	}
	if (r->recording) {
		if (!r->perf[0])
			snprintf(r->perf, sizeof r->perf, "%s", r->from);
		if (!strcmp(r->perf, r->from))
			add_frame(r);
	}
	return 0;
}

static int on_pos(const char *path, const char *types, lo_arg **argv, int argc, lo_message m,
                  void *u)
{
	(void)types;
	(void)m;
	rx *r = u;
	r->messages++;
	if (argc != 8)
		return 0;
	/* liblo's arguments are only 4-byte aligned (lo_arg is a union with
	 * 8-byte members): copied out, not read through the union */
	float v[7];
	for (int i = 0; i < 7; i++) {
		memcpy(&v[i], (const void *)argv[1 + i], sizeof v[i]);
		if (!isfinite(v[i]))
			return 0;
	}
	if (!strcmp(path, "/VMC/Ext/Root/Pos")) {
		memcpy(r->root, v, sizeof v);
		r->have_root = 1;
		return 0;
	}
	int b = bone_of_unity((const char *)(const void *)argv[0]);
	if (b < 0) {
		r->unknown++;
		return 0;
	}
	if (!r->bone[b].have)
		r->nbones++;
	r->bone[b].have = 1;
	memcpy(r->bone[b].v, v, sizeof v);
	return 0;
}

static int on_t(const char *path, const char *types, lo_arg **argv, int argc, lo_message m, void *u)
{
	(void)path;
	(void)types;
	(void)argc;
	(void)m;
	rx *r = u;
	memcpy(&r->t, (const void *)argv[0], sizeof r->t);
	r->have_t = 1;
	return 0;
}

static void lo_err(int num, const char *msg, const char *where)
{
	(void)num;
	(void)msg;
	(void)where; /* a bad packet: not ours to print per datagram */
}

int vmc_sub_run(const char *listen, const char *jsonl, const char *record, long count,
                double timeout, int quiet)
{
	char host[256];
	int port;
	rtc_err e;
	if (rtc_parse_hostport(listen, host, sizeof host, &port, &e))
		return tool_bad("--vmc: %s", e.msg);
	char ps[16];
	snprintf(ps, sizeof ps, "%d", port);
	struct addrinfo hints = {.ai_socktype = SOCK_DGRAM, .ai_flags = AI_PASSIVE}, *res = NULL;
	int gai = getaddrinfo(host[0] ? host : "127.0.0.1", ps, &hints, &res);
	if (gai || !res) {
		fprintf(stderr, "retarget-sub: --vmc %s: %s\n", listen,
		        gai ? gai_strerror(gai) : "no address");
		return EXIT_BADINPUT;
	}
	int fd = socket(res->ai_family, SOCK_DGRAM | SOCK_CLOEXEC, 0);
	if (fd < 0 || bind(fd, res->ai_addr, res->ai_addrlen)) {
		fprintf(stderr, "retarget-sub: --vmc %s: %s\n", listen, strerror(errno));
		freeaddrinfo(res);
		if (fd >= 0)
			close(fd);
		return 1;
	}
	freeaddrinfo(res);
	/* liblo decodes; its own socket (an ephemeral port) is never read */
	lo_server srv = lo_server_new_with_proto(NULL, LO_UDP, lo_err);
	if (!srv) {
		fprintf(stderr, "retarget-sub: liblo: cannot make a server\n");
		close(fd);
		return 1;
	}
	static rx r;
	memset(&r, 0, sizeof r);
	lo_server_add_method(srv, "/VMC/Ext/Root/Pos", "sfffffff", on_pos, &r);
	lo_server_add_method(srv, "/VMC/Ext/Bone/Pos", "sfffffff", on_pos, &r);
	lo_server_add_method(srv, "/VMC/Ext/T", "f", on_t, &r);
	lo_server_add_bundle_handlers(srv, on_bundle_start, on_bundle_end, &r);

	outfile oj = {0}, ob = {0};
	if (jsonl && outfile_open(&oj, "retarget-sub", jsonl)) {
		lo_server_free(srv);
		close(fd);
		return 1;
	}
	if (record && outfile_open(&ob, "retarget-sub", record)) {
		outfile_abort(&oj);
		lo_server_free(srv);
		close(fd);
		return 1;
	}
	r.jf = jsonl ? oj.f : NULL;
	r.recording = record != NULL;
	if (!quiet)
		fprintf(stderr, "retarget-sub: VMC Marionette on %s:%d\n",
		        host[0] ? host : "127.0.0.1", port);
	tool_catch_stop();
	static uint8_t buf[65536];
	int64_t last = rtc_now_ns();
	long datagrams = 0, bad = 0;
	while (!tool_stop && (count < 0 || r.bundles < count)) {
		int64_t now = rtc_now_ns();
		if (timeout > 0 && (double)(now - last) * 1e-9 >= timeout)
			break;
		struct pollfd pf = {.fd = fd, .events = POLLIN};
		if (poll(&pf, 1, 100) <= 0)
			continue;
		struct sockaddr_storage from;
		socklen_t fl = sizeof from;
		ssize_t n = recvfrom(fd, buf, sizeof buf, 0, (struct sockaddr *)&from, &fl);
		if (n <= 0)
			continue;
		datagrams++;
		char h[64], sv[16];
		if (getnameinfo((struct sockaddr *)&from, fl, h, sizeof h, sv, sizeof sv,
		                NI_NUMERICHOST | NI_NUMERICSERV))
			snprintf(h, sizeof h, "?");
		snprintf(r.from, sizeof r.from, "%s:%s", h, sv);
		long before = r.bundles;
		r.depth = 0;
		if (lo_server_dispatch_data(srv, buf, (size_t)n) < 0)
			bad++;
		if (r.bundles > before) {
			if (r.recording && !r.first_ns)
				r.first_ns = now;
			r.last_ns = now;
			last = rtc_now_ns();
		}
	}
	lo_server_free(srv);
	close(fd);
	int status = 0;
	if (!r.bundles) {
		fprintf(stderr, "retarget-sub: no VMC bundle with bones received\n");
		status = 1;
	}
	if (record && r.nframes) {
		double ft = r.nframes > 1
		                ? (double)(r.last_ns - r.first_ns) * 1e-9 / (double)(r.nframes - 1)
		                : 1.0 / 60;
		if (!(ft > 0))
			ft = 1.0 / 60;
		if (rt_bvh_write(ob.f, &r.sk, r.frames, (int)r.nframes, ft)) {
			fprintf(stderr, "retarget-sub: %s: cannot write the BVH\n", record);
			status = 1;
		}
	} else if (record) {
		status = 1;
	}
	if (status) {
		outfile_abort(&oj);
		outfile_abort(&ob);
	} else if ((jsonl && outfile_commit(&oj)) || (record && outfile_commit(&ob))) {
		outfile_abort(&ob);
		status = 1;
	}
	free(r.frames);
	if (!quiet)
		fprintf(
		    stderr,
		    "retarget-sub: %ld VMC bundles of bones from %ld datagrams (%ld not OSC, %ld "
		    "messages, %ld of unknown bones)%s%s\n",
		    r.bundles, datagrams, bad, r.messages, r.unknown, record ? "; recorded " : "",
		    record ? r.perf : "");
	return status;
}
