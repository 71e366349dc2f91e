/* retargetd: the UDP protocol's input adapter — announcements, frames of
 * positions and of distances from senders (proto/PROTOCOL.md sections
 * 2, 4, 5 and "Distance streams"), into the streams (rd_stream.h).
 *
 * Receive: recvmmsg, RD_BATCH datagrams at a time, each with its kernel
 * receive timestamp (SO_TIMESTAMPNS, wall clock, converted to
 * CLOCK_MONOTONIC once per batch): the 5 ms budget starts when the kernel
 * had the datagram, not when the daemon got round to reading it.
 *
 * Fairness: every source address has a token bucket (source_rate
 * datagrams per second, source_burst deep). A datagram from a source over
 * its bucket is dropped before it is decoded, so a flood from one socket
 * costs a few hundred nanoseconds a datagram and cannot crowd out the
 * decoding, solving and publishing of other senders' streams; the
 * one-slot mailbox per stream bounds the solves a flooding *valid* stream
 * can cause to one per batch.
 *
 * Announcements. A stream exists once a complete, self-consistent
 * announcement arrived (rtw_asm checks the skeleton hash); until then its
 * parts wait in a small pool. Frames must follow the stream's announced
 * session and skeleton: frames of a session or skeleton not announced
 * (the announcement lost, a daemon restarted) are dropped and answered
 * with an AnnounceRequest (PROTOCOL.md section 2), at most once per
 * RD_AREQ_GAP_MS per source and stream and never larger than the frame
 * that caused it. Frames split over datagrams are reassembled here, per
 * stream, and handed to the stream complete.
 *
 * Subscribe and Unsubscribe arrive on the same socket: they go to the
 * hooks the UDP publisher registered (rd_udp.h); this file does not know
 * subscribers.
 */
#include "rd_in_udp.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/epoll.h>
#include <time.h>
#include <unistd.h>

#include "rd_input.h"
#include "rd_stream.h"
#include "rd_udp.h"
#include "rt_solver.h" /* rt_now_ns */

extern const rd_input_ops rd_input_udp;

#define RD_ANNOUNCE_POOL 8  /* announcements of streams not yet known */
#define RD_SOURCES 1024	    /* token buckets, by source address */
#define RD_AREQ_SLOTS 256   /* AnnounceRequest de-duplication */
#define RD_AREQ_GAP_MS 250  /* at most one AnnounceRequest per stream and source */
#define RD_DRAIN_BATCHES 32 /* batches per wakeup at most (see on_readable) */

typedef struct rd_source {
	int used;
	unsigned char key[19]; /* family, port, address */
	double tokens;
	int64_t last_ns;
} rd_source;

typedef struct rd_pending_announce {
	int used;
	char name[RTW_MAX_NAME + 1];
	int64_t last_ns;
	rtw_asm a;
} rd_pending_announce;

/* What this adapter keeps per stream (by stream slot; a new incarnation
 * of the slot, another kind of source taking the name, or frames to be
 * forgotten reset the parts concerned). */
typedef struct udp_stream {
	uint64_t gen;
	uint32_t source_epoch, frames_epoch;
	int sender; /* announced by a UDP sender since the last reset */
	rtw_asm ann;  /* the announcement in place */
	rtw_asm fasm; /* the frame being reassembled */
	int64_t fasm_rx_ns; /* receive time of the part that completed it */
	struct sockaddr_storage peer; /* where its frames come from */
	socklen_t peerlen;
} udp_stream;

typedef struct in_udp {
	rd_daemon *d;
	rd_udp *u;
	int watching;
	rd_source *sources;
	udp_stream *st; /* [max_streams] */
	rd_pending_announce pool[RD_ANNOUNCE_POOL];
	struct {
		uint64_t key;
		int64_t ns;
	} areq[RD_AREQ_SLOTS];
	rd_ratelimit rl_bad;
	rtw_arena arena;

	/* receive batch */
	struct mmsghdr rmsg[RD_BATCH];
	struct iovec riov[RD_BATCH];
	struct sockaddr_storage raddr[RD_BATCH];
	_Alignas(8) char rcmsg[RD_BATCH][64];
	uint8_t rbuf[RD_BATCH][RD_RECV_BUF];
} in_udp;

static udp_stream *ustate(in_udp *in, rd_stream *s)
{
	udp_stream *us = &in->st[s->idx];
	if (us->gen != s->gen) {
		memset(us, 0, sizeof *us);
		us->gen = s->gen;
		us->source_epoch = s->source_epoch;
		us->frames_epoch = s->frames_epoch;
	}
	if (us->source_epoch != s->source_epoch) {
		/* a local source took the name: its last UDP announcement must
		 * not count as a repeat when a sender takes the name back */
		us->source_epoch = s->source_epoch;
		us->sender = 0;
		rtw_asm_reset(&us->ann);
		memset(&us->peer, 0, sizeof us->peer);
		us->peerlen = 0;
	}
	if (us->frames_epoch != s->frames_epoch) {
		us->frames_epoch = s->frames_epoch;
		rtw_asm_reset(&us->fasm);
	}
	return us;
}

static const char *origin(void *ctx, const rd_stream *s, char *buf, size_t cap)
{
	in_udp *in = ctx;
	const udp_stream *us = &in->st[s->idx];
	return rd_addr_str(&us->peer, us->peerlen, buf, cap);
}

static void set_peer(in_udp *in, rd_stream *s, udp_stream *us, const struct sockaddr_storage *from,
		     socklen_t flen)
{
	us->peer = *from;
	us->peerlen = flen;
	s->origin = origin;
	s->origin_ctx = in;
}

/* ------------------------------------------------------ announcements */

/* The skeleton of a complete announcement (PROTOCOL.md section 4): a leaf
 * joint named "<parent>_end" is its parent's End Site; the channel layout
 * is the sender's if it sent one (else the stream makes one); in the
 * stream's axes. Fills the announced-joint maps. */
static void skeleton_from(const rtw_asm *a, rt_skeleton *sk, int *ann_joint, int *ann_end)
{
	int leaf[RTW_MAX_JOINTS], idx[RTW_MAX_JOINTS];
	for (int j = 0; j < a->njoints; j++)
		leaf[j] = 1;
	for (int j = 1; j < a->njoints; j++)
		leaf[a->parents[j]] = 0;
	memset(sk, 0, sizeof *sk);
	for (int j = 0; j < a->njoints; j++) {
		int par = a->parents[j];
		ann_joint[j] = -1;
		ann_end[j] = -1;
		if (j > 0 && leaf[j]) {
			char want[RTW_MAX_NAME + 8];
			snprintf(want, sizeof want, "%s_end", a->names[par]);
			if (!strcmp(want, a->names[j]) && !sk->joints[idx[par]].has_end) {
				rt_joint *P = &sk->joints[idx[par]];
				P->has_end = 1;
				for (int i = 0; i < 3; i++)
					P->end_offset[i] = a->offsets[j][i];
				ann_end[j] = idx[par];
				idx[j] = -1;
				continue;
			}
		}
		int k = sk->njoints++;
		idx[j] = k;
		ann_joint[j] = k;
		rt_joint *J = &sk->joints[k];
		snprintf(J->name, sizeof J->name, "%s", a->names[j]);
		J->parent = par < 0 ? -1 : idx[par];
		for (int i = 0; i < 3; i++)
			J->offset[i] = a->offsets[j][i];
	}
	if (!a->has_layout)
		return; /* nchannels 0: the stream lays the channels out */
	int base = 0;
	for (int j = 0; j < a->njoints; j++) {
		if (ann_joint[j] < 0)
			continue;
		rt_joint *J = &sk->joints[ann_joint[j]];
		int k = 0;
		if (a->has_position[j]) {
			J->chan[k++] = RT_CH_XPOS;
			J->chan[k++] = RT_CH_YPOS;
			J->chan[k++] = RT_CH_ZPOS;
		}
		for (const char *c = a->rot_order[j]; *c && k < 6; c++)
			J->chan[k++] = (unsigned char)(RT_CH_XROT + (*c - 'X'));
		J->nchan = k;
		J->chan_base = base;
		base += k;
	}
	sk->nchannels = base;
}

static void anchors_of(rd_stream_ann *an, int n, const float (*a)[3])
{
	an->nanchors = n;
	for (int k = 0; k < n; k++)
		for (int i = 0; i < 3; i++)
			an->anchors[k][i] = a[k][i];
}

/* A complete UDP announcement a for stream s. */
static void apply_announce(rd_daemon *d, rd_stream *s, const rtw_asm *a)
{
	rd_stream_ann an = {
		.session = a->session,
		.hash = a->skeleton_hash,
		.units = a->units,
		.up = a->up,
		.frame_time = a->frame_time,
		.has_layout = a->has_layout,
	};
	anchors_of(&an, a->nanchors, (const float(*)[3])a->anchors);
	s->local = 0; /* a UDP sender's from now on */
	if (rd_stream_announce(d, s, &an)) {
		static rt_skeleton sk;
		int aj[RTW_MAX_JOINTS], ae[RTW_MAX_JOINTS];
		skeleton_from(a, &sk, aj, ae);
		rd_stream_set_skeleton(d, s, &sk, a->njoints, aj, ae);
	}
}

/* Reassembly of announcements for streams not known yet: a small pool,
 * so a stream is created only when its whole announcement is in. */
static rtw_asm *pool_asm(in_udp *in, const char *name, int64_t now)
{
	rd_pending_announce *lru = NULL;
	for (int i = 0; i < RD_ANNOUNCE_POOL; i++) {
		rd_pending_announce *e = &in->pool[i];
		if (e->used && !strcmp(e->name, name)) {
			e->last_ns = now;
			return &e->a;
		}
		if (!lru || !e->used || (lru->used && e->last_ns < lru->last_ns))
			lru = e;
	}
	lru->used = 1;
	snprintf(lru->name, sizeof lru->name, "%s", name);
	lru->last_ns = now;
	rtw_asm_reset(&lru->a);
	return &lru->a;
}

static void pool_release(in_udp *in, const char *name)
{
	for (int i = 0; i < RD_ANNOUNCE_POOL; i++)
		if (in->pool[i].used && !strcmp(in->pool[i].name, name))
			in->pool[i].used = 0;
}

static void on_announce(in_udp *in, const rtw_packet *p, const struct sockaddr_storage *from,
			socklen_t flen, int64_t rx_ns)
{
	rd_daemon *d = in->d;
	const Retargetd__V1__Announce *an = p->announce;
	char ab[80];
	rd_stream *s = rd_stream_find(d, an->stream);
	if (s && s->local && s->attached) {
		in->u->bad[RD_BAD_ANNOUNCE]++;
		rd_log_rl(&d->rl_stream, RD_LOG_WARNING,
			  "stream %s: announcement from %s refused: a local device feeds it",
			  an->stream, rd_addr_str(from, flen, ab, sizeof ab));
		return;
	}
	udp_stream *us = s ? ustate(in, s) : NULL;
	rtw_asm *a = s ? &us->ann : pool_asm(in, an->stream, rx_ns);
	if (s) {
		/* no stale-session check here: if two senders use one name,
		 * the latest announcement wins (PROTOCOL.md section 2) */
		s->datagrams++;
		s->announces++;
		s->last_rx_ns = rx_ns;
	}
	rtw_asm_result r = rtw_asm_add(a, p);
	switch (r) {
	case RTW_ASM_PARTIAL:
		return;
	case RTW_ASM_DUPLICATE:
		/* the periodic repeat of what is in place: only its anchors
		 * may have moved */
		if (s && an->session == s->session && an->skeleton_hash == s->src_hash &&
		    s->ann_njoints) {
			rd_stream_ann sa;
			float f[RTW_MAX_ANCHORS][3];
			int n = (int)(an->n_anchors / 3);
			for (int k = 0; k < 3 * n; k++)
				f[k / 3][k % 3] = an->anchors[k];
			anchors_of(&sa, n, (const float(*)[3])f);
			rd_stream_anchors(s, sa.nanchors, (const double(*)[3])sa.anchors);
		}
		return;
	case RTW_ASM_COMPLETE:
		break;
	default:
		in->u->bad[RD_BAD_ANNOUNCE]++;
		rd_log_rl(&d->rl_stream, RD_LOG_WARNING, "stream %s: announcement from %s refused: %s",
			  an->stream, rd_addr_str(from, flen, ab, sizeof ab),
			  rtw_asm_result_name(r));
		if (r == RTW_ASM_INVALID || r == RTW_ASM_MISMATCH)
			rtw_asm_reset(a);
		return;
	}
	if (!s) {
		s = rd_stream_create(d, an->stream, rx_ns);
		if (!s) {
			pool_release(in, an->stream);
			rd_log_rl(&d->rl_stream, RD_LOG_WARNING,
				  "stream %s from %s refused: max_streams (%d) reached", an->stream,
				  rd_addr_str(from, flen, ab, sizeof ab), d->max_streams);
			return;
		}
		us = ustate(in, s);
		us->ann = *a;
		pool_release(in, an->stream);
		s->datagrams++;
		s->announces++;
		rd_log(RD_LOG_INFO, "stream %s announced by %s (session %016llx)", s->name,
		       rd_addr_str(from, flen, ab, sizeof ab), (unsigned long long)us->ann.session);
	}
	set_peer(in, s, us, from, flen);
	us->sender = 1;
	apply_announce(d, s, &us->ann);
}

/* ------------------------------------------------------------- frames */

/* Ask the sender of a frame we cannot place to announce its stream: at
 * most once per RD_AREQ_GAP_MS per (source, stream), and never larger than
 * the frame that caused it (no amplification to a spoofed address). */
static void request_announce(in_udp *in, const char *stream, const struct sockaddr_storage *from,
			     socklen_t flen, int64_t now, size_t dlen)
{
	unsigned char k[19 + RTW_MAX_NAME + 1];
	memset(k, 0, sizeof k);
	rd_addr_key(from, k);
	size_t nl = strlen(stream);
	memcpy(k + 19, stream, nl);
	uint64_t key = rd_siphash(in->u->jar.key[0], k, 19 + nl);
	int slot = (int)(key % RD_AREQ_SLOTS);
	if (in->areq[slot].key == key && now - in->areq[slot].ns < RD_AREQ_GAP_MS * 1000000LL)
		return;
	in->areq[slot].key = key;
	in->areq[slot].ns = now;
	Retargetd__V1__AnnounceRequest ar = RETARGETD__V1__ANNOUNCE_REQUEST__INIT;
	ar.stream = (char *)stream;
	rtw_packet p;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_ANNOUNCE_REQUEST;
	p.announce_request = &ar;
	if (rd_udp_reply(in->u, from, flen, &p, dlen))
		in->u->announce_requests++;
}

/* The stream a frame or distance frame (what) names, counted as one more
 * datagram of it; or NULL when it cannot be taken: an unannounced stream
 * (counted, and its sender asked to announce), an older session's frame,
 * or a restarted sender or new skeleton whose announcement has not come
 * (yet): frames wait for it (PROTOCOL.md 2). */
static rd_stream *frame_stream(in_udp *in, const char *what, const char *stream,
			       uint64_t session, uint32_t skeleton_hash,
			       const struct sockaddr_storage *from, socklen_t flen, int64_t rx_ns,
			       size_t dlen)
{
	rd_daemon *d = in->d;
	rd_stream *s = rd_stream_find(d, stream);
	if (!s) {
		in->u->bad[RD_BAD_UNANNOUNCED]++;
		rd_log_rl(&d->rl_stream, RD_LOG_NOTICE,
			  "%s of unannounced stream %s: asking its sender to announce", what, stream);
		request_announce(in, stream, from, flen, rx_ns, dlen);
		return NULL;
	}
	rd_drop why = rd_stream_source_check(s, session, skeleton_hash);
	if (why == RD_DROP_COUNT_)
		return s;
	rd_stream_drop(d, s, why);
	if (why == RD_DROP_NOT_ANNOUNCED && !(s->local && s->attached)) /* whose name a device holds */
		request_announce(in, s->name, from, flen, rx_ns, dlen);
	return NULL;
}

static void on_frame(in_udp *in, const rtw_packet *p, const struct sockaddr_storage *from,
		     socklen_t flen, int64_t rx_ns, size_t dlen)
{
	rd_daemon *d = in->d;
	const Retargetd__V1__Frame *f = p->frame;
	rd_stream *s = frame_stream(in, "frame", f->stream, f->session, f->skeleton_hash, from,
				    flen, rx_ns, dlen);
	if (!s)
		return;
	s->last_rx_ns = rx_ns;
	if ((int)f->njoints != s->ann_njoints) {
		rd_stream_drop(d, s, RD_DROP_JOINTS);
		return;
	}
	if (!s->rigged) {
		rd_stream_drop(d, s, RD_DROP_NO_RIG);
		return;
	}
	if (s->input == RD_INPUT_DISTANCES) {
		rd_stream_drop(d, s, RD_DROP_INPUT);
		return;
	}
	if (s->have_seq && f->sequence <= s->last_seq) {
		s->drops[f->sequence == s->last_seq ? RD_DROP_DUPLICATE : RD_DROP_LATE]++;
		return;
	}
	udp_stream *us = ustate(in, s);
	rtw_asm *fa = &us->fasm;
	int fresh = !fa->active || fa->session != f->session || fa->sequence != f->sequence;
	if (fresh && fa->active && fa->nhave < fa->njoints && fa->session == f->session &&
	    f->sequence > fa->sequence)
		s->drops[RD_DROP_INCOMPLETE]++;
	rtw_asm_result r = rtw_asm_add(fa, p);
	switch (r) {
	case RTW_ASM_PARTIAL:
		return;
	case RTW_ASM_COMPLETE:
		/* receive_ns is when the last part came (PROTOCOL.md 5) */
		us->fasm_rx_ns = rx_ns;
		break;
	case RTW_ASM_LATE: s->drops[RD_DROP_LATE]++; return;
	case RTW_ASM_DUPLICATE: s->drops[RD_DROP_DUPLICATE]++; return;
	default: rd_stream_drop(d, s, RD_DROP_JOINTS); return;
	}
	/* accepted */
	set_peer(in, s, us, from, flen);
	rd_stream_positions(s, f->sequence, fa->capture_ns, us->fasm_rx_ns,
			    (const float(*)[3])fa->pos);
}

/* ---------------------------------------------------------- distances */

static void on_distances(in_udp *in, const rtw_packet *p, const struct sockaddr_storage *from,
			 socklen_t flen, int64_t rx_ns, size_t dlen)
{
	rd_daemon *d = in->d;
	const Retargetd__V1__DistanceFrame *f = p->distances;
	rd_stream *s = frame_stream(in, "distances", f->stream, f->session, f->skeleton_hash, from,
				    flen, rx_ns, dlen);
	if (!s)
		return;
	s->last_rx_ns = rx_ns;
	if (!s->rigged) {
		rd_stream_drop(d, s, RD_DROP_NO_RIG);
		return;
	}
	rd_drop why = rd_stream_dist_check(s, f->sequence, f->part, f->parts);
	if (why != RD_DROP_COUNT_) {
		if (why >= RD_DROP_STALE_SESSION)
			rd_stream_drop(d, s, why);
		else
			s->drops[why]++;
		return;
	}
	/* announced joints -> wearer joints (rtw_decode checked the ranges
	 * that need no announcement) */
	const int n = (int)f->n_node_a;
	for (int i = 0; i < n; i++) {
		uint32_t a = f->node_a[i], b = f->node_b[i];
		int ja = a < (uint32_t)s->ann_njoints ? s->ann_joint[a] : -1, jb;
		if (b >= RTW_ANCHOR_NODE)
			jb = RT_ANCHOR_NODE((int)(b - RTW_ANCHOR_NODE));
		else if (b < (uint32_t)s->ann_njoints && s->ann_joint[b] >= 0)
			jb = s->ann_joint[b];
		else
			ja = -1;
		if (ja < 0) {
			uint32_t bad = a < (uint32_t)s->ann_njoints && s->ann_joint[a] >= 0 ? b : a;
			s->drops[RD_DROP_DIST_NODE]++;
			rd_log_rl(
			    &d->rl_stream, RD_LOG_WARNING,
				"stream %s: distances of frame %llu dropped: pair %d: node %u is %s",
			    s->name, (unsigned long long)f->sequence, i, bad,
			    bad < (uint32_t)s->ann_njoints ? "an End Site joint"
							   : "not an announced joint");
			return;
		}
		s->d_buf[i].a = ja;
		s->d_buf[i].b = jb;
		s->d_buf[i].d = rd_stream_length_in(s, f->distance[i]);
		s->d_buf[i].conf = f->confidence[i];
	}
	rt_err err;
	if (rd_stream_dist_take(d, s, f->sequence, f->capture_ns, rx_ns, n, f->part, f->parts, 0,
				&err))
		return;
	set_peer(in, s, ustate(in, s), from, flen);
}

/* ---------------------------------------------------------- receiving */

static uint32_t key_hash(const unsigned char k[19])
{
	uint32_t h = 2166136261u;
	for (int i = 0; i < 19; i++) {
		h ^= k[i];
		h *= 16777619u;
	}
	return h;
}

/* Take a token from the source's bucket; 0 if it has none. The table is
 * open-addressed over a short probe window; a new source evicts the
 * window's least recently seen entry (a spoofing flood can only evict
 * buckets, which a real sender then gets back full: never worse than
 * no limit). */
static int source_admit(in_udp *d, const struct sockaddr_storage *a, int64_t now)
{
	unsigned char k[19];
	rd_addr_key(a, k);
	uint32_t h = key_hash(k);
	rd_source *victim = NULL, *s = NULL;
	for (int i = 0; i < 8; i++) {
		rd_source *e = &d->sources[(h + (uint32_t)i) & (RD_SOURCES - 1)];
		if (e->used && !memcmp(e->key, k, sizeof k)) {
			s = e;
			break;
		}
		if (!victim || !e->used || (victim->used && e->last_ns < victim->last_ns))
			victim = e;
	}
	const double rate = d->d->cfg.source_rate, burst = d->d->cfg.source_burst;
	if (!s) {
		s = victim;
		s->used = 1;
		memcpy(s->key, k, sizeof k);
		s->tokens = burst;
		s->last_ns = now;
	}
	/* receive times come from kernel stamps and may step back a little
	 * between batches: no negative refill */
	if (now > s->last_ns) {
		double t = s->tokens + rate * (double)(now - s->last_ns) * 1e-9;
		s->tokens = t > burst ? burst : t;
		s->last_ns = now;
	}
	if (s->tokens < 1)
		return 0;
	s->tokens -= 1;
	return 1;
}

static int64_t rx_time(const struct msghdr *m, int64_t mono_now, int64_t real_now)
{
	for (struct cmsghdr *c = CMSG_FIRSTHDR(m); c; c = CMSG_NXTHDR((struct msghdr *)m, c))
		if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SCM_TIMESTAMPNS) {
			struct timespec ts;
			memcpy(&ts, CMSG_DATA(c), sizeof ts);
			int64_t real = (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
			int64_t age = real_now - real;
			/* a wall clock stepped under us: no better than now */
			if (age < 0 || age > 10 * 1000000000LL)
				return mono_now;
			return mono_now - age;
		}
	return mono_now;
}


static void bad(in_udp *in, int reason, const struct sockaddr_storage *from, socklen_t fl)
{
	char a[80];
	in->u->bad[reason]++;
	rd_log_rl(&in->rl_bad, RD_LOG_WARNING, "dropped a datagram from %s: %s",
		  rd_addr_str(from, fl, a, sizeof a), rd_bad_name(reason));
	if (reason < RTW_REJ_COUNT_ && in->u->subs.bad)
		in->u->subs.bad(in->u->subs.ctx, from, fl, reason);
}

static void dispatch(in_udp *in, const uint8_t *buf, size_t len, int truncated,
		     const struct sockaddr_storage *from, socklen_t fl, int64_t rx_ns)
{
	rd_udp *u = in->u;
	if (!source_admit(in, from, rx_ns)) {
		u->bad[RD_BAD_RATE]++; /* no log line: that is the point */
		return;
	}
	if (truncated) {
		bad(in, RTW_REJ_SIZE, from, fl);
		return;
	}
	rtw_packet *p = NULL;
	rtw_reject r = rtw_decode(&in->arena, buf, len, &p);
	if (r != RTW_OK) {
		bad(in, (int)r, from, fl);
		return;
	}
	switch (p->body_case) {
	case RETARGETD__V1__PACKET__BODY_FRAME:
		on_frame(in, p, from, fl, rx_ns, len);
		break;
	case RETARGETD__V1__PACKET__BODY_DISTANCES:
		on_distances(in, p, from, fl, rx_ns, len);
		break;
	case RETARGETD__V1__PACKET__BODY_ANNOUNCE:
		on_announce(in, p, from, fl, rx_ns);
		break;
	case RETARGETD__V1__PACKET__BODY_SUBSCRIBE:
		if (u->subs.subscribe)
			u->subs.subscribe(u->subs.ctx, p, from, fl, len);
		else
			bad(in, RD_BAD_UNEXPECTED, from, fl);
		break;
	case RETARGETD__V1__PACKET__BODY_UNSUBSCRIBE:
		if (u->subs.unsubscribe)
			u->subs.unsubscribe(u->subs.ctx, p, from, fl);
		else
			bad(in, RD_BAD_UNEXPECTED, from, fl);
		break;
	default:
		bad(in, RD_BAD_UNEXPECTED, from, fl);
		break;
	}
}

/* One recvmmsg batch; returns the datagrams read (0: the socket is empty). */
static int receive_batch(in_udp *in, int fd)
{
	rd_udp *u = in->u;
	for (int i = 0; i < RD_BATCH; i++) {
		struct msghdr *m = &in->rmsg[i].msg_hdr;
		m->msg_name = &in->raddr[i];
		m->msg_namelen = sizeof in->raddr[i];
		m->msg_iov = &in->riov[i];
		m->msg_iovlen = 1;
		m->msg_control = in->rcmsg[i];
		m->msg_controllen = sizeof in->rcmsg[i];
		m->msg_flags = 0;
	}
	int n = recvmmsg(fd, in->rmsg, RD_BATCH, MSG_DONTWAIT, NULL);
	if (n <= 0)
		return 0; /* EAGAIN, or an ICMP error of an earlier send */
	/* the wall clock first, then the monotonic one: a preemption between
	 * the two reads can only make a receive time later, never earlier than
	 * the datagram's arrival */
	struct timespec rt;
	clock_gettime(CLOCK_REALTIME, &rt);
	int64_t mono = rt_now_ns();
	int64_t real = (int64_t)rt.tv_sec * 1000000000 + rt.tv_nsec;
	u->batches++;
	rd_hist_add(&u->batch_hist, n);
	for (int i = 0; i < n; i++) {
		struct msghdr *m = &in->rmsg[i].msg_hdr;
		size_t len = in->rmsg[i].msg_len;
		int trunc = (m->msg_flags & MSG_TRUNC) || len > RTW_MAX_DATAGRAM;
		u->datagrams_in++;
		dispatch(in, in->rbuf[i], len, trunc, &in->raddr[i], m->msg_namelen,
			 rx_time(m, mono, real));
	}
	rd_udp_flush(u);
	return n;
}

/* Drain the socket before anything is solved: when the daemon falls
 * behind, what waits in the kernel's socket buffer is a FIFO queue that
 * nothing bounds but its size (seconds of frames), while what waits in a
 * stream's mailbox is one frame. So read everything there is (up to
 * RD_DRAIN_BATCHES batches, which bounds the time a flood can keep the
 * solver waiting) and let the mailboxes keep the newest frame of each
 * stream; the older ones count as overrun. */
static void on_readable(void *ctx, int fd, uint32_t events)
{
	in_udp *in = ctx;
	(void)events;
	for (int k = 0; k < RD_DRAIN_BATCHES; k++)
		if (receive_batch(in, fd) < RD_BATCH)
			break;
}

void rd_in_udp_drain(rd_daemon *d)
{
	for (int i = 0; i < d->ninputs; i++)
		if (d->in[i].ops == &rd_input_udp) {
			in_udp *in = d->in[i].self;
			on_readable(in, in->u->fd, EPOLLIN);
		}
}

rd_udp *rd_in_udp_socket(rd_daemon *d)
{
	rd_udp *u = NULL;
	rt_err err;
	return rd_udp_get(d, &u, &err) ? NULL : u;
}

/* ----------------------------------------------------------- adapter */

static int udp_in_open(void *self, rd_daemon *d, const rd_config *cfg, rt_err *err)
{
	in_udp *in = self;
	(void)cfg; /* [daemon] listen: rd_udp.c; source_rate, source_burst: read live */
	in->d = d;
	rd_ratelimit rl = RD_RATELIMIT_INIT(10, 10000);
	in->rl_bad = rl;
	in->sources = calloc(RD_SOURCES, sizeof *in->sources);
	in->st = calloc((size_t)d->max_streams, sizeof *in->st);
	if (!in->sources || !in->st)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory");
	int rc = rd_udp_get(d, &in->u, err);
	if (rc)
		return rc;
	for (int i = 0; i < RD_BATCH; i++) {
		in->riov[i].iov_base = in->rbuf[i];
		in->riov[i].iov_len = RD_RECV_BUF;
	}
	if ((rc = rd_loop_add(&d->loop, in->u->fd, EPOLLIN, on_readable, in, err)))
		return rc;
	in->watching = 1;
	return 0;
}

static void udp_in_close(void *self)
{
	in_udp *in = self;
	if (in->watching)
		rd_loop_del(&in->d->loop, in->u->fd);
	free(in->sources);
	free(in->st);
}

static void udp_in_tick(void *self, int64_t now)
{
	in_udp *in = self;
	for (int i = 0; i < RD_ANNOUNCE_POOL; i++)
		if (in->pool[i].used && now - in->pool[i].last_ns > 2000000000LL)
			in->pool[i].used = 0;
}

static void udp_in_report(void *self, FILE *f, int part, int counters)
{
	in_udp *in = self;
	rd_udp *u = in->u;
	if (part != RD_REPORT_HEAD)
		return;
	/* streams_full is the stream table's count: local sources too */
	const uint64_t full = in->d->streams_full;
	if (counters) {
		fprintf(f, "datagrams_in %llu\n", (unsigned long long)u->datagrams_in);
		fprintf(f, "datagrams_out %llu\n", (unsigned long long)u->datagrams_out);
		fprintf(f, "send_errors %llu\n", (unsigned long long)u->send_errors);
		for (int r = 1; r < RD_BAD_COUNT_; r++)
			fprintf(f, "bad.%s %llu\n", rd_bad_name(r),
				(unsigned long long)(r == RD_BAD_STREAMS_FULL ? full : u->bad[r]));
		fprintf(f, "cookies_sent %llu\n", (unsigned long long)u->cookies_sent);
		fprintf(f, "cookies_bad %llu\n", (unsigned long long)u->cookies_bad);
		fprintf(f, "announce_requests %llu\n", (unsigned long long)u->announce_requests);
		return;
	}
	fprintf(f,
		"datagrams: %llu in (%llu batches, p50 %.0f p99 %.0f per batch), %llu out, %llu send errors\n",
		(unsigned long long)u->datagrams_in, (unsigned long long)u->batches,
		rd_hist_quantile(&u->batch_hist, 0.5), rd_hist_quantile(&u->batch_hist, 0.99),
		(unsigned long long)u->datagrams_out, (unsigned long long)u->send_errors);
	fprintf(f, "dropped before a stream:");
	for (int r = 1; r < RD_BAD_COUNT_; r++)
		fprintf(f, " %s %llu", rd_bad_name(r),
			(unsigned long long)(r == RD_BAD_STREAMS_FULL ? full : u->bad[r]));
	fprintf(f, "\n");
	fprintf(f, "cookies %llu sent, %llu bad echoes; announce requests %llu; ",
		(unsigned long long)u->cookies_sent, (unsigned long long)u->cookies_bad,
		(unsigned long long)u->announce_requests);
}

static uint64_t udp_in_dropped(void *self)
{
	in_udp *in = self;
	uint64_t n = 0;
	for (int i = 0; i < RD_BAD_COUNT_; i++)
		n += i == RD_BAD_STREAMS_FULL ? in->d->streams_full : in->u->bad[i];
	return n;
}

static const char *udp_in_endpoint(void *self)
{
	in_udp *in = self;
	return in->u ? in->u->listen_name : NULL;
}

const rd_input_ops rd_input_udp = {
	.name = "udp",
	.size = sizeof(in_udp),
	.open = udp_in_open,
	.close = udp_in_close,
	.tick = udp_in_tick,
	.report = udp_in_report,
	.dropped = udp_in_dropped,
	.endpoint = udp_in_endpoint,
};
