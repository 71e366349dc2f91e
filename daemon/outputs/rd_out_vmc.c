/* retargetd: the VMC protocol's publisher (VMC out) — poses to the
 * avatar apps (proto/VMC.md).
 *
 * A Marionette (VSeeFace, VirtualMotionCapture, Warudo, VNyan, ...) gets
 * one OSC bundle per solved frame of every stream it is for:
 *
 *   /VMC/Ext/Root/Pos  s "root"  fff position  ffff rotation (x y z w)
 *   /VMC/Ext/Bone/Pos  s BONE    fff position  ffff rotation   (each bone)
 *   /VMC/Ext/OK        i 1       (loaded)
 *   /VMC/Ext/T         f seconds
 *
 * BONE is Unity's HumanBodyBones name of each humanoid bone the target
 * has (rt_humanoid_guess on the target's joint names: a VRM avatar's bone
 * names, or a BVH skeleton's family), in Unity's axes (left-handed, Y up,
 * metres, the avatar facing +Z), local to its humanoid parent and relative
 * to the rest: the rotation is the bone's rotation away from the target's
 * rest (the T-pose of a VRM avatar), the position its rest offset from the
 * parent (Hips: its place under the root, which stays at the origin).
 *
 * No allocation per frame: the bundle of a stream's target is built once
 * with liblo when the target changes (stream_changed) and serialised into
 * the stream's buffer by lo_bundle_serialise; a frame overwrites the float
 * arguments in that buffer in place (big-endian, at the offsets liblo's
 * own lo_message_length gives) and sends it with sendto(MSG_DONTWAIT) on a
 * socket of our own, one per Marionette.
 */
#include <arpa/inet.h>
#include <errno.h>
#include <lo/lo.h>
#include <math.h>
#include <netdb.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "rd_log.h"
#include "rd_output.h"
#include "rd_parse.h"
#include "rd_stream.h"
#include "rd_udp.h" /* rd_addr_str */
#include "rt_avatar.h"
#include "rt_math.h"
#include "rt_solver.h" /* rt_now_ns */

#define VMC_MAX_TARGETS (RD_MAX_VMC_OUT + 1)
#define VMC_ROOT_NAME   "root"

typedef struct vmc_target {
	char name[RD_NAME_LEN]; /* "" for --vmc-out */
	char to[256];
	char profile[RD_NAME_LEN];
	char stream[RD_NAME_LEN];
	int fd;
	struct sockaddr_storage addr;
	socklen_t alen;
	uint64_t bundles, send_errors;
	int64_t last_error_log_ns;
} vmc_target;

/* A stream's bundle, built once per target skeleton (tgt_gen). */
typedef struct vmc_slot {
	uint64_t gen; /* the tgt_gen built; 0: none */
	int ok;       /* the target has a humanoid: bundles go out */
	int nbones;
	int joint[RT_HB_COUNT];  /* target joint of each bone sent, in order */
	int pjoint[RT_HB_COUNT]; /* the joint of its humanoid parent, -1: Hips */
	int mirror_x;            /* 1: the target faces +Z (negate X), 0: -Z (negate Z) */
	double to_m;             /* stream units to metres */
	size_t off[RT_HB_COUNT]; /* the bone's 7 floats in buf */
	size_t off_t;            /* /VMC/Ext/T's float */
	uint8_t *buf;
	size_t len, cap;
	char why[RT_ERR_LEN]; /* !ok: why not */
} vmc_slot;

typedef struct out_vmc {
	rd_daemon *d;
	vmc_target t[VMC_MAX_TARGETS];
	int nt;
	vmc_slot *slot; /* [max_streams] */
	int64_t t0;
	uint64_t not_humanoid; /* target skeletons no bundle can be made for */
	uint64_t bundles;
} out_vmc;

/* Unity's HumanBodyBones name of VRM bone b: VRM 1.0's with a capital,
 * but for the thumbs (Unity's proximal is VRM 1.0's metacarpal). */
static void unity_name(int b, char *out, size_t cap)
{
	const char *v = rt_hb_name(b);
	static const struct {
		const char *vrm, *unity;
	} thumb[] = {
	    {"leftThumbMetacarpal", "LeftThumbProximal"},
	    {"leftThumbProximal", "LeftThumbIntermediate"},
	    {"rightThumbMetacarpal", "RightThumbProximal"},
	    {"rightThumbProximal", "RightThumbIntermediate"},
	};
	for (size_t i = 0; i < sizeof thumb / sizeof thumb[0]; i++)
		if (!strcmp(v, thumb[i].vrm)) {
			snprintf(out, cap, "%s", thumb[i].unity);
			return;
		}
	snprintf(out, cap, "%s", v);
	if (out[0] >= 'a' && out[0] <= 'z')
		out[0] = (char)(out[0] - 'a' + 'A');
}

static double units_to_m(int units)
{
	switch (units) {
	case 1: return 0.01;
	case 2: return 0.001;
	case 3: return 0.0254;
	case 4: return 0.056444;
	default: return 1.0;
	}
}

/* p: our axes (right-handed, Y up) to Unity's */
static void pos_unity(const vmc_slot *v, const double p[3], float o[3])
{
	o[0] = (float)(v->mirror_x ? -p[0] : p[0]);
	o[1] = (float)p[1];
	o[2] = (float)(v->mirror_x ? p[2] : -p[2]);
}

/* q (w x y z) to Unity's (x y z w) under the same mirror */
static void rot_unity(const vmc_slot *v, const double q[4], float o[4])
{
	if (v->mirror_x) {
		o[0] = (float)q[1];
		o[1] = (float)-q[2];
		o[2] = (float)-q[3];
	} else {
		o[0] = (float)-q[1];
		o[1] = (float)-q[2];
		o[2] = (float)q[3];
	}
	o[3] = (float)q[0];
}

static void put_f(uint8_t *p, float f)
{
	uint32_t u;
	memcpy(&u, &f, 4);
	u = htonl(u);
	memcpy(p, &u, 4);
}

/* --------------------------------------------------------- the bundle */

static int add_pos(lo_bundle b, const char *path, const char *name, size_t *off, size_t *at)
{
	lo_message m = lo_message_new();
	if (!m)
		return -1;
	lo_message_add_string(m, name);
	for (int i = 0; i < 6; i++)
		lo_message_add_float(m, 0.0f);
	lo_message_add_float(m, 1.0f); /* w */
	size_t ml = lo_message_length(m, path);
	/* the element: its int32 size, then the message; the 7 floats are
	 * its last 28 bytes */
	*off = *at + 4 + ml - 28;
	*at += 4 + ml;
	return lo_bundle_add_message(b, path, m);
}

static int build(out_vmc *o, vmc_slot *v, const rd_stream *s)
{
	const rt_skeleton *t = &s->rig.tgt;
	rt_humanoid_map hm;
	rt_err e;
	v->ok = 0;
	v->gen = s->tgt_gen;
	if (rt_humanoid_guess(t, NULL, s->name, &hm, &e)) {
		snprintf(v->why, sizeof v->why, "%s", e.msg);
		o->not_humanoid++;
		return -1;
	}
	/* global rest positions: the skeleton's rest has no rotations */
	double rest[RT_MAX_JOINTS][3];
	int bone_of[RT_MAX_JOINTS];
	for (int j = 0; j < t->njoints; j++) {
		const rt_joint *J = &t->joints[j];
		bone_of[j] = -1;
		for (int i = 0; i < 3; i++)
			rest[j][i] = (J->parent >= 0 ? rest[J->parent][i] : 0) + J->offset[i];
	}
	for (int b = 0; b < RT_HB_COUNT; b++)
		if (hm.joint[b] >= 0)
			bone_of[hm.joint[b]] = b;
	v->to_m = units_to_m(s->units);
	const int l = hm.joint[RT_HB_LEFT_UPPER_LEG], r = hm.joint[RT_HB_RIGHT_UPPER_LEG];
	/* facing +Z (right-handed, Y up), the body's left is +X */
	v->mirror_x = l >= 0 && r >= 0 ? rest[l][0] > rest[r][0] : 1;

	lo_bundle b = lo_bundle_new(LO_TT_IMMEDIATE);
	if (!b)
		goto nomem;
	size_t at = 16; /* "#bundle\0" and the time tag */
	size_t root_off;
	int rc = add_pos(b, "/VMC/Ext/Root/Pos", VMC_ROOT_NAME, &root_off, &at);
	v->nbones = 0;
	for (int hb = 0; hb < RT_HB_COUNT && !rc; hb++) {
		const int j = hm.joint[hb];
		if (j < 0)
			continue;
		int p = t->joints[j].parent;
		while (p >= 0 && bone_of[p] < 0)
			p = t->joints[p].parent;
		if (hb != RT_HB_HIPS && p < 0)
			continue; /* not under the hips: no place in Unity's tree */
		char nm[40];
		unity_name(hb, nm, sizeof nm);
		v->joint[v->nbones] = j;
		v->pjoint[v->nbones] = hb == RT_HB_HIPS ? -1 : p;
		rc = add_pos(b, "/VMC/Ext/Bone/Pos", nm, &v->off[v->nbones], &at);
		v->nbones++;
	}
	lo_message ok = lo_message_new(), tm = lo_message_new();
	if (!ok || !tm) {
		if (ok)
			lo_message_free(ok);
		if (tm)
			lo_message_free(tm);
		lo_bundle_free_recursive(b);
		goto nomem;
	}
	lo_message_add_int32(ok, 1);
	at += 4 + lo_message_length(ok, "/VMC/Ext/OK");
	rc |= lo_bundle_add_message(b, "/VMC/Ext/OK", ok);
	lo_message_add_float(tm, 0.0f);
	v->off_t = at + 4 + lo_message_length(tm, "/VMC/Ext/T") - 4;
	at += 4 + lo_message_length(tm, "/VMC/Ext/T");
	rc |= lo_bundle_add_message(b, "/VMC/Ext/T", tm);
	size_t len = lo_bundle_length(b);
	if (rc || len != at) {
		lo_bundle_free_recursive(b);
		snprintf(v->why, sizeof v->why,
		         "liblo could not build the bundle (%zu bytes, %zu expected)", len, at);
		return -1;
	}
	if (len > v->cap) {
		uint8_t *nb = realloc(v->buf, len);
		if (!nb) {
			lo_bundle_free_recursive(b);
			goto nomem;
		}
		v->buf = nb;
		v->cap = len;
	}
	size_t got = len;
	if (!lo_bundle_serialise(b, v->buf, &got) || got != len) {
		lo_bundle_free_recursive(b);
		snprintf(v->why, sizeof v->why, "liblo could not serialise the bundle");
		return -1;
	}
	lo_bundle_free_recursive(b);
	v->len = len;
	(void)root_off; /* the root stays at the origin, unrotated: as built */
	/* the bones' rest offsets (constant): written once */
	for (int k = 0; k < v->nbones; k++) {
		const int j = v->joint[k], p = v->pjoint[k];
		if (p < 0)
			continue;
		double d[3];
		for (int i = 0; i < 3; i++)
			d[i] = (rest[j][i] - rest[p][i]) * v->to_m;
		float f[3];
		pos_unity(v, d, f);
		for (int i = 0; i < 3; i++)
			put_f(v->buf + v->off[k] + 4 * (size_t)i, f[i]);
	}
	v->ok = 1;
	v->why[0] = 0;
	return 0;
nomem:
	snprintf(v->why, sizeof v->why, "out of memory for its VMC bundle");
	return -1;
}

/* --------------------------------------------------------- targets */

static int target_open(vmc_target *t, rt_err *err)
{
	char h[256], pt[16];
	if (rd_split_hostport(t->to, h, sizeof h, pt, sizeof pt, err))
		return RT_ERR_PARSE;
	struct addrinfo hints = {.ai_socktype = SOCK_DGRAM}, *res = NULL;
	int gai = getaddrinfo(h[0] ? h : "127.0.0.1", pt, &hints, &res);
	if (gai || !res)
		return rt_err_set(err, RT_ERR_IO, "vmc-out %s: %s: %s", t->name[0] ? t->name : "",
		                  t->to, gai ? gai_strerror(gai) : "no address");
	t->fd = socket(res->ai_family, SOCK_DGRAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
	if (t->fd < 0) {
		freeaddrinfo(res);
		return rt_err_set(err, RT_ERR_IO, "vmc-out %s: socket: %s", t->to, strerror(errno));
	}
	memcpy(&t->addr, res->ai_addr, res->ai_addrlen);
	t->alen = res->ai_addrlen;
	freeaddrinfo(res);
	return 0;
}

static void targets_close(vmc_target *t, int n)
{
	for (int i = 0; i < n; i++)
		if (t[i].fd >= 0) {
			close(t[i].fd);
			t[i].fd = -1;
		}
}

/* The Marionettes of cfg into t (opened); the count, or -1 with err. */
static int targets_from(const rd_config *cfg, vmc_target *t, rt_err *err)
{
	int n = 0;
	if (cfg->vmc_out[0]) {
		memset(&t[n], 0, sizeof t[n]);
		t[n].fd = -1;
		snprintf(t[n].to, sizeof t[n].to, "%s", cfg->vmc_out);
		n++;
	}
	for (int i = 0; i < cfg->nvmc_out; i++) {
		const rd_vmc_out_def *c = &cfg->vmc_outs[i];
		memset(&t[n], 0, sizeof t[n]);
		t[n].fd = -1;
		snprintf(t[n].name, sizeof t[n].name, "%s", c->name);
		snprintf(t[n].to, sizeof t[n].to, "%s", c->to);
		snprintf(t[n].profile, sizeof t[n].profile, "%s", c->profile);
		snprintf(t[n].stream, sizeof t[n].stream, "%s", c->stream);
		n++;
	}
	for (int i = 0; i < n; i++)
		if (target_open(&t[i], err)) {
			targets_close(t, n);
			return -1;
		}
	return n;
}

static int wants(const vmc_target *t, const rd_stream *s)
{
	return (!t->profile[0] || !strcmp(t->profile, s->profile)) &&
	       (!t->stream[0] || !strcmp(t->stream, s->name));
}

/* --------------------------------------------------------- the adapter */

static void vmc_stream_changed(void *self, rd_stream *s);

static int vmc_open(void *self, rd_daemon *d, const rd_config *cfg, rt_err *err)
{
	out_vmc *o = self;
	o->d = d;
	o->t0 = rt_now_ns();
	for (int i = 0; i < VMC_MAX_TARGETS; i++)
		o->t[i].fd = -1;
	int n = targets_from(cfg, o->t, err);
	if (n < 0)
		return RT_ERR_IO;
	o->nt = n;
	o->slot = calloc((size_t)d->max_streams, sizeof *o->slot);
	if (!o->slot)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for VMC out");
	char ab[80];
	for (int i = 0; i < o->nt; i++)
		rd_log(RD_LOG_INFO, "vmc-out%s%s: sending to %s", o->t[i].name[0] ? " " : "",
		       o->t[i].name, rd_addr_str(&o->t[i].addr, o->t[i].alen, ab, sizeof ab));
	return 0;
}

static void vmc_close(void *self)
{
	out_vmc *o = self;
	targets_close(o->t, o->nt);
	if (o->slot && o->d)
		for (int i = 0; i < o->d->max_streams; i++)
			free(o->slot[i].buf);
	free(o->slot);
	o->slot = NULL;
}

static void vmc_reload(void *self, const rd_config *cfg)
{
	out_vmc *o = self;
	vmc_target nt[VMC_MAX_TARGETS];
	rt_err err;
	int n = targets_from(cfg, nt, &err);
	if (n < 0) {
		rd_log(RD_LOG_ERR, "reload: %s; the VMC Marionettes stay as they were", err.msg);
		return;
	}
	/* counters follow a Marionette that stays (same name and address) */
	for (int i = 0; i < n; i++)
		for (int k = 0; k < o->nt; k++)
			if (!strcmp(nt[i].name, o->t[k].name) && !strcmp(nt[i].to, o->t[k].to)) {
				nt[i].bundles = o->t[k].bundles;
				nt[i].send_errors = o->t[k].send_errors;
			}
	targets_close(o->t, o->nt);
	memcpy(o->t, nt, sizeof nt[0] * (size_t)n);
	o->nt = n;
	/* streams rigged while there was no Marionette have no bundle yet */
	for (int i = 0; i < o->d->max_streams; i++) {
		rd_stream *s = o->d->streams[i];
		if (s && s->rigged && o->slot[i].gen != s->tgt_gen)
			vmc_stream_changed(o, s);
	}
}

static void vmc_stream_changed(void *self, rd_stream *s)
{
	out_vmc *o = self;
	vmc_slot *v = &o->slot[s->idx];
	v->ok = 0;
	v->gen = 0;
	if (!s->rigged || !o->nt)
		return;
	if (build(o, v, s))
		rd_log(RD_LOG_WARNING, "stream %s: not sent over VMC: %s", s->name, v->why);
	else
		rd_log(RD_LOG_INFO, "stream %s: VMC out: %d humanoid bones", s->name, v->nbones);
}

static int vmc_publish(void *self, rd_stream *s, uint64_t seq, int64_t capture_ns, int64_t rx_ns)
{
	(void)seq;
	(void)capture_ns;
	(void)rx_ns;
	out_vmc *o = self;
	if (!o->nt)
		return 0;
	vmc_slot *v = &o->slot[s->idx];
	if (!v->ok || v->gen != s->tgt_gen)
		return 0;
	int any = 0;
	for (int i = 0; i < o->nt && !any; i++)
		any = wants(&o->t[i], s);
	if (!any)
		return 0;
	const rt_skeleton *t = &s->rig.tgt;
	double gp[RT_MAX_JOINTS][3], gr[RT_MAX_JOINTS][4];
	rt_skel_fk(t, s->tgt_frame, gp, gr, NULL);
	for (int k = 0; k < v->nbones; k++) {
		const int j = v->joint[k], p = v->pjoint[k];
		double q[4];
		float f[4];
		if (p < 0) {
			/* Hips: under the root, which is the origin */
			double x[3] = {gp[j][0] * v->to_m, gp[j][1] * v->to_m, gp[j][2] * v->to_m};
			pos_unity(v, x, f);
			for (int i = 0; i < 3; i++)
				put_f(v->buf + v->off[k] + 4 * (size_t)i, f[i]);
			memcpy(q, gr[j], sizeof q);
		} else {
			double c[4];
			rt_qconj(c, gr[p]);
			rt_qmul(q, c, gr[j]);
		}
		rot_unity(v, q, f);
		for (int i = 0; i < 4; i++)
			put_f(v->buf + v->off[k] + 12 + 4 * (size_t)i, f[i]);
	}
	put_f(v->buf + v->off_t, (float)((double)(rt_now_ns() - o->t0) * 1e-9));
	int n = 0;
	for (int i = 0; i < o->nt; i++) {
		vmc_target *m = &o->t[i];
		if (!wants(m, s))
			continue;
		ssize_t w = sendto(m->fd, v->buf, v->len, MSG_DONTWAIT,
		                   (const struct sockaddr *)&m->addr, m->alen);
		if (w == (ssize_t)v->len) {
			m->bundles++;
			n++;
		} else {
			m->send_errors++;
		}
	}
	o->bundles += (uint64_t)n;
	return n;
}

static int vmc_receivers(void *self, const rd_stream *s)
{
	out_vmc *o = self;
	int n = 0;
	for (int i = 0; i < o->nt; i++)
		if (!s || (wants(&o->t[i], s) && o->slot[s->idx].ok))
			n++;
	return n;
}

static void vmc_report(void *self, FILE *f, int part, int counters)
{
	out_vmc *o = self;
	if (part != RD_REPORT_TAIL || !o->nt)
		return;
	char ab[80];
	if (counters) {
		fprintf(f, "vmc_out_bundles %llu\n", (unsigned long long)o->bundles);
		fprintf(f, "vmc_out_not_humanoid %llu\n", (unsigned long long)o->not_humanoid);
		for (int i = 0; i < o->nt; i++) {
			fprintf(f, "vmc_out_bundles{to=\"%s\"} %llu\n", o->t[i].to,
			        (unsigned long long)o->t[i].bundles);
			fprintf(f, "vmc_out_send_errors{to=\"%s\"} %llu\n", o->t[i].to,
			        (unsigned long long)o->t[i].send_errors);
		}
		return;
	}
	fprintf(
	    f, "vmc out: %d Marionette%s, %llu bundles, %llu target skeletons without a humanoid\n",
	    o->nt, o->nt == 1 ? "" : "s", (unsigned long long)o->bundles,
	    (unsigned long long)o->not_humanoid);
	for (int i = 0; i < o->nt; i++) {
		const vmc_target *t = &o->t[i];
		fprintf(f, "  vmc-out %s -> %s%s%s%s%s: %llu bundles, %llu send errors\n",
		        t->name[0] ? t->name : "(--vmc-out)",
		        rd_addr_str(&t->addr, t->alen, ab, sizeof ab),
		        t->profile[0] ? ", profile " : "", t->profile,
		        t->stream[0] ? ", stream " : "", t->stream, (unsigned long long)t->bundles,
		        (unsigned long long)t->send_errors);
	}
	for (int i = 0; i < o->d->max_streams; i++) {
		const rd_stream *s = o->d->streams[i];
		if (s && s->rigged && o->slot[i].gen == s->tgt_gen && !o->slot[i].ok)
			fprintf(f, "  stream %s: not sent over VMC: %s\n", s->name, o->slot[i].why);
	}
}

const rd_output_ops rd_output_vmc = {
    .name = "vmc",
    .size = sizeof(out_vmc),
    .open = vmc_open,
    .close = vmc_close,
    .reload = vmc_reload,
    .stream_changed = vmc_stream_changed,
    .publish = vmc_publish,
    .receivers = vmc_receivers,
    .report = vmc_report,
};
