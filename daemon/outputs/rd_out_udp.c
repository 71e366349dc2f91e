/* retargetd: the UDP protocol's publisher — subscribers (PROTOCOL.md
 * section 3).
 *
 * Verification. A Subscribe from an address that is not a verified
 * subscriber, or whose cookie is not one this daemon made for that address
 * (rd_cookie.c), gets exactly one Cookie packet back and nothing else —
 * and only if the Cookie is smaller than the Subscribe that asked for it
 * (clients pad the first Subscribe to RTW_SUBSCRIBE_MIN bytes), so a
 * forged source address can never be used to amplify traffic. The daemon
 * keeps no state for unverified addresses. A Subscribe that echoes a valid
 * cookie creates the subscription (or refreshes it: every Subscribe is a
 * heartbeat); a verified subscriber keeps its cookie for as long as it
 * heartbeats, so the cookie's own expiry never interrupts a live stream.
 *
 * Publishing. Before its first pose of a stream, and whenever the stream's
 * target skeleton changes, a subscriber gets the stream's TargetSkeleton
 * (sent_gen tracks which one it has). Poses are encoded once per content
 * kind per frame and the same datagrams go to every subscriber of that
 * kind, batched through sendmmsg.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rd_output.h"
#include "rd_stream.h"
#include "rd_udp.h"
#include "rt_solver.h" /* rt_now_ns */

#define RD_POSE_PARTS 8 /* a pose of 128 joints needs 3 */
#define RD_TGT_PARTS 24 /* a target skeleton of 128 long names ~ 12 */

typedef struct rd_sub {
	int used;
	struct sockaddr_storage addr;
	socklen_t alen;
	uint64_t cookie;
	uint32_t content; /* RETARGETD__V1__CONTENT__* bits */
	int nstreams;	  /* 0: all */
	char streams[RTW_MAX_SUB_STREAMS][RTW_MAX_NAME + 1];
	int64_t since_ns, last_hb_ns;
	uint64_t poses, datagrams, targets, send_errors, heartbeats;
	int64_t last_error_ns, last_resend_ns;
	uint64_t *sent_gen;  /* [max_streams] tgt_gen of the skeleton last sent */
	uint64_t *match_gen; /* [max_streams] stream gen match[] was computed for */
	uint8_t *match;
} rd_sub;

/* A stream's TargetSkeleton, encoded once per target (tgt_gen). */
typedef struct tgt_slot {
	uint64_t gen; /* the tgt_gen encoded; 0: none */
	int parts;
	size_t len[RD_TGT_PARTS];
	uint8_t (*dgram)[RTW_MAX_DATAGRAM];
} tgt_slot;

typedef struct out_udp {
	rd_daemon *d;
	rd_udp *u;
	rd_sub *subs;
	int sub_cap, nsubs;
	uint64_t subs_refused, subs_expired, subs_total, subs_left;
	rd_ratelimit rl_sub;
	tgt_slot *tgt; /* [max_streams] */
	/* pose parts of the stream being published, per content (1..3) */
	int pose_n[4];
	size_t pose_len[4][RD_POSE_PARTS];
	uint8_t pose_buf[4][RD_POSE_PARTS][RTW_MAX_DATAGRAM];
} out_udp;

static const tgt_slot *target_of(out_udp *d, const rd_stream *s)
{
	const tgt_slot *t = &d->tgt[s->idx];
	return t->dgram && t->gen == s->tgt_gen ? t : NULL;
}

/* --------------------------------------------------- target skeleton */

typedef struct tgt_emit {
	tgt_slot *t;
	int overflow;
} tgt_emit;

static int emit_tgt(void *ctx, const uint8_t *dg, size_t len)
{
	tgt_emit *e = ctx;
	tgt_slot *t = e->t;
	if (t->parts >= RD_TGT_PARTS) {
		e->overflow = 1;
		return 1;
	}
	memcpy(t->dgram[t->parts], dg, len);
	t->len[t->parts++] = len;
	return 0;
}

/* Encode the stream's TargetSkeleton once per rig: it is sent to every
 * subscriber on subscribing and whenever it changes, always the same
 * bytes. */
static int encode_target(tgt_slot *slot, const rd_stream *s, rt_err *err)
{
	const rt_skeleton *t = &s->rig.tgt;
	const int n = t->njoints;
	static Retargetd__V1__Joint jv[RTW_MAX_JOINTS];
	static Retargetd__V1__Joint *jp[RTW_MAX_JOINTS];
	static char ord[RTW_MAX_JOINTS][4];
	static char *ordp[RTW_MAX_JOINTS];
	static protobuf_c_boolean haspos[RTW_MAX_JOINTS], hasend[RTW_MAX_JOINTS];
	static float endoff[RTW_MAX_JOINTS * 3];
	int any_end = 0;
	for (int j = 0; j < n; j++) {
		const rt_joint *J = &t->joints[j];
		/* back to the stream's axes: subscribers get what the sender
		 * announced in */
		double o[3] = {J->offset[0], J->offset[1], J->offset[2]};
		if (s->up_z)
			rd_from_yup(o);
		Retargetd__V1__Joint ji = RETARGETD__V1__JOINT__INIT;
		ji.name = (char *)J->name;
		ji.parent = J->parent;
		ji.ox = (float)o[0];
		ji.oy = (float)o[1];
		ji.oz = (float)o[2];
		jv[j] = ji;
		jp[j] = &jv[j];
		int k = 0;
		for (int c = 0; c < J->nchan && k < 3; c++)
			if (J->chan[c] >= RT_CH_XROT)
				ord[j][k++] = (char)('X' + (J->chan[c] - RT_CH_XROT));
		ord[j][k] = 0;
		ordp[j] = ord[j];
		haspos[j] = rt_joint_has_pos(J);
		/* the End Sites of the target: a target file's all (the
		 * rig only uses those the sender has too), the sender's own
		 * (scaled) otherwise */
		const int he = s->tgt_has_end[j];
		hasend[j] = he;
		for (int i = 0; i < 3; i++)
			endoff[3 * j + i] = s->tgt_end[j][i];
		any_end |= he;
	}

	Retargetd__V1__TargetSkeleton ts = RETARGETD__V1__TARGET_SKELETON__INIT;
	ts.stream = (char *)s->name;
	ts.skeleton_hash = s->tgt_hash;
	ts.units = (Retargetd__V1__Units)s->units;
	ts.up = (Retargetd__V1__UpAxis)s->up;
	ts.njoints = (uint32_t)n;
	ts.first = 0;
	ts.n_joints = (size_t)n;
	ts.joints = jp;
	ts.n_rotation_order = (size_t)n;
	ts.rotation_order = ordp;
	ts.n_has_position = (size_t)n;
	ts.has_position = haspos;
	ts.frame_time = s->frame_time;
	if (any_end) {
		ts.n_has_end = (size_t)n;
		ts.has_end = hasend;
		ts.n_end_offsets = (size_t)n * 3;
		ts.end_offsets = endoff;
	}
	rtw_packet p;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_TARGET;
	p.target = &ts;

	slot->parts = 0;
	tgt_emit e = {.t = slot};
	int rc = rtw_split(&p, emit_tgt, &e);
	if (rc || e.overflow)
		return rt_err_set(err, RT_ERR_LIMIT,
				  "stream %s: the target skeleton does not fit %d datagrams", s->name,
				  RD_TGT_PARTS);
	return 0;
}

#define CONTENT_ALL (RETARGETD__V1__CONTENT__CONTENT_ROTATIONS | RETARGETD__V1__CONTENT__CONTENT_POSITIONS)

static int alloc_slots(out_udp *d, int from, int to, rt_err *err)
{
	for (int i = from; i < to; i++) {
		rd_sub *u = &d->subs[i];
		memset(u, 0, sizeof *u);
		u->sent_gen = calloc((size_t)d->d->max_streams, sizeof *u->sent_gen);
		u->match_gen = calloc((size_t)d->d->max_streams, sizeof *u->match_gen);
		u->match = calloc((size_t)d->d->max_streams, 1);
		if (!u->sent_gen || !u->match_gen || !u->match)
			return rt_err_set(err, RT_ERR_NOMEM, "out of memory for subscribers");
	}
	return 0;
}

static int subs_init(out_udp *d, rt_err *err)
{
	d->sub_cap = d->d->cfg.max_subscribers > 0 ? d->d->cfg.max_subscribers : 1;
	d->subs = calloc((size_t)d->sub_cap, sizeof *d->subs);
	if (!d->subs)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for subscribers");
	return alloc_slots(d, 0, d->sub_cap, err);
}

static void free_slot(rd_sub *u)
{
	free(u->sent_gen);
	free(u->match_gen);
	free(u->match);
}

static void subs_free(out_udp *d)
{
	for (int i = 0; i < d->sub_cap; i++)
		free_slot(&d->subs[i]);
	free(d->subs);
	d->subs = NULL;
	d->sub_cap = 0;
}

static void udp_reload(void *self, const rd_config *cfg)
{
	out_udp *d = self;
	(void)cfg; /* d->d->cfg is cfg by now */
	int want = d->d->cfg.max_subscribers;
	if (want <= d->sub_cap)
		return; /* a lower cap refuses new subscribers; nobody is cut off */
	rd_sub *n = realloc(d->subs, (size_t)want * sizeof *n);
	if (!n) {
		rd_log(RD_LOG_ERR, "max_subscribers %d: out of memory, keeping %d", want, d->sub_cap);
		return;
	}
	d->subs = n;
	rt_err err;
	if (alloc_slots(d, d->sub_cap, want, &err)) {
		rd_log(RD_LOG_ERR, "max_subscribers %d: %s", want, err.msg);
		for (int i = d->sub_cap; i < want; i++)
			free_slot(&d->subs[i]);
		return;
	}
	d->sub_cap = want;
}

static rd_sub *find(out_udp *d, const struct sockaddr_storage *a, socklen_t al)
{
	for (int i = 0; i < d->sub_cap; i++)
		if (d->subs[i].used && rd_addr_eq(&d->subs[i].addr, d->subs[i].alen, a, al))
			return &d->subs[i];
	return NULL;
}

static int wants(rd_sub *u, const rd_stream *s)
{
	if (u->match_gen[s->idx] != s->gen) {
		int m = u->nstreams == 0;
		for (int i = 0; i < u->nstreams && !m; i++)
			m = !strcmp(u->streams[i], s->name);
		u->match[s->idx] = (uint8_t)m;
		u->match_gen[s->idx] = s->gen;
	}
	return u->match[s->idx];
}

static void send_error(out_udp *d, const struct sockaddr_storage *to, socklen_t tl,
		       Retargetd__V1__Error__Code code, const char *msg)
{
	Retargetd__V1__Error e = RETARGETD__V1__ERROR__INIT;
	e.code = code;
	e.message = (char *)msg;
	rtw_packet p;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_ERROR;
	p.error = &e;
	rd_udp_reply(d->u, to, tl, &p, 0);
}

static void send_targets(out_udp *d, rd_sub *u, rd_stream *s)
{
	if (!s->rigged || u->sent_gen[s->idx] == s->tgt_gen)
		return;
	const tgt_slot *t = target_of(d, s);
	if (!t)
		return;
	for (int k = 0; k < t->parts; k++)
		rd_udp_queue(d->u, &u->addr, u->alen, t->dgram[k], t->len[k], &u->datagrams,
			     &u->send_errors);
	u->sent_gen[s->idx] = s->tgt_gen;
	u->targets++;
}

static const char *content_name(uint32_t c)
{
	switch (c & CONTENT_ALL) {
	case RETARGETD__V1__CONTENT__CONTENT_ROTATIONS: return "rotations";
	case RETARGETD__V1__CONTENT__CONTENT_POSITIONS: return "positions";
	}
	return "rotations+positions";
}

static void on_subscribe(void *self, const rtw_packet *p, const struct sockaddr_storage *from,
			 socklen_t flen, size_t dlen)
{
	out_udp *d = self;
	const Retargetd__V1__Subscribe *sb = p->subscribe;
	int64_t now = rt_now_ns(), now_s = now / 1000000000;
	char ab[80];
	rd_sub *u = find(d, from, flen);
	int ok = (u && sb->cookie && sb->cookie == u->cookie) ||
		 rd_cookie_check(&d->u->jar, (const struct sockaddr *)from, flen, now_s, sb->cookie);
	if (!ok) {
		if (sb->cookie)
			d->u->cookies_bad++;
		Retargetd__V1__Cookie c = RETARGETD__V1__COOKIE__INIT;
		c.cookie = rd_cookie_make(&d->u->jar, (const struct sockaddr *)from, flen, now_s);
		/* the expiry; clients heartbeat every third of it */
		c.heartbeat_ms = (uint32_t)d->d->cfg.subscriber_timeout_ms;
		rtw_packet r;
		rtw_packet_init(&r);
		r.body_case = RETARGETD__V1__PACKET__BODY_COOKIE;
		r.cookie = &c;
		/* strictly smaller than the request, or nothing */
		if (dlen > 1 && rd_udp_reply(d->u, from, flen, &r, dlen - 1))
			d->u->cookies_sent++;
		else
			d->u->bad[RD_BAD_SUBSCRIBE]++;
		return;
	}
	if (sb->client_version > RTW_VERSION) {
		d->u->bad[RD_BAD_SUBSCRIBE]++;
		send_error(d, from, flen, RETARGETD__V1__ERROR__CODE__BAD_VERSION,
			   "this daemon speaks protocol version 1");
		return;
	}
	int fresh = 0;
	if (!u) {
		if (d->nsubs >= d->d->cfg.max_subscribers) {
			d->subs_refused++;
			d->u->bad[RD_BAD_SUBSCRIBE]++;
			char msg[96];
			snprintf(msg, sizeof msg, "subscriber limit reached (max_subscribers = %d)",
				 d->d->cfg.max_subscribers);
			send_error(d, from, flen, RETARGETD__V1__ERROR__CODE__TOO_MANY_SUBSCRIBERS,
				   msg);
			rd_log_rl(&d->rl_sub, RD_LOG_WARNING, "subscriber %s refused: %s",
				  rd_addr_str(from, flen, ab, sizeof ab), msg);
			return;
		}
		for (int i = 0; i < d->sub_cap && !u; i++)
			if (!d->subs[i].used)
				u = &d->subs[i];
		if (!u)
			return; /* cannot happen: nsubs < cap */
		uint64_t *sg = u->sent_gen, *mg = u->match_gen;
		uint8_t *m = u->match;
		memset(u, 0, sizeof *u);
		u->sent_gen = sg;
		u->match_gen = mg;
		u->match = m;
		memset(sg, 0, sizeof *sg * (size_t)d->d->max_streams);
		memset(mg, 0, sizeof *mg * (size_t)d->d->max_streams);
		u->used = 1;
		u->addr = *from;
		u->alen = flen;
		u->since_ns = now;
		d->nsubs++;
		d->subs_total++;
		fresh = 1;
	}
	u->cookie = sb->cookie;
	u->last_hb_ns = now;
	u->heartbeats++;

	uint32_t content = sb->content & CONTENT_ALL;
	if (!content)
		content = CONTENT_ALL;
	int n = (int)sb->n_streams;
	int changed = fresh || content != u->content || n != u->nstreams;
	for (int i = 0; i < n && !changed; i++)
		changed = strcmp(u->streams[i], sb->streams[i]) != 0;
	if (changed) {
		u->content = content;
		u->nstreams = n;
		for (int i = 0; i < n; i++)
			snprintf(u->streams[i], sizeof u->streams[i], "%s", sb->streams[i]);
		memset(u->match_gen, 0, sizeof *u->match_gen * (size_t)d->d->max_streams);
		char list[256] = "all";
		for (int i = 0, off = 0; i < n; i++) {
			int w = snprintf(list + off, sizeof list - (size_t)off, "%s%s", i ? "," : "",
					 u->streams[i]);
			if (w < 0 || (size_t)w >= sizeof list - (size_t)off)
				break; /* truncated: a log line, not a record */
			off += w;
		}
		rd_log(RD_LOG_INFO, "subscriber %s: %s, streams %s",
		       rd_addr_str(from, flen, ab, sizeof ab), content_name(content), list);
	}
	/* resend_targets: at most once a second (PROTOCOL.md 3.8) */
	int resend = sb->resend_targets && now - u->last_resend_ns >= 1000000000LL;
	if (resend)
		u->last_resend_ns = now;
	if (changed || resend) {
		memset(u->sent_gen, 0, sizeof *u->sent_gen * (size_t)d->d->max_streams);
		for (int i = 0; i < d->d->max_streams; i++) {
			rd_stream *s = d->d->streams[i];
			if (s && wants(u, s))
				send_targets(d, u, s);
		}
	}
	rd_udp_flush(d->u);
	if (changed) {
		/* informational: named streams not announced now (they are
		 * kept, and flow once announced) */
		char msg[200];
		size_t off = 0;
		msg[0] = 0;
		for (int i = 0; i < u->nstreams; i++) {
			if (rd_stream_find(d->d, u->streams[i]))
				continue;
			int w = snprintf(msg + off, sizeof msg - off, "%s%s", off ? ", " : "not announced now: ",
					 u->streams[i]);
			if (w < 0 || (size_t)w >= sizeof msg - off)
				break;
			off += (size_t)w;
		}
		if (off)
			send_error(d, from, flen, RETARGETD__V1__ERROR__CODE__UNKNOWN_STREAM, msg);
	}
}

static void on_bad(void *self, const struct sockaddr_storage *from, socklen_t flen, int reason)
{
	out_udp *d = self;
	rd_sub *u = find(d, from, flen);
	if (!u)
		return; /* never an Error to an address that is not verified */
	int64_t now = rt_now_ns();
	if (now - u->last_error_ns < 1000000000LL)
		return;
	u->last_error_ns = now;
	char msg[96];
	snprintf(msg, sizeof msg, "datagram dropped: %s", rd_bad_name(reason));
	send_error(d, from, flen, RETARGETD__V1__ERROR__CODE__MALFORMED, msg);
}

static void remove_sub(out_udp *d, rd_sub *u)
{
	u->used = 0;
	d->nsubs--;
}

static void on_unsubscribe(void *self, const rtw_packet *p, const struct sockaddr_storage *from,
			   socklen_t flen)
{
	out_udp *d = self;
	rd_sub *u = find(d, from, flen);
	char ab[80];
	if (!u || !p->unsubscribe->cookie || p->unsubscribe->cookie != u->cookie) {
		d->u->bad[RD_BAD_SUBSCRIBE]++;
		return;
	}
	rd_log(RD_LOG_INFO, "subscriber %s left (%llu poses)", rd_addr_str(from, flen, ab, sizeof ab),
	       (unsigned long long)u->poses);
	d->subs_left++;
	remove_sub(d, u);
}

static void udp_tick(void *self, int64_t now)
{
	out_udp *d = self;
	const int64_t to = (int64_t)d->d->cfg.subscriber_timeout_ms * 1000000;
	char ab[80];
	for (int i = 0; i < d->sub_cap; i++) {
		rd_sub *u = &d->subs[i];
		if (!u->used || now - u->last_hb_ns < to)
			continue;
		rd_log(RD_LOG_NOTICE, "subscriber %s expired: no heartbeat for %d ms (%llu poses)",
		       rd_addr_str(&u->addr, u->alen, ab, sizeof ab), d->d->cfg.subscriber_timeout_ms,
		       (unsigned long long)u->poses);
		d->subs_expired++;
		remove_sub(d, u);
	}
}

static void udp_stream_changed(void *self, rd_stream *s)
{
	out_udp *d = self;
	if (!s->rigged)
		return;
	tgt_slot *t = &d->tgt[s->idx];
	rt_err err;
	if (!t->dgram && !(t->dgram = calloc(RD_TGT_PARTS, sizeof *t->dgram))) {
		rd_log(RD_LOG_ERR, "stream %s: out of memory for its target skeleton", s->name);
		return;
	}
	t->gen = 0;
	if (encode_target(t, s, &err)) {
		rd_log(RD_LOG_ERR, "%s", err.msg);
		return;
	}
	t->gen = s->tgt_gen;
	for (int i = 0; i < d->sub_cap; i++) {
		rd_sub *u = &d->subs[i];
		if (u->used && wants(u, s))
			send_targets(d, u, s);
	}
	rd_udp_flush(d->u);
}

/* ----------------------------------------------------------- publishing */

typedef struct pose_emit {
	out_udp *d;
	int kind;
} pose_emit;

static int emit_pose(void *ctx, const uint8_t *dg, size_t len)
{
	pose_emit *e = ctx;
	out_udp *d = e->d;
	int k = e->kind;
	if (d->pose_n[k] >= RD_POSE_PARTS)
		return 1;
	memcpy(d->pose_buf[k][d->pose_n[k]], dg, len);
	d->pose_len[k][d->pose_n[k]++] = len;
	return 0;
}

static int encode_pose(out_udp *d, rd_stream *s, int kind, uint64_t seq, int64_t capture_ns,
		       int64_t rx_ns, int64_t pub_ns)
{
	const int nj = s->rig.tgt.njoints;
	Retargetd__V1__SolverFigures sf = RETARGETD__V1__SOLVER_FIGURES__INIT;
	sf.iterations = (uint32_t)s->last.iterations;
	sf.stress = (float)s->last.stress;
	sf.solve_us = (float)s->last.solve_us;
	sf.deadline_hit = s->last.deadline_hit;
	sf.flips_repaired = (uint32_t)s->last.flips_repaired;
	sf.converged = s->last.converged;
	Retargetd__V1__Pose po = RETARGETD__V1__POSE__INIT;
	po.stream = s->name;
	po.skeleton_hash = s->tgt_hash;
	po.sequence = seq;
	po.capture_ns = capture_ns;
	po.receive_ns = rx_ns;
	po.publish_ns = pub_ns;
	po.njoints = (uint32_t)nj;
	po.first = 0;
	po.root_x = s->out_root[0];
	po.root_y = s->out_root[1];
	po.root_z = s->out_root[2];
	if (kind & RETARGETD__V1__CONTENT__CONTENT_ROTATIONS) {
		po.n_rotations = (size_t)nj * 4;
		po.rotations = s->out_rot;
	}
	if (kind & RETARGETD__V1__CONTENT__CONTENT_POSITIONS) {
		po.n_positions = (size_t)nj * 3;
		po.positions = s->out_pos;
	}
	po.solver = &sf;
	po.session = s->session;
	rtw_packet p;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_POSE;
	p.pose = &po;
	d->pose_n[kind] = 0;
	pose_emit e = {.d = d, .kind = kind};
	return rtw_split(&p, emit_pose, &e);
}

static int udp_publish(void *self, rd_stream *s, uint64_t seq, int64_t capture_ns, int64_t rx_ns)
{
	out_udp *d = self;
	int want = 0, sent = 0;
	for (int i = 0; i < d->sub_cap; i++) {
		rd_sub *u = &d->subs[i];
		if (u->used && wants(u, s))
			want |= 1 << u->content;
	}
	if (!want)
		return 0;
	int64_t pub = rt_now_ns();
	for (int k = 1; k <= 3; k++)
		if ((want & (1 << k)) && encode_pose(d, s, k, seq, capture_ns, rx_ns, pub)) {
			d->pose_n[k] = 0;
			rd_log_rl(&d->d->rl_stream, RD_LOG_ERR, "stream %s: a pose does not fit %d datagrams",
				  s->name, RD_POSE_PARTS);
		}
	for (int i = 0; i < d->sub_cap; i++) {
		rd_sub *u = &d->subs[i];
		if (!u->used || !wants(u, s))
			continue;
		int k = (int)u->content;
		if (!d->pose_n[k])
			continue;
		send_targets(d, u, s);
		for (int j = 0; j < d->pose_n[k]; j++)
			rd_udp_queue(d->u, &u->addr, u->alen, d->pose_buf[k][j], d->pose_len[k][j],
				     &u->datagrams, &u->send_errors);
		u->poses++;
		sent++;
	}
	rd_udp_flush(d->u);
	return sent;
}

/* ----------------------------------------------------------- adapter */

static int udp_open(void *self, rd_daemon *dd, const rd_config *cfg, rt_err *err)
{
	out_udp *d = self;
	(void)cfg; /* max_subscribers, subscriber_timeout_ms: read live */
	d->d = dd;
	rd_ratelimit rl = RD_RATELIMIT_INIT(10, 10000);
	d->rl_sub = rl;
	d->tgt = calloc((size_t)dd->max_streams, sizeof *d->tgt);
	if (!d->tgt)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for subscribers");
	int rc = subs_init(d, err);
	if (rc)
		return rc;
	if ((rc = rd_udp_get(dd, &d->u, err)))
		return rc;
	d->u->subs = (rd_udp_subscriber_hooks){
		.ctx = d, .subscribe = on_subscribe, .unsubscribe = on_unsubscribe, .bad = on_bad};
	return 0;
}

static void udp_close(void *self)
{
	out_udp *d = self;
	if (d->u)
		d->u->subs = (rd_udp_subscriber_hooks){0};
	if (d->subs)
		subs_free(d);
	if (d->tgt)
		for (int i = 0; i < d->d->max_streams; i++)
			free(d->tgt[i].dgram);
	free(d->tgt);
	d->tgt = NULL;
}

static int udp_receivers(void *self, const rd_stream *s)
{
	out_udp *d = self;
	if (!s)
		return d->nsubs;
	int n = 0;
	for (int k = 0; k < d->sub_cap; k++)
		if (d->subs[k].used && wants(&d->subs[k], s))
			n++;
	return n;
}

static double ago_s(int64_t now, int64_t t) { return (double)(now - t) * 1e-9; }

static void udp_report(void *self, FILE *f, int part, int counters)
{
	out_udp *d = self;
	char ab[80];
	if (part == RD_REPORT_HEAD) {
		if (!counters)
			return;
#define C(name, v) fprintf(f, "%s %llu\n", name, (unsigned long long)(v))
		C("subscribers", d->nsubs);
		C("subscribers_total", d->subs_total);
		C("subscribers_refused", d->subs_refused);
		C("subscribers_expired", d->subs_expired);
		C("subscribers_left", d->subs_left);
#undef C
		return;
	}
	if (counters) {
		for (int i = 0; i < d->sub_cap; i++) {
			rd_sub *u = &d->subs[i];
			if (!u->used)
				continue;
			const char *a = rd_addr_str(&u->addr, u->alen, ab, sizeof ab);
			fprintf(f, "sub.%s.content %u\n", a, u->content);
			fprintf(f, "sub.%s.poses %llu\n", a, (unsigned long long)u->poses);
			fprintf(f, "sub.%s.datagrams %llu\n", a, (unsigned long long)u->datagrams);
			fprintf(f, "sub.%s.targets %llu\n", a, (unsigned long long)u->targets);
			fprintf(f, "sub.%s.send_errors %llu\n", a, (unsigned long long)u->send_errors);
		}
		return;
	}
	int64_t now = rt_now_ns();
	fprintf(f,
		"\nsubscribers: %d (max %d); %llu total, %llu refused, %llu expired, %llu unsubscribed\n",
		d->nsubs, d->d->cfg.max_subscribers, (unsigned long long)d->subs_total,
		(unsigned long long)d->subs_refused, (unsigned long long)d->subs_expired,
		(unsigned long long)d->subs_left);
	for (int i = 0; i < d->sub_cap; i++) {
		rd_sub *u = &d->subs[i];
		if (!u->used)
			continue;
		const char *c = u->content == 1 ? "rotations" : u->content == 2 ? "positions"
										 : "rotations+positions";
		fprintf(f, "  %s: %s of ", rd_addr_str(&u->addr, u->alen, ab, sizeof ab), c);
		if (!u->nstreams)
			fprintf(f, "all streams");
		for (int k = 0; k < u->nstreams; k++)
			fprintf(f, "%s%s", k ? "," : "", u->streams[k]);
		int live = 0;
		for (int k = 0; k < d->d->max_streams; k++)
			if (d->d->streams[k] && wants(u, d->d->streams[k]))
				live++;
		fprintf(f,
			" (%d live); since %.1f s, heartbeat %.1f s ago; poses %llu, datagrams %llu, target skeletons %llu, send errors %llu\n",
			live, ago_s(now, u->since_ns), ago_s(now, u->last_hb_ns),
			(unsigned long long)u->poses, (unsigned long long)u->datagrams,
			(unsigned long long)u->targets, (unsigned long long)u->send_errors);
	}
}

const rd_output_ops rd_output_udp = {
	.name = "udp",
	.size = sizeof(out_udp),
	.open = udp_open,
	.close = udp_close,
	.reload = udp_reload,
	.tick = udp_tick,
	.stream_changed = udp_stream_changed,
	.publish = udp_publish,
	.receivers = udp_receivers,
	.report = udp_report,
};
