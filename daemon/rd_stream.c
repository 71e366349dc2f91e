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
 *
 * Distances (PROTOCOL.md "Distance streams"). A DistanceFrame carries
 * measured distances between announced joints, and from joints to the
 * announcement's room anchors, instead of positions. Its parts are
 * independent: each is taken into the retargeter when it arrives
 * (rt_retarget_dist_update: a pair keeps its value for hold_ms), so a
 * lost part only means its pairs were not measured this frame. The frame
 * goes to the mailbox when all its parts are in, or when a part of a newer
 * frame arrives first, and is solved from everything held then
 * (rt_retarget_dist_solve). The first frame a session has accepted decides
 * the stream's input, positions or distances; frames of the other kind are
 * dropped ("input").
 *
 * Local streams (rd_stream_local) are fed from inside the daemon by a
 * sensor device instead of a UDP sender and go through the same
 * announcement, distance and solving code.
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
		"joints",  "not_announced", "no_rig", "solve", "input", "parts",
		"dist_node", "dist_refused",
	};
	return (unsigned)r < RD_DROP_COUNT_ ? n[r] : "?";
}

const char *rd_input_name(int input)
{
	switch (input) {
	case RD_INPUT_POSITIONS: return "positions";
	case RD_INPUT_DISTANCES: return "distances";
	}
	return "none";
}

/* The stream's units and axes -> the retargeter's. Axes: Y up (a Z-up
 * point is turned, PROTOCOL.md 4). Lengths: the rig is built from the
 * announced skeleton as it is, in the announced units, so positions and
 * measured distances are taken in those units unscaled. Every point a
 * stream brings in (frame positions, anchors) goes through point_in and
 * every length (measured distances) through length_in, so the two cannot
 * drift apart. */
static void point_in(const rd_stream *s, double v[3])
{
	if (s->up_z)
		rd_to_yup(v);
}

static double length_in(const rd_stream *s, double d)
{
	(void)s;
	return d;
}

/* Hand the stream's anchors to its retargeter (when its rig is built,
 * and when an announcement changed them). */
static void apply_anchors(rd_stream *s)
{
	double a[RTW_MAX_ANCHORS][3];
	rt_err err;
	if (!s->rigged)
		return;
	for (int k = 0; k < s->nanchors; k++) {
		memcpy(a[k], s->anchors[k], sizeof a[k]);
		point_in(s, a[k]);
	}
	if (rt_retargeter_set_anchors(&s->rt, s->nanchors, (const double(*)[3])a, &err))
		rd_log(RD_LOG_ERR, "stream %s: anchors not used: %s", s->name, err.msg);
}

/* Take an announcement's anchors; 1 if they differ from the stream's. */
static int take_anchors(rd_stream *s, int n, const double (*a)[3])
{
	int changed = n != s->nanchors;
	for (int k = 0; k < n; k++)
		for (int i = 0; i < 3; i++) {
			changed |= s->anchors[k][i] != a[k][i];
			s->anchors[k][i] = a[k][i];
		}
	s->nanchors = n;
	return changed;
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
	if (d->cfg.solver_paper)
		rt_retarget_opts_paper(&o);
	s->solver_paper = d->cfg.solver_paper;
	o.budget_ms = d->cfg.budget_ms;
	o.hold_ms = d->cfg.hold_ms;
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
	apply_anchors(s);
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
	s->input = RD_INPUT_NONE;
	s->d_valid = s->d_open = 0;
	s->d_have = 0;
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

/* What an announcement says, whoever made it: a UDP Announce or a local
 * source (rd_stream_local). */
typedef struct stream_ann {
	uint64_t session;
	uint32_t hash;
	int units, up;
	float frame_time;
	int has_layout;
	int nanchors;
	double anchors[RTW_MAX_ANCHORS][3];
} stream_ann;

/* A complete announcement for stream s (which may be new): a new session
 * or a new skeleton resets the stream (PROTOCOL.md section 2); a repeat
 * changes nothing but the anchors. Returns 1 when the skeleton is to be
 * (re)built: the caller then fills s->src and the announced-joint maps and
 * calls rig_stream. */
static int announce(rd_stream *s, const stream_ann *an)
{
	int is_new = s->ann_njoints == 0;
	int anchors_changed = take_anchors(s, an->nanchors, an->anchors);
	if (!is_new && an->hash == s->src_hash && an->session == s->session) {
		if (anchors_changed) {
			rd_log(RD_LOG_NOTICE, "stream %s: anchors changed (%d)", s->name,
			       s->nanchors);
			apply_anchors(s);
		}
		return 0; /* a repeat */
	}
	if (!is_new && an->session != s->session) {
		retire_session(s);
		s->sessions++;
		rd_log(RD_LOG_NOTICE, "stream %s: new sender session %016llx (was %016llx): reset",
		       s->name, (unsigned long long)an->session, (unsigned long long)s->session);
	}
	s->session = an->session;
	forget_frames(s);
	int up_z = an->up == RETARGETD__V1__UP_AXIS__UP_Z;
	if (!is_new && an->hash == s->src_hash && s->frame_time == an->frame_time &&
	    s->units == an->units && s->up_z == up_z && s->has_layout == an->has_layout &&
	    s->rigged) {
		/* same skeleton, new session: the rig stays, the warm start goes */
		apply_anchors(s);
		return 0;
	}
	s->src_hash = an->hash;
	s->units = an->units;
	s->up = an->up;
	s->up_z = up_z;
	s->frame_time = an->frame_time;
	s->has_layout = an->has_layout;
	return 1;
}

static void anchors_of(stream_ann *an, int n, const float (*a)[3])
{
	an->nanchors = n;
	for (int k = 0; k < n; k++)
		for (int i = 0; i < 3; i++)
			an->anchors[k][i] = a[k][i];
}

/* A complete UDP announcement a for stream s. */
static void apply_announce(rd_daemon *d, rd_stream *s, const rtw_asm *a)
{
	stream_ann an = {
		.session = a->session,
		.hash = a->skeleton_hash,
		.units = a->units,
		.up = a->up,
		.frame_time = a->frame_time,
		.has_layout = a->has_layout,
	};
	anchors_of(&an, a->nanchors, (const float(*)[3])a->anchors);
	s->local = 0; /* a UDP sender's from now on */
	if (announce(s, &an)) {
	skeleton_from(s, a);
	rig_stream(d, s);
}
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
	if (s && s->local && s->attached) {
		d->bad[RD_BAD_ANNOUNCE]++;
		rd_log_rl(&d->rl_stream, RD_LOG_WARNING,
			  "stream %s: announcement from %s refused: a local device feeds it",
			  an->stream, rd_addr_str(from, flen, ab, sizeof ab));
		return;
	}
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
		/* the periodic repeat of what is in place: only its anchors
		 * may have moved */
		if (s && an->session == s->session && an->skeleton_hash == s->src_hash &&
		    s->ann_njoints) {
			stream_ann sa;
			float f[RTW_MAX_ANCHORS][3];
			int n = (int)(an->n_anchors / 3);
			for (int k = 0; k < 3 * n; k++)
				f[k / 3][k % 3] = an->anchors[k];
			anchors_of(&sa, n, (const float(*)[3])f);
			if (take_anchors(s, sa.nanchors, (const double(*)[3])sa.anchors)) {
				rd_log(RD_LOG_NOTICE, "stream %s: anchors changed (%d)", s->name,
				       s->nanchors);
				apply_anchors(s);
			}
		}
		return;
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

/* The stream a frame or distance frame (what) names, counted as one more
 * datagram of it; or NULL when it cannot be taken: an unannounced stream
 * (counted, and its sender asked to announce), an older session's frame,
 * or a restarted sender or new skeleton whose announcement has not come
 * (yet): frames wait for it (PROTOCOL.md 2). */
static rd_stream *frame_stream(rd_daemon *d, const char *what, const char *stream,
			       uint64_t session, uint32_t skeleton_hash,
			       const struct sockaddr_storage *from, socklen_t flen, int64_t rx_ns,
			       size_t dlen)
{
	rd_stream *s = rd_stream_find(d, stream);
	if (!s) {
		d->bad[RD_BAD_UNANNOUNCED]++;
		rd_log_rl(&d->rl_stream, RD_LOG_NOTICE,
			  "%s of unannounced stream %s: asking its sender to announce", what, stream);
		request_announce(d, stream, from, flen, rx_ns, dlen);
		return NULL;
	}
	s->datagrams++;
	if (session != s->session && old_session(s, session)) {
		drop(d, s, RD_DROP_STALE_SESSION);
		return NULL;
	}
	if (session != s->session || skeleton_hash != s->src_hash) {
		drop(d, s, RD_DROP_NOT_ANNOUNCED);
		if (!(s->local && s->attached)) /* whose name a device holds */
			request_announce(d, s->name, from, flen, rx_ns, dlen);
		return NULL;
	}
	return s;
}

void rd_stream_on_frame(rd_daemon *d, const rtw_packet *p, const struct sockaddr_storage *from,
			socklen_t flen, int64_t rx_ns, size_t dlen)
{
	const Retargetd__V1__Frame *f = p->frame;
	rd_stream *s = frame_stream(d, "frame", f->stream, f->session, f->skeleton_hash, from, flen,
				    rx_ns, dlen);
	if (!s)
		return;
	s->last_rx_ns = rx_ns;
	if ((int)f->njoints != s->ann_njoints) {
		drop(d, s, RD_DROP_JOINTS);
		return;
	}
	if (!s->rigged) {
		drop(d, s, RD_DROP_NO_RIG);
		return;
	}
	if (s->input == RD_INPUT_DISTANCES) {
		drop(d, s, RD_DROP_INPUT);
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
	s->input = RD_INPUT_POSITIONS;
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

/* ---------------------------------------------------------- distances */

/* Whether a part (a local source: a batch) of distance frame seq is taken:
 * RD_DROP_COUNT_ if so, else why not. parts 0: a local source. */
static rd_drop dist_check(const rd_stream *s, uint64_t seq, uint32_t part, uint32_t parts)
{
	if (s->input == RD_INPUT_POSITIONS)
		return RD_DROP_INPUT;
	if (s->have_seq && seq < s->last_seq)
		return RD_DROP_LATE;
	if (!s->d_valid || seq > s->d_seq)
		return RD_DROP_COUNT_; /* a new frame */
	if (seq < s->d_seq)
		return RD_DROP_LATE;
	/* the frame in progress, or the last one */
	if (parts && (s->d_have >> part & 1))
		return RD_DROP_DUPLICATE;
	if (!s->d_open)
		return RD_DROP_LATE; /* that frame was solved without it */
	if (parts != s->d_parts)
		return RD_DROP_PARTS;
	return RD_DROP_COUNT_;
}

/* The frame in progress is complete (partial: a newer frame began before
 * all its parts came): into the mailbox, received at rx_ns (when the
 * daemon knew it complete). */
static void dist_complete(rd_stream *s, int64_t rx_ns, int partial)
{
	s->d_open = 0;
	s->have_seq = 1;
	s->last_seq = s->d_seq;
	s->frames_in++;
	s->dist_partial += (uint64_t)partial;
	if (s->pending)
		s->drops[RD_DROP_OVERRUN]++;
	s->pending = 1;
	s->p_seq = s->d_seq;
	s->p_capture_ns = s->d_capture_ns;
	s->p_rx_ns = rx_ns;
}

/* Take in a checked part of distance frame seq (s->d_buf[0..n), wearer
 * joints): the retargeter holds the values from now on; frames go to the
 * mailbox as they complete. 0, or RT_ERR_INVALID when the retargeter
 * refused the batch (counted, logged; nothing of it is taken in). */
static int dist_take(rd_daemon *d, rd_stream *s, uint64_t seq, int64_t capture_ns, int64_t rx_ns,
		     int n, uint32_t part, uint32_t parts, int end, rt_err *err)
{
	/* kernel receive stamps may step back a little between batches:
	 * the retargeter's clock must not */
	int64_t t = rx_ns > s->d_clock ? rx_ns : s->d_clock;
	if (rt_retarget_dist_update(&s->rt, s->d_buf, n, t, err)) {
		s->drops[RD_DROP_DIST_REFUSED]++;
		rd_log_rl(&d->rl_stream, RD_LOG_WARNING,
			  "stream %s: distances of frame %llu refused: %s", s->name,
			  (unsigned long long)seq, err->msg);
		return RT_ERR_INVALID;
	}
	s->d_clock = t;
	s->input = RD_INPUT_DISTANCES;
	s->dist_parts++;
	s->dist_pairs += (uint64_t)n;
	if (!s->d_valid || seq != s->d_seq) {
		if (s->d_open)
			dist_complete(s, t, 1);
		if (s->have_seq && seq > s->last_seq + 1)
			s->lost += seq - s->last_seq - 1;
		s->d_valid = s->d_open = 1;
		s->d_seq = seq;
		s->d_parts = parts;
		s->d_have = 0;
		s->d_capture_ns = capture_ns;
	}
	if (parts)
		s->d_have |= 1ull << part;
	uint64_t all = parts >= 64 ? ~0ull : (1ull << parts) - 1;
	if (parts ? s->d_have == all : end)
		dist_complete(s, t, 0);
	return 0;
}

void rd_stream_on_distances(rd_daemon *d, const rtw_packet *p, const struct sockaddr_storage *from,
			    socklen_t flen, int64_t rx_ns, size_t dlen)
{
	const Retargetd__V1__DistanceFrame *f = p->distances;
	rd_stream *s = frame_stream(d, "distances", f->stream, f->session, f->skeleton_hash, from,
				    flen, rx_ns, dlen);
	if (!s)
		return;
	s->last_rx_ns = rx_ns;
	if (!s->rigged) {
		drop(d, s, RD_DROP_NO_RIG);
		return;
	}
	rd_drop why = dist_check(s, f->sequence, f->part, f->parts);
	if (why != RD_DROP_COUNT_) {
		if (why >= RD_DROP_STALE_SESSION)
			drop(d, s, why);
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
		s->d_buf[i].d = length_in(s, f->distance[i]);
		s->d_buf[i].conf = f->confidence[i];
	}
	rt_err err;
	if (dist_take(d, s, f->sequence, f->capture_ns, rx_ns, n, f->part, f->parts, 0, &err))
		return;
	s->peer = *from;
	s->peerlen = flen;
}

/* ------------------------------------------------------- local streams */

/* The skeleton of a local source: the wearer as given (End Sites as its
 * joints' has_end), Y up; its channel layout if it has one. */
static void skeleton_local(rd_stream *s, const rt_skeleton *w)
{
	s->src = *w;
	if (s->up_z)
		rd_skel_to_yup(&s->src);
	if (s->src.nchannels <= 0)
		rd_skel_layout(&s->src);
	s->ann_njoints = w->njoints;
	for (int j = 0; j < w->njoints; j++) {
		s->ann_joint[j] = j;
		s->ann_end[j] = -1;
	}
}

/* What a UDP sender would announce for the skeleton (joints, then an
 * "<name>_end" joint per End Site: PROTOCOL.md "End Sites"), hashed: the
 * identity of a local source's skeleton. */
static uint32_t local_hash(const rt_skeleton *w)
{
	static char names[2 * RT_MAX_JOINTS][RT_NAME_LEN + 8];
	const char *np[2 * RT_MAX_JOINTS];
	int par[2 * RT_MAX_JOINTS], n = 0;
	float off[2 * RT_MAX_JOINTS][3];
	for (int pass = 0; pass < 2; pass++)
		for (int j = 0; j < w->njoints; j++) {
			const rt_joint *J = &w->joints[j];
			if (pass && !J->has_end)
				continue;
			snprintf(names[n], sizeof names[n], pass ? "%s_end" : "%s", J->name);
			np[n] = names[n];
			par[n] = pass ? j : J->parent;
			for (int i = 0; i < 3; i++)
				off[n][i] = (float)(pass ? J->end_offset[i] : J->offset[i]);
			n++;
		}
	return rtw_skeleton_hash(n, np, par, (const float(*)[3])off);
}

static int local_check(const char *name, const rt_skeleton *w, int units, int nanchors,
		       const double (*anchors)[3], rt_err *err)
{
	if (!name || !rtw_name_valid(name))
		return rt_err_set(err, RT_ERR_INVALID,
				  "local stream name '%.80s' is not 1..%d bytes without control "
				  "characters",
				  name ? name : "(null)", RTW_MAX_NAME);
	if (!w || w->njoints < 1 || w->njoints > RTW_MAX_JOINTS)
		return rt_err_set(err, RT_ERR_INVALID, "stream %s: a wearer of %d joints (1..%d)",
				  name, w ? w->njoints : 0, RTW_MAX_JOINTS);
	for (int j = 0; j < w->njoints; j++) {
		const rt_joint *J = &w->joints[j];
		if (!rtw_name_valid(J->name))
			return rt_err_set(
			    err, RT_ERR_INVALID,
				"stream %s: joint %d: name not 1..%d bytes without control "
				"characters",
			    name, j, RTW_MAX_NAME);
		for (int k = 0; k < j; k++)
			if (!strcmp(w->joints[k].name, J->name))
				return rt_err_set(err, RT_ERR_INVALID,
						  "stream %s: joints %d and %d are both named %s",
						  name, k, j, J->name);
		if (j == 0 ? J->parent != -1 : J->parent < 0 || J->parent >= j)
			return rt_err_set(err, RT_ERR_INVALID,
					  "stream %s: joint %s: parent %d is not before it", name,
					  J->name, J->parent);
		for (int i = 0; i < 3; i++)
			if (!isfinite(J->offset[i]) || (J->has_end && !isfinite(J->end_offset[i])))
				return rt_err_set(err, RT_ERR_INVALID,
						  "stream %s: joint %s: offset not finite", name,
						  J->name);
	}
	if (units < RETARGETD__V1__UNITS__UNITS_METRES || units > RETARGETD__V1__UNITS__UNITS_CMU)
		return rt_err_set(err, RT_ERR_INVALID, "stream %s: unknown units %d", name, units);
	if (nanchors < 0 || nanchors > RTW_MAX_ANCHORS || (nanchors && !anchors))
		return rt_err_set(err, RT_ERR_INVALID, "stream %s: %d anchors (0..%d)", name,
				  nanchors, RTW_MAX_ANCHORS);
	for (int k = 0; k < nanchors; k++)
		for (int i = 0; i < 3; i++)
			if (!isfinite(anchors[k][i]))
				return rt_err_set(err, RT_ERR_INVALID,
						  "stream %s: anchor %d: not finite", name, k);
	return 0;
}

rd_stream *rd_stream_local(rd_daemon *d, const char *name, uint64_t session,
			   const rt_skeleton *wearer, int units, int up_z, int nanchors,
			   const double (*anchors)[3], rt_err *err)
{
	if (local_check(name, wearer, units, nanchors, anchors, err))
		return NULL;
	int64_t now = rt_now_ns();
	rd_stream *s = rd_stream_find(d, name);
	if (!s) {
		s = stream_create(d, name, now);
		if (!s) {
			d->bad[RD_BAD_STREAMS_FULL]++;
			rt_err_set(err, RT_ERR_LIMIT, "stream %s refused: max_streams (%d) reached",
				   name, d->max_streams);
			return NULL;
		}
		rd_log(RD_LOG_INFO, "stream %s announced by a local source (session %016llx)",
		       s->name, (unsigned long long)session);
	} else if (!s->local) {
		rd_log(RD_LOG_NOTICE, "stream %s: now fed by a local source (session %016llx)",
		       s->name, (unsigned long long)session);
	}
	if (!s->local || !s->attached) {
		/* a UDP stream's last announcement must not count as a repeat
		 * when a sender takes the name back */
		rtw_asm_reset(&s->ann);
		memset(&s->peer, 0, sizeof s->peer);
		s->peerlen = 0;
	}
	s->local = 1;
	s->attached = 1;
	s->last_rx_ns = now;
	s->announces++;
	stream_ann an = {
		.session = session,
		.hash = local_hash(wearer),
		.units = units,
		.up = up_z ? RETARGETD__V1__UP_AXIS__UP_Z : RETARGETD__V1__UP_AXIS__UP_Y,
		.has_layout = wearer->nchannels > 0,
		.nanchors = nanchors,
	};
	for (int k = 0; k < nanchors; k++)
		memcpy(an.anchors[k], anchors[k], sizeof an.anchors[k]);
	if (announce(s, &an)) {
		skeleton_local(s, wearer);
		rig_stream(d, s);
	}
	return s;
}

int rd_stream_local_distances(rd_daemon *d, rd_stream *s, uint64_t seq, int64_t capture_ns,
			      int64_t rx_ns, const rt_dist_meas *m, int n, int end_of_frame,
			      rt_err *err)
{
	if (!s->local || !s->attached)
		return rt_err_set(err, RT_ERR_INVALID, "stream %s: no local source attached",
				  s->name);
	s->last_rx_ns = rx_ns;
	if (!s->rigged) {
		s->drops[RD_DROP_NO_RIG]++;
		return rt_err_set(err, RT_ERR_INVALID, "stream %s: not retargeted: %s", s->name,
				  s->rig_error);
	}
	if (n < 0 || n > RTW_MAX_DIST_PAIRS || (n && !m)) {
		s->drops[RD_DROP_DIST_REFUSED]++;
		return rt_err_set(err, RT_ERR_LIMIT, "stream %s: %d measurements (0..%d a batch)",
				  s->name, n, RTW_MAX_DIST_PAIRS);
	}
	rd_drop why = dist_check(s, seq, 0, 0);
	if (why != RD_DROP_COUNT_) {
		s->drops[why]++;
		return rt_err_set(err, RT_ERR_INVALID, "stream %s: frame %llu dropped: %s", s->name,
				  (unsigned long long)seq, rd_drop_name(why));
	}
	for (int i = 0; i < n; i++) {
		s->d_buf[i] = m[i];
		s->d_buf[i].d = length_in(s, m[i].d);
	}
	return dist_take(d, s, seq, capture_ns, rx_ns, n, 0, 0, end_of_frame, err);
}

void rd_stream_local_gone(rd_daemon *d, rd_stream *s)
{
	(void)d;
	if (!s || !s->local || !s->attached)
		return;
	s->attached = 0;
	s->sources_gone++;
	if (s->d_open) {
		s->d_open = 0;
		s->drops[RD_DROP_INCOMPLETE]++;
	}
	/* retired stream_timeout_ms from now unless the source comes back,
	 * as a UDP stream whose sender stopped announcing */
	s->last_rx_ns = rt_now_ns();
	rd_log(RD_LOG_NOTICE, "stream %s: its local source went away (kept until retired)",
	       s->name);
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

/* The mailbox's positions as the retargeter takes them: by skeleton
 * joint and End Site, Y up. */
static void positions_in(rd_stream *s)
{
	const int na = s->ann_njoints;
	for (int a = 0; a < na; a++) {
		double v[3] = {s->p_pos[a][0], s->p_pos[a][1], s->p_pos[a][2]};
		point_in(s, v);
		if (s->ann_joint[a] >= 0)
			memcpy(s->in_pos[s->ann_joint[a]], v, sizeof v);
		else
			memcpy(s->in_end[s->ann_end[a]], v, sizeof v);
	}
	for (int j = 0; j < s->src.njoints; j++)
		if (!s->src.joints[j].has_end)
			memcpy(s->in_end[j], s->in_pos[j], sizeof s->in_end[j]);
}

static void solve(rd_daemon *d, rd_stream *s)
{
	s->pending = 0;
	/* what is left of the budget, counted from the kernel's receive
	 * time; a little floor so a frame that is already late still gets
	 * an iteration or two rather than "no deadline" (budget 0) */
	int64_t now = rt_now_ns();
	double left = d->cfg.budget_ms - (double)(now - s->p_rx_ns) * 1e-6;
	s->rt.opt.budget_ms = left > 0.05 ? left : 0.05;
	rt_frame_stats st;
	memset(&st, 0, sizeof st); /* the distance figures stay 0 for positions */
	int rc;
	if (s->input == RD_INPUT_DISTANCES) {
		/* from the measurements held at the frame's receive time; the
		 * temporal model steps by the announced frame time (0, e.g. a
		 * device without a rate: learned from the receive times) */
		rt_retargeter_set_frame_time(&s->rt,
					     s->frame_time > 0 ? s->frame_time : s->rate_frame_time, NULL);
		rc = rt_retarget_dist_solve(&s->rt, s->p_rx_ns, s->tgt_frame, &st);
	} else {
		positions_in(s);
		rc = rt_retarget_pose(&s->rt, (const double(*)[3])s->in_pos,
				      (const double(*)[3])s->in_end, NULL, s->tgt_frame, &st);
	}
	if (rc) {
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
		/* an attached local source is a sender that keeps announcing */
		if (!s || (s->local && s->attached) || now - s->last_rx_ns < to)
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
		if (!strcmp(def->name, s->profile) && fp == s->profile_fp &&
		    s->solver_paper == d->cfg.solver_paper) {
			if (s->rigged) {
				s->rt.opt.budget_ms = d->cfg.budget_ms;
				s->rt.opt.hold_ms = d->cfg.hold_ms;
			}
			continue;
		}
		if (s->solver_paper != d->cfg.solver_paper && fp == s->profile_fp)
			rd_log(RD_LOG_NOTICE, "stream %s: solver now %s: cold start", s->name,
			       d->cfg.solver_paper ? "paper" : "fast");
		else
			rd_log(RD_LOG_NOTICE, "stream %s: profile %s changed: new target", s->name,
			       def->name);
		forget_frames(s);
		rig_stream(d, s);
	}
}
