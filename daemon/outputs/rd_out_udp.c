/* retargetd: subscribers.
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

#include "rd_daemon.h"

#define CONTENT_ALL (RETARGETD__V1__CONTENT__CONTENT_ROTATIONS | RETARGETD__V1__CONTENT__CONTENT_POSITIONS)

static int alloc_slots(rd_daemon *d, int from, int to, rt_err *err)
{
	for (int i = from; i < to; i++) {
		rd_sub *u = &d->subs[i];
		memset(u, 0, sizeof *u);
		u->sent_gen = calloc((size_t)d->max_streams, sizeof *u->sent_gen);
		u->match_gen = calloc((size_t)d->max_streams, sizeof *u->match_gen);
		u->match = calloc((size_t)d->max_streams, 1);
		if (!u->sent_gen || !u->match_gen || !u->match)
			return rt_err_set(err, RT_ERR_NOMEM, "out of memory for subscribers");
	}
	return 0;
}

int rd_subs_init(rd_daemon *d, rt_err *err)
{
	d->sub_cap = d->cfg.max_subscribers > 0 ? d->cfg.max_subscribers : 1;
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

void rd_subs_free(rd_daemon *d)
{
	for (int i = 0; i < d->sub_cap; i++)
		free_slot(&d->subs[i]);
	free(d->subs);
	d->subs = NULL;
	d->sub_cap = 0;
}

void rd_subs_resize(rd_daemon *d)
{
	int want = d->cfg.max_subscribers;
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

static rd_sub *find(rd_daemon *d, const struct sockaddr_storage *a, socklen_t al)
{
	for (int i = 0; i < d->sub_cap; i++)
		if (d->subs[i].used && rd_addr_eq(&d->subs[i].addr, d->subs[i].alen, a, al))
			return &d->subs[i];
	return NULL;
}

int rd_sub_wants(rd_sub *u, const rd_stream *s)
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

static void send_error(rd_daemon *d, const struct sockaddr_storage *to, socklen_t tl,
		       Retargetd__V1__Error__Code code, const char *msg)
{
	Retargetd__V1__Error e = RETARGETD__V1__ERROR__INIT;
	e.code = code;
	e.message = (char *)msg;
	rtw_packet p;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_ERROR;
	p.error = &e;
	rd_net_reply(d, to, tl, &p, 0);
}

static void send_targets(rd_daemon *d, rd_sub *u, rd_stream *s)
{
	if (!s->rigged || u->sent_gen[s->idx] == s->tgt_gen)
		return;
	for (int k = 0; k < s->tgt_parts; k++)
		rd_net_queue(d, &u->addr, u->alen, s->tgt_dgram[k], s->tgt_len[k], u);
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

void rd_sub_on_subscribe(rd_daemon *d, const rtw_packet *p, const struct sockaddr_storage *from,
			 socklen_t flen, size_t dlen)
{
	const Retargetd__V1__Subscribe *sb = p->subscribe;
	int64_t now = rt_now_ns(), now_s = now / 1000000000;
	char ab[80];
	rd_sub *u = find(d, from, flen);
	int ok = (u && sb->cookie && sb->cookie == u->cookie) ||
		 rd_cookie_check(&d->jar, (const struct sockaddr *)from, flen, now_s, sb->cookie);
	if (!ok) {
		if (sb->cookie)
			d->cookies_bad++;
		Retargetd__V1__Cookie c = RETARGETD__V1__COOKIE__INIT;
		c.cookie = rd_cookie_make(&d->jar, (const struct sockaddr *)from, flen, now_s);
		/* the expiry; clients heartbeat every third of it */
		c.heartbeat_ms = (uint32_t)d->cfg.subscriber_timeout_ms;
		rtw_packet r;
		rtw_packet_init(&r);
		r.body_case = RETARGETD__V1__PACKET__BODY_COOKIE;
		r.cookie = &c;
		/* strictly smaller than the request, or nothing */
		if (dlen > 1 && rd_net_reply(d, from, flen, &r, dlen - 1))
			d->cookies_sent++;
		else
			d->bad[RD_BAD_SUBSCRIBE]++;
		return;
	}
	if (sb->client_version > RTW_VERSION) {
		d->bad[RD_BAD_SUBSCRIBE]++;
		send_error(d, from, flen, RETARGETD__V1__ERROR__CODE__BAD_VERSION,
			   "this daemon speaks protocol version 1");
		return;
	}
	int fresh = 0;
	if (!u) {
		if (d->nsubs >= d->cfg.max_subscribers) {
			d->subs_refused++;
			d->bad[RD_BAD_SUBSCRIBE]++;
			char msg[96];
			snprintf(msg, sizeof msg, "subscriber limit reached (max_subscribers = %d)",
				 d->cfg.max_subscribers);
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
		memset(sg, 0, sizeof *sg * (size_t)d->max_streams);
		memset(mg, 0, sizeof *mg * (size_t)d->max_streams);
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
		memset(u->match_gen, 0, sizeof *u->match_gen * (size_t)d->max_streams);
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
		memset(u->sent_gen, 0, sizeof *u->sent_gen * (size_t)d->max_streams);
		for (int i = 0; i < d->max_streams; i++) {
			rd_stream *s = d->streams[i];
			if (s && rd_sub_wants(u, s))
				send_targets(d, u, s);
		}
	}
	rd_net_flush(d);
	if (changed) {
		/* informational: named streams not announced now (they are
		 * kept, and flow once announced) */
		char msg[200];
		size_t off = 0;
		msg[0] = 0;
		for (int i = 0; i < u->nstreams; i++) {
			if (rd_stream_find(d, u->streams[i]))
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

void rd_sub_on_bad(rd_daemon *d, const struct sockaddr_storage *from, socklen_t flen, int reason)
{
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

static void remove_sub(rd_daemon *d, rd_sub *u)
{
	u->used = 0;
	d->nsubs--;
}

void rd_sub_on_unsubscribe(rd_daemon *d, const rtw_packet *p, const struct sockaddr_storage *from,
			   socklen_t flen)
{
	rd_sub *u = find(d, from, flen);
	char ab[80];
	if (!u || !p->unsubscribe->cookie || p->unsubscribe->cookie != u->cookie) {
		d->bad[RD_BAD_SUBSCRIBE]++;
		return;
	}
	rd_log(RD_LOG_INFO, "subscriber %s left (%llu poses)", rd_addr_str(from, flen, ab, sizeof ab),
	       (unsigned long long)u->poses);
	d->subs_left++;
	remove_sub(d, u);
}

void rd_subs_tick(rd_daemon *d, int64_t now)
{
	const int64_t to = (int64_t)d->cfg.subscriber_timeout_ms * 1000000;
	char ab[80];
	for (int i = 0; i < d->sub_cap; i++) {
		rd_sub *u = &d->subs[i];
		if (!u->used || now - u->last_hb_ns < to)
			continue;
		rd_log(RD_LOG_NOTICE, "subscriber %s expired: no heartbeat for %d ms (%llu poses)",
		       rd_addr_str(&u->addr, u->alen, ab, sizeof ab), d->cfg.subscriber_timeout_ms,
		       (unsigned long long)u->poses);
		d->subs_expired++;
		remove_sub(d, u);
	}
}

void rd_subs_stream_changed(rd_daemon *d, rd_stream *s)
{
	for (int i = 0; i < d->sub_cap; i++) {
		rd_sub *u = &d->subs[i];
		if (u->used && rd_sub_wants(u, s))
			send_targets(d, u, s);
	}
	rd_net_flush(d);
}

/* ----------------------------------------------------------- publishing */

typedef struct pose_emit {
	rd_daemon *d;
	int kind;
} pose_emit;

static int emit_pose(void *ctx, const uint8_t *dg, size_t len)
{
	pose_emit *e = ctx;
	rd_daemon *d = e->d;
	int k = e->kind;
	if (d->pose_n[k] >= RD_POSE_PARTS)
		return 1;
	memcpy(d->pose_buf[k][d->pose_n[k]], dg, len);
	d->pose_len[k][d->pose_n[k]++] = len;
	return 0;
}

static int encode_pose(rd_daemon *d, rd_stream *s, int kind, uint64_t seq, int64_t capture_ns,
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

void rd_subs_publish(rd_daemon *d, rd_stream *s, uint64_t seq, int64_t capture_ns, int64_t rx_ns)
{
	int want = 0;
	for (int i = 0; i < d->sub_cap; i++) {
		rd_sub *u = &d->subs[i];
		if (u->used && rd_sub_wants(u, s))
			want |= 1 << u->content;
	}
	if (!want)
		return;
	int64_t pub = rt_now_ns();
	for (int k = 1; k <= 3; k++)
		if ((want & (1 << k)) && encode_pose(d, s, k, seq, capture_ns, rx_ns, pub)) {
			d->pose_n[k] = 0;
			rd_log_rl(&d->rl_stream, RD_LOG_ERR, "stream %s: a pose does not fit %d datagrams",
				  s->name, RD_POSE_PARTS);
		}
	for (int i = 0; i < d->sub_cap; i++) {
		rd_sub *u = &d->subs[i];
		if (!u->used || !rd_sub_wants(u, s))
			continue;
		int k = (int)u->content;
		if (!d->pose_n[k])
			continue;
		send_targets(d, u, s);
		for (int j = 0; j < d->pose_n[k]; j++)
			rd_net_queue(d, &u->addr, u->alen, d->pose_buf[k][j], d->pose_len[k][j], u);
		u->poses++;
		s->poses_sent++;
	}
	rd_net_flush(d);
}
