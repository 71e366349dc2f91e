/* retargetd: streams.
 *
 * A stream exists once a complete, self-consistent announcement arrived
 * (rtw_asm checks the skeleton hash). Its rig pairs the announced skeleton
 * with its profile's target; a stream whose pairing fails stays known, in
 * an error state, so its frames are dropped and counted as "no_rig"
 * rather than answered with AnnounceRequests forever.
 *
 * Frames. A frame must follow the stream's announcement (skeleton hash,
 * joint count) and session, and be newer than the newest one accepted:
 * anything else is dropped by reason. A complete frame goes into the
 * stream's one-slot mailbox; rd_streams_solve_pending solves what is
 * there after each receive batch, with whatever is left of the budget
 * (which started at the kernel's receive time) as the solver's deadline.
 *
 * Sessions. A sender that restarts picks a new session id and announces.
 * The complete announcement resets the stream cleanly (sequence tracking,
 * reassembly, warm start; the rig stays if the skeleton did not change).
 * Frames of a session or skeleton not announced (the announcement lost, a
 * daemon restarted) are dropped and answered with an AnnounceRequest
 * (PROTOCOL.md section 2). Replaced session ids are remembered, so a stray
 * datagram of the old session (reordered, duplicated) is dropped as
 * "stale_session" without asking anything, and cannot flip the stream
 * back.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rd_daemon.h"
#include "rt_math.h"

const char *rd_drop_name(rd_drop r)
{
	static const char *const n[RD_DROP_COUNT_] = {
		"late",	   "duplicate", "incomplete", "overrun", "stale_session",
		"joints",  "not_announced", "no_rig", "solve",
	};
	return (unsigned)r < RD_DROP_COUNT_ ? n[r] : "?";
}

const char *rd_bad_name(int r)
{
	if (r < RTW_REJ_COUNT_)
		return rtw_reject_name((rtw_reject)r);
	switch (r) {
	case RD_BAD_RATE: return "rate_limited";
	case RD_BAD_UNANNOUNCED: return "unannounced";
	case RD_BAD_ANNOUNCE: return "bad_announce";
	case RD_BAD_STREAMS_FULL: return "streams_full";
	case RD_BAD_UNEXPECTED: return "unexpected";
	case RD_BAD_SUBSCRIBE: return "subscribe_refused";
	}
	return "?";
}

static uint32_t name_hash(const char *s)
{
	uint32_t h = 2166136261u;
	for (; *s; s++) {
		h ^= (unsigned char)*s;
		h *= 16777619u;
	}
	return h;
}

int rd_streams_init(rd_daemon *d, rt_err *err)
{
	d->max_streams = d->cfg.max_streams;
	d->streams = calloc((size_t)d->max_streams, sizeof *d->streams);
	if (!d->streams)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for the stream table");
	return 0;
}

static void unrig(rd_stream *s)
{
	if (s->rigged) {
		rt_retargeter_free(&s->rt);
		rt_rig_free(&s->rig);
	}
	s->rigged = 0;
	free(s->tgt_frame);
	free(s->tgt_dgram);
	s->tgt_frame = NULL;
	s->tgt_dgram = NULL;
	s->tgt_parts = 0;
}

static void stream_free(rd_stream *s)
{
	if (!s)
		return;
	unrig(s);
	free(s);
}

void rd_streams_free(rd_daemon *d)
{
	for (int i = 0; i < d->max_streams; i++)
		stream_free(d->streams[i]);
	free(d->streams);
	d->streams = NULL;
}

rd_stream *rd_stream_find(rd_daemon *d, const char *name)
{
	uint32_t h = name_hash(name);
	for (int i = 0; i < d->max_streams; i++) {
		rd_stream *s = d->streams[i];
		if (s && s->name_hash == h && !strcmp(s->name, name))
			return s;
	}
	return NULL;
}

/* --------------------------------------------------- target skeleton */

typedef struct tgt_emit {
	rd_stream *s;
	int overflow;
} tgt_emit;

static int emit_tgt(void *ctx, const uint8_t *dg, size_t len)
{
	tgt_emit *e = ctx;
	rd_stream *s = e->s;
	if (s->tgt_parts >= RD_TGT_PARTS) {
		e->overflow = 1;
		return 1;
	}
	memcpy(s->tgt_dgram[s->tgt_parts], dg, len);
	s->tgt_len[s->tgt_parts++] = len;
	return 0;
}

/* Encode the stream's TargetSkeleton once per rig: it is sent to every
 * subscriber on subscribing and whenever it changes, always the same
 * bytes. */
static int encode_target(rd_stream *s, const rd_profile *prof, rt_err *err)
{
	const rt_skeleton *t = &s->rig.tgt;
	const int n = t->njoints;
	static Retargetd__V1__Joint jv[RTW_MAX_JOINTS];
	static Retargetd__V1__Joint *jp[RTW_MAX_JOINTS];
	static char ord[RTW_MAX_JOINTS][4];
	static char *ordp[RTW_MAX_JOINTS];
	static protobuf_c_boolean haspos[RTW_MAX_JOINTS], hasend[RTW_MAX_JOINTS];
	static float endoff[RTW_MAX_JOINTS * 3];
	static const char *names[RTW_MAX_JOINTS];
	static int parents[RTW_MAX_JOINTS];
	static float offs[RTW_MAX_JOINTS][3];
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
		names[j] = J->name;
		parents[j] = J->parent;
		offs[j][0] = ji.ox;
		offs[j][1] = ji.oy;
		offs[j][2] = ji.oz;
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
		int he;
		double eo[3];
		if (prof && prof->has_target) {
			he = prof->has_end[j];
			memcpy(eo, prof->end_offset[j], sizeof eo);
		} else {
			he = J->has_end;
			memcpy(eo, J->end_offset, sizeof eo);
			if (s->up_z)
				rd_from_yup(eo);
		}
		hasend[j] = he;
		for (int i = 0; i < 3; i++)
			endoff[3 * j + i] = he ? (float)eo[i] : 0.0f;
		any_end |= he;
	}
	s->tgt_hash = rtw_skeleton_hash(n, names, parents, (const float(*)[3])offs);

	Retargetd__V1__TargetSkeleton ts = RETARGETD__V1__TARGET_SKELETON__INIT;
	ts.stream = s->name;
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

	s->tgt_parts = 0;
	tgt_emit e = {.s = s};
	int rc = rtw_split(&p, emit_tgt, &e);
	if (rc || e.overflow)
		return rt_err_set(err, RT_ERR_LIMIT,
				  "stream %s: the target skeleton does not fit %d datagrams", s->name,
				  RD_TGT_PARTS);
	return 0;
}

/* ----------------------------------------------------------- rigging */

/* (Re)build the stream's rig from its source skeleton and the profile
 * the config gives it. Keeps the stream (in an error state) on failure. */
static void rig_stream(rd_daemon *d, rd_stream *s)
{
	unrig(s);
	s->rig_error[0] = 0;
	const rd_profile_def *def = rd_config_profile_for(&d->cfg, s->name);
	const rd_profile *prof = rd_profiles_find(&d->profiles, def->name);
	snprintf(s->profile, sizeof s->profile, "%s", def->name);
	s->profile_fp = prof ? prof->fingerprint : 0;
	rt_err err;
	int rc;
	if (!prof) {
		rc = rt_err_set(&err, RT_ERR_INVALID, "profile %s is not loaded", def->name);
		goto fail;
	}
	rc = rd_profile_rig(prof, &s->src, s->up == RETARGETD__V1__UP_AXIS__UP_Z, s->name, &s->rig,
			    &err);
	if (rc)
		goto fail;
	rt_retarget_opts o;
	rt_retarget_opts_default(&o);
	o.budget_ms = d->cfg.budget_ms;
	rc = rt_retargeter_init(&s->rt, &s->rig, &o, &err);
	if (rc) {
		rt_rig_free(&s->rig);
		goto fail;
	}
	s->rigged = 1;
	s->tgt_frame = calloc((size_t)s->rig.tgt.nchannels + 1, sizeof(double));
	s->tgt_dgram = calloc(RD_TGT_PARTS, sizeof *s->tgt_dgram);
	if (!s->tgt_frame || !s->tgt_dgram) {
		rc = rt_err_set(&err, RT_ERR_NOMEM, "out of memory");
		unrig(s);
		goto fail;
	}
	rc = encode_target(s, prof, &err);
	if (rc) {
		unrig(s);
		goto fail;
	}
	s->tgt_gen = ++d->gen_counter;
	s->rebuilds++;
	rd_log(RD_LOG_INFO, "stream %s: %d joints, profile %s -> %d target joints, %d points", s->name,
	       s->src.njoints, s->profile, s->rig.tgt.njoints, s->rig.np);
	rd_subs_stream_changed(d, s);
	return;
fail:
	(void)rc;
	snprintf(s->rig_error, sizeof s->rig_error, "%s", err.msg);
	s->tgt_gen = ++d->gen_counter;
	rd_log(RD_LOG_ERR, "stream %s: cannot retarget onto profile %s: %s", s->name, s->profile,
	       err.msg);
}

/* ------------------------------------------------------ announcements */

static void forget_frames(rd_stream *s)
{
	rtw_asm_reset(&s->fasm);
	s->have_seq = 0;
	s->pending = 0;
	if (s->rigged)
		rt_retargeter_reset(&s->rt);
}

static void retire_session(rd_stream *s)
{
	if (!s->session)
		return;
	memmove(s->old_sessions + 1, s->old_sessions,
		sizeof s->old_sessions[0] * (RD_OLD_SESSIONS - 1));
	s->old_sessions[0] = s->session;
	if (s->nold < RD_OLD_SESSIONS)
		s->nold++;
}

static int old_session(const rd_stream *s, uint64_t session)
{
	for (int i = 0; i < s->nold; i++)
		if (s->old_sessions[i] == session)
			return 1;
	return 0;
}

/* The skeleton of a complete announcement (PROTOCOL.md section 4): a leaf
 * joint named "<parent>_end" is its parent's End Site; the channel layout
 * is the sender's if it sent one, else rd_skel_layout's; Y up. Fills the
 * stream's announced-joint maps. */
static void skeleton_from(rd_stream *s, const rtw_asm *a)
{
	rt_skeleton *sk = &s->src;
	int leaf[RTW_MAX_JOINTS], idx[RTW_MAX_JOINTS];
	for (int j = 0; j < a->njoints; j++)
		leaf[j] = 1;
	for (int j = 1; j < a->njoints; j++)
		leaf[a->parents[j]] = 0;
	memset(sk, 0, sizeof *sk);
	s->ann_njoints = a->njoints;
	for (int j = 0; j < a->njoints; j++) {
		int par = a->parents[j];
		s->ann_joint[j] = -1;
		s->ann_end[j] = -1;
		if (j > 0 && leaf[j]) {
			char want[RTW_MAX_NAME + 8];
			snprintf(want, sizeof want, "%s_end", a->names[par]);
			if (!strcmp(want, a->names[j]) && !sk->joints[idx[par]].has_end) {
				rt_joint *P = &sk->joints[idx[par]];
				P->has_end = 1;
				for (int i = 0; i < 3; i++)
					P->end_offset[i] = a->offsets[j][i];
				s->ann_end[j] = idx[par];
				idx[j] = -1;
				continue;
			}
		}
		int k = sk->njoints++;
		idx[j] = k;
		s->ann_joint[j] = k;
		rt_joint *J = &sk->joints[k];
		snprintf(J->name, sizeof J->name, "%s", a->names[j]);
		J->parent = par < 0 ? -1 : idx[par];
		for (int i = 0; i < 3; i++)
			J->offset[i] = a->offsets[j][i];
	}
	if (s->up_z)
		rd_skel_to_yup(sk);
	rd_skel_layout(sk);
	s->has_layout = a->has_layout;
	if (!a->has_layout)
		return;
	int base = 0;
	for (int j = 0; j < a->njoints; j++) {
		if (s->ann_joint[j] < 0)
			continue;
		rt_joint *J = &sk->joints[s->ann_joint[j]];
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

static rd_stream *stream_create(rd_daemon *d, const char *name, int64_t now)
{
	int slot = -1;
	for (int i = 0; i < d->max_streams && slot < 0; i++)
		if (!d->streams[i])
			slot = i;
	if (slot < 0)
		return NULL;
	rd_stream *s = calloc(1, sizeof *s);
	if (!s)
		return NULL;
	s->idx = slot;
	snprintf(s->name, sizeof s->name, "%s", name);
	s->name_hash = name_hash(name);
	s->created_ns = s->last_rx_ns = now;
	s->gen = ++d->gen_counter;
	rd_hist_reset(&s->solve_hist);
	rd_hist_reset(&s->latency_hist);
	d->streams[slot] = s;
	d->nstreams++;
	return s;
}

/* A complete announcement a (for stream s, which may be new): a new
 * session or a new skeleton resets the stream (PROTOCOL.md section 2). */
static void apply_announce(rd_daemon *d, rd_stream *s, const rtw_asm *a)
{
	uint32_t h = a->skeleton_hash;
	int is_new = s->ann_njoints == 0;
	if (!is_new && h == s->src_hash && a->session == s->session)
		return; /* a repeat */
	if (!is_new && a->session != s->session) {
		retire_session(s);
		s->sessions++;
		rd_log(RD_LOG_NOTICE, "stream %s: new sender session %016llx (was %016llx): reset",
		       s->name, (unsigned long long)a->session, (unsigned long long)s->session);
	}
	s->session = a->session;
	forget_frames(s);
	int up_z = a->up == RETARGETD__V1__UP_AXIS__UP_Z;
	if (!is_new && h == s->src_hash && s->frame_time == a->frame_time && s->units == a->units &&
	    s->up_z == up_z && s->has_layout == a->has_layout && s->rigged)
		return; /* same skeleton, new session: the rig stays, the warm start goes */
	s->src_hash = h;
	s->units = a->units;
	s->up = a->up;
	s->up_z = up_z;
	s->frame_time = a->frame_time;
	skeleton_from(s, a);
	rig_stream(d, s);
}

/* Reassembly of announcements for streams not known yet: a small pool,
 * so a stream is created only when its whole announcement is in. */
static rtw_asm *pool_asm(rd_daemon *d, const char *name, int64_t now)
{
	rd_pending_announce *lru = NULL;
	for (int i = 0; i < RD_ANNOUNCE_POOL; i++) {
		rd_pending_announce *e = &d->pool[i];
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

static void pool_release(rd_daemon *d, const char *name)
{
	for (int i = 0; i < RD_ANNOUNCE_POOL; i++)
		if (d->pool[i].used && !strcmp(d->pool[i].name, name))
			d->pool[i].used = 0;
}

void rd_stream_on_announce(rd_daemon *d, const rtw_packet *p, const struct sockaddr_storage *from,
			   socklen_t flen, int64_t rx_ns, size_t dlen)
{
	(void)dlen;
	const Retargetd__V1__Announce *an = p->announce;
	char ab[80];
	rd_stream *s = rd_stream_find(d, an->stream);
	rtw_asm *a = s ? &s->ann : pool_asm(d, an->stream, rx_ns);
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
		return; /* the periodic repeat of what is in place */
	case RTW_ASM_COMPLETE:
		break;
	default:
		d->bad[RD_BAD_ANNOUNCE]++;
		rd_log_rl(&d->rl_stream, RD_LOG_WARNING, "stream %s: announcement from %s refused: %s",
			  an->stream, rd_addr_str(from, flen, ab, sizeof ab),
			  rtw_asm_result_name(r));
		if (r == RTW_ASM_INVALID || r == RTW_ASM_MISMATCH)
			rtw_asm_reset(a);
		return;
	}
	if (!s) {
		s = stream_create(d, an->stream, rx_ns);
		if (!s) {
			pool_release(d, an->stream);
			d->bad[RD_BAD_STREAMS_FULL]++;
			rd_log_rl(&d->rl_stream, RD_LOG_WARNING,
				  "stream %s from %s refused: max_streams (%d) reached", an->stream,
				  rd_addr_str(from, flen, ab, sizeof ab), d->max_streams);
			return;
		}
		s->ann = *a;
		pool_release(d, an->stream);
		s->datagrams++;
		s->announces++;
		rd_log(RD_LOG_INFO, "stream %s announced by %s (session %016llx)", s->name,
		       rd_addr_str(from, flen, ab, sizeof ab), (unsigned long long)s->ann.session);
	}
	s->peer = *from;
	s->peerlen = flen;
	apply_announce(d, s, &s->ann);
}

/* ------------------------------------------------------------- frames */

/* Ask the sender of a frame we cannot place to announce its stream: at
 * most once per RD_AREQ_GAP_MS per (source, stream), and never larger than
 * the frame that caused it (no amplification to a spoofed address). */
static void request_announce(rd_daemon *d, const char *stream, const struct sockaddr_storage *from,
			     socklen_t flen, int64_t now, size_t dlen)
{
	unsigned char k[19 + RTW_MAX_NAME + 1];
	memset(k, 0, sizeof k);
	k[0] = (unsigned char)from->ss_family;
	if (from->ss_family == AF_INET) {
		const struct sockaddr_in *a = (const struct sockaddr_in *)from;
		memcpy(k + 1, &a->sin_port, 2);
		memcpy(k + 3, &a->sin_addr, 4);
	} else if (from->ss_family == AF_INET6) {
		const struct sockaddr_in6 *a = (const struct sockaddr_in6 *)from;
		memcpy(k + 1, &a->sin6_port, 2);
		memcpy(k + 3, &a->sin6_addr, 16);
	}
	size_t nl = strlen(stream);
	memcpy(k + 19, stream, nl);
	uint64_t key = rd_siphash(d->jar.key[0], k, 19 + nl);
	int slot = (int)(key % RD_AREQ_SLOTS);
	if (d->areq[slot].key == key && now - d->areq[slot].ns < RD_AREQ_GAP_MS * 1000000LL)
		return;
	d->areq[slot].key = key;
	d->areq[slot].ns = now;
	Retargetd__V1__AnnounceRequest ar = RETARGETD__V1__ANNOUNCE_REQUEST__INIT;
	ar.stream = (char *)stream;
	rtw_packet p;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_ANNOUNCE_REQUEST;
	p.announce_request = &ar;
	if (rd_net_reply(d, from, flen, &p, dlen))
		d->announce_requests++;
}

static void drop(rd_daemon *d, rd_stream *s, rd_drop why)
{
	s->drops[why]++;
	if (why >= RD_DROP_STALE_SESSION)
		rd_log_rl(&d->rl_stream, RD_LOG_WARNING, "stream %s: frame dropped: %s", s->name,
			  rd_drop_name(why));
}

void rd_stream_on_frame(rd_daemon *d, const rtw_packet *p, const struct sockaddr_storage *from,
			socklen_t flen, int64_t rx_ns, size_t dlen)
{
	const Retargetd__V1__Frame *f = p->frame;
	rd_stream *s = rd_stream_find(d, f->stream);
	if (!s) {
		d->bad[RD_BAD_UNANNOUNCED]++;
		rd_log_rl(&d->rl_stream, RD_LOG_NOTICE,
			  "frame of unannounced stream %s: asking its sender to announce", f->stream);
		request_announce(d, f->stream, from, flen, rx_ns, dlen);
		return;
	}
	s->datagrams++;
	if (f->session != s->session && old_session(s, f->session)) {
		drop(d, s, RD_DROP_STALE_SESSION);
		return;
	}
	if (f->session != s->session || f->skeleton_hash != s->src_hash) {
		/* a restarted sender, or a new skeleton, whose announcement
		 * has not come (yet): frames wait for it (PROTOCOL.md 2) */
		drop(d, s, RD_DROP_NOT_ANNOUNCED);
		request_announce(d, s->name, from, flen, rx_ns, dlen);
		return;
	}
	s->last_rx_ns = rx_ns;
	if ((int)f->njoints != s->ann_njoints) {
		drop(d, s, RD_DROP_JOINTS);
		return;
	}
	if (!s->rigged) {
		drop(d, s, RD_DROP_NO_RIG);
		return;
	}
	if (s->have_seq && f->sequence <= s->last_seq) {
		s->drops[f->sequence == s->last_seq ? RD_DROP_DUPLICATE : RD_DROP_LATE]++;
		return;
	}
	int fresh = !s->fasm.active || s->fasm.session != f->session ||
		    s->fasm.sequence != f->sequence;
	if (fresh && s->fasm.active && s->fasm.nhave < s->fasm.njoints &&
	    s->fasm.session == f->session && f->sequence > s->fasm.sequence)
		s->drops[RD_DROP_INCOMPLETE]++;
	rtw_asm_result r = rtw_asm_add(&s->fasm, p);
	switch (r) {
	case RTW_ASM_PARTIAL:
		return;
	case RTW_ASM_COMPLETE:
		/* receive_ns is when the last part came (PROTOCOL.md 5) */
		s->fasm_rx_ns = rx_ns;
		break;
	case RTW_ASM_LATE: s->drops[RD_DROP_LATE]++; return;
	case RTW_ASM_DUPLICATE: s->drops[RD_DROP_DUPLICATE]++; return;
	default: drop(d, s, RD_DROP_JOINTS); return;
	}
	/* accepted */
	if (s->have_seq && f->sequence > s->last_seq + 1)
		s->lost += f->sequence - s->last_seq - 1;
	s->have_seq = 1;
	s->last_seq = f->sequence;
	s->frames_in++;
	s->peer = *from;
	s->peerlen = flen;
	if (s->pending)
		s->drops[RD_DROP_OVERRUN]++;
	s->pending = 1;
	s->p_seq = f->sequence;
	s->p_capture_ns = s->fasm.capture_ns;
	s->p_rx_ns = s->fasm_rx_ns;
	memcpy(s->p_pos, s->fasm.pos, sizeof(float[3]) * (size_t)s->ann_njoints);
}

/* ------------------------------------------------------------- solving */

/* q <- c* q c with c the Y-up -> Z-up change of axes: a rotation the
 * solver expressed in Y-up axes, expressed in the stream's Z-up ones. */
static void quat_from_yup(double q[4])
{
	/* c = rotation of -90 degrees about X (rd_to_yup) */
	const double h = M_SQRT1_2;
	double c[4] = {h, -h, 0, 0}, ci[4] = {h, h, 0, 0}, t[4];
	rt_qmul(t, ci, q);
	rt_qmul(q, t, c);
}

static void solve(rd_daemon *d, rd_stream *s)
{
	const int na = s->ann_njoints;
	s->pending = 0;
	for (int a = 0; a < na; a++) {
		double v[3] = {s->p_pos[a][0], s->p_pos[a][1], s->p_pos[a][2]};
		if (s->up_z)
			rd_to_yup(v);
		if (s->ann_joint[a] >= 0)
			memcpy(s->in_pos[s->ann_joint[a]], v, sizeof v);
		else
			memcpy(s->in_end[s->ann_end[a]], v, sizeof v);
	}
	for (int j = 0; j < s->src.njoints; j++)
		if (!s->src.joints[j].has_end)
			memcpy(s->in_end[j], s->in_pos[j], sizeof s->in_end[j]);
	/* what is left of the budget, counted from the kernel's receive
	 * time; a little floor so a frame that is already late still gets
	 * an iteration or two rather than "no deadline" (budget 0) */
	int64_t now = rt_now_ns();
	double left = d->cfg.budget_ms - (double)(now - s->p_rx_ns) * 1e-6;
	s->rt.opt.budget_ms = left > 0.05 ? left : 0.05;
	rt_frame_stats st;
	if (rt_retarget_pose(&s->rt, (const double(*)[3])s->in_pos, (const double(*)[3])s->in_end,
			     NULL, s->tgt_frame, &st)) {
		drop(d, s, RD_DROP_SOLVE);
		return;
	}
	s->last = st;
	if (st.deadline_hit)
		s->solver_deadline_hits++;

	/* what subscribers get, in the stream's axes: local rotations (the
	 * target frame's channels as a quaternion per joint), the root, FK
	 * positions */
	const rt_skeleton *t = &s->rig.tgt;
	for (int j = 0; j < t->njoints; j++) {
		double tr[3], q[4];
		rt_joint_local(&t->joints[j], s->tgt_frame, tr, q);
		if (s->up_z) {
			quat_from_yup(q);
			rd_from_yup(tr);
		}
		for (int i = 0; i < 4; i++)
			s->out_rot[4 * j + i] = (float)q[i];
		if (j == 0)
			for (int i = 0; i < 3; i++)
				s->out_root[i] = (float)tr[i];
	}
	double (*gp)[3] = s->in_pos; /* reuse: the input is consumed */
	rt_skel_fk(t, s->tgt_frame, gp, NULL, NULL);
	for (int j = 0; j < t->njoints; j++) {
		if (s->up_z)
			rd_from_yup(gp[j]);
		for (int i = 0; i < 3; i++)
			s->out_pos[3 * j + i] = (float)gp[j][i];
	}

	rd_subs_publish(d, s, s->p_seq, s->p_capture_ns, s->p_rx_ns);
	int64_t pub = rt_now_ns();
	double lat_us = (double)(pub - s->p_rx_ns) * 1e-3;
	rd_hist_add(&s->solve_hist, st.frame_us);
	rd_hist_add(&s->latency_hist, lat_us);
	if (lat_us > d->cfg.budget_ms * 1e3)
		s->deadline_misses++;
	s->frames_out++;
}

void rd_streams_solve_pending(rd_daemon *d)
{
	/* oldest receive time first: the frame closest to its deadline */
	for (;;) {
		rd_stream *best = NULL;
		for (int i = 0; i < d->max_streams; i++) {
			rd_stream *s = d->streams[i];
			if (s && s->pending && (!best || s->p_rx_ns < best->p_rx_ns))
				best = s;
		}
		if (!best)
			break;
		solve(d, best);
	}
	rd_net_flush(d);
}

/* -------------------------------------------------------- housekeeping */

void rd_streams_tick(rd_daemon *d, int64_t now)
{
	const int64_t to = (int64_t)d->cfg.stream_timeout_ms * 1000000;
	for (int i = 0; i < d->max_streams; i++) {
		rd_stream *s = d->streams[i];
		if (!s || now - s->last_rx_ns < to)
			continue;
		rd_log(RD_LOG_NOTICE, "stream %s: silent for %d ms, retired (%llu frames in, %llu out)",
		       s->name, d->cfg.stream_timeout_ms, (unsigned long long)s->frames_in,
		       (unsigned long long)s->frames_out);
		d->streams[i] = NULL;
		d->nstreams--;
		d->streams_retired++;
		stream_free(s);
	}
	for (int i = 0; i < RD_ANNOUNCE_POOL; i++)
		if (d->pool[i].used && now - d->pool[i].last_ns > 2000000000LL)
			d->pool[i].used = 0;
}

void rd_streams_reprofile(rd_daemon *d)
{
	for (int i = 0; i < d->max_streams; i++) {
		rd_stream *s = d->streams[i];
		if (!s)
			continue;
		const rd_profile_def *def = rd_config_profile_for(&d->cfg, s->name);
		const rd_profile *prof = rd_profiles_find(&d->profiles, def->name);
		uint64_t fp = prof ? prof->fingerprint : 0;
		if (!strcmp(def->name, s->profile) && fp == s->profile_fp) {
			if (s->rigged)
				s->rt.opt.budget_ms = d->cfg.budget_ms;
			continue;
		}
		rd_log(RD_LOG_NOTICE, "stream %s: profile %s changed: new target", s->name, def->name);
		forget_frames(s);
		rig_stream(d, s);
	}
}
