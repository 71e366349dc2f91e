/* retargetd: streams (rd_stream.h).
 *
 * A stream exists once an input adapter created it with a complete
 * announcement (rd_stream_create, rd_stream_announce). Its rig pairs the
 * announced skeleton with its profile's target; a stream whose pairing
 * fails stays known, in an error state, so its frames are dropped and
 * counted as "no_rig" rather than answered with AnnounceRequests forever.
 *
 * Frames. A frame must follow the stream's announcement (skeleton hash,
 * joint count) and session, and be newer than the newest one accepted:
 * anything else is dropped by reason (the inputs check with
 * rd_stream_source_check, and count with rd_stream_drop). A complete frame
 * goes into the stream's one-slot mailbox; rd_streams_solve_pending solves
 * what is there after each loop wakeup, with whatever is left of the
 * budget (which started at the kernel's receive time) as the solver's
 * deadline, and hands the pose to every publisher (rd_outputs_publish).
 *
 * Sessions. A sender that restarts picks a new session id and announces.
 * The complete announcement resets the stream cleanly (sequence tracking,
 * what inputs were reassembling: frames_epoch, warm start; the rig stays
 * if the skeleton did not change). Replaced session ids are remembered,
 * so a stray frame of the old session (reordered, duplicated) is dropped
 * as "stale_session" and cannot flip the stream back.
 *
 * Distances (PROTOCOL.md "Distance streams"). A distance frame carries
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
 * sensor device and go through the same announcement, distance and
 * solving code.
 */
#include "rd_stream.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rd_output.h"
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

double rd_stream_length_in(const rd_stream *s, double d)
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
	s->tgt_frame = NULL;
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

/* The target skeleton as publishers give it out: its End Sites (a
 * target file's all: the rig only uses those the sender has too; the
 * sender's own, scaled, otherwise) and its hash, in the stream's axes. */
static void target_published(rd_stream *s, const rd_profile *prof)
{
	const rt_skeleton *t = &s->rig.tgt;
	const int n = t->njoints;
	static const char *names[RTW_MAX_JOINTS];
	static int parents[RTW_MAX_JOINTS];
	static float offs[RTW_MAX_JOINTS][3];
	for (int j = 0; j < n; j++) {
		const rt_joint *J = &t->joints[j];
		/* back to the stream's axes: subscribers get what the sender
		 * announced in */
		double o[3] = {J->offset[0], J->offset[1], J->offset[2]};
		if (s->up_z)
			rd_from_yup(o);
		names[j] = J->name;
		parents[j] = J->parent;
		for (int i = 0; i < 3; i++)
			offs[j][i] = (float)o[i];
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
		s->tgt_has_end[j] = (unsigned char)he;
		for (int i = 0; i < 3; i++)
			s->tgt_end[j][i] = he ? (float)eo[i] : 0.0f;
	}
	s->tgt_hash = rtw_skeleton_hash(n, names, parents, (const float(*)[3])offs);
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
	if (!s->tgt_frame) {
		rc = rt_err_set(&err, RT_ERR_NOMEM, "out of memory");
		unrig(s);
		goto fail;
	}
	target_published(s, prof);
	s->tgt_gen = ++d->gen_counter;
	s->rebuilds++;
	apply_anchors(s);
	rd_log(RD_LOG_INFO, "stream %s: %d joints, profile %s -> %d target joints, %d points", s->name,
	       s->src.njoints, s->profile, s->rig.tgt.njoints, s->rig.np);
	rd_outputs_stream_changed(d, s);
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
	s->frames_epoch++; /* inputs drop what they were assembling */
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

rd_stream *rd_stream_create(rd_daemon *d, const char *name, int64_t now)
{
	int slot = -1;
	for (int i = 0; i < d->max_streams && slot < 0; i++)
		if (!d->streams[i])
			slot = i;
	rd_stream *s = slot < 0 ? NULL : calloc(1, sizeof *s);
	if (!s) {
		d->streams_full++;
		return NULL;
	}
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


/* A complete announcement for stream s (which may be new): a new session
 * or a new skeleton resets the stream (PROTOCOL.md section 2); a repeat
 * changes nothing but the anchors. Returns 1 when the skeleton is to be
 * (re)built: the caller then fills s->src and the announced-joint maps and
 * calls rig_stream. */
int rd_stream_announce(rd_daemon *d, rd_stream *s, const rd_stream_ann *an)
{
	(void)d;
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

void rd_stream_set_skeleton(rd_daemon *d, rd_stream *s, const rt_skeleton *src, int nann,
			    const int *ann_joint, const int *ann_end)
{
	s->src = *src;
	if (s->up_z)
		rd_skel_to_yup(&s->src);
	if (s->src.nchannels <= 0)
		rd_skel_layout(&s->src);
	s->ann_njoints = nann;
	memcpy(s->ann_joint, ann_joint, sizeof s->ann_joint[0] * (size_t)nann);
	memcpy(s->ann_end, ann_end, sizeof s->ann_end[0] * (size_t)nann);
	rig_stream(d, s);
}

void rd_stream_anchors(rd_stream *s, int n, const double (*a)[3])
{
	if (take_anchors(s, n, a)) {
		rd_log(RD_LOG_NOTICE, "stream %s: anchors changed (%d)", s->name, s->nanchors);
		apply_anchors(s);
	}
}

void rd_stream_drop(rd_daemon *d, rd_stream *s, rd_drop why)
{
	s->drops[why]++;
	if (why >= RD_DROP_STALE_SESSION)
		rd_log_rl(&d->rl_stream, RD_LOG_WARNING, "stream %s: frame dropped: %s", s->name,
			  rd_drop_name(why));
}

rd_drop rd_stream_source_check(rd_stream *s, uint64_t session, uint32_t hash)
{
	s->datagrams++;
	if (session != s->session && old_session(s, session))
		return RD_DROP_STALE_SESSION;
	if (session != s->session || hash != s->src_hash)
		return RD_DROP_NOT_ANNOUNCED;
	return RD_DROP_COUNT_;
}

void rd_stream_positions(rd_stream *s, uint64_t seq, int64_t capture_ns, int64_t rx_ns,
			 const float (*pos)[3])
{
	s->input = RD_INPUT_POSITIONS;
	if (s->have_seq && seq > s->last_seq + 1)
		s->lost += seq - s->last_seq - 1;
	s->have_seq = 1;
	s->last_seq = seq;
	s->frames_in++;
	if (s->pending)
		s->drops[RD_DROP_OVERRUN]++;
	s->pending = 1;
	s->p_seq = seq;
	s->p_capture_ns = capture_ns;
	s->p_rx_ns = rx_ns;
	memcpy(s->p_pos, pos, sizeof(float[3]) * (size_t)s->ann_njoints);
}

/* ---------------------------------------------------------- distances */

/* Whether a part (a local source: a batch) of distance frame seq is taken:
 * RD_DROP_COUNT_ if so, else why not. parts 0: a local source. */
rd_drop rd_stream_dist_check(const rd_stream *s, uint64_t seq, uint32_t part, uint32_t parts)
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
int rd_stream_dist_take(rd_daemon *d, rd_stream *s, uint64_t seq, int64_t capture_ns, int64_t rx_ns,
			int n, uint32_t part, uint32_t parts, int end, rt_err *err)
{
	/* kernel receive stamps may step back a little between batches:
	 * the retargeter's clock must not */
	int64_t t = rx_ns > s->d_clock ? rx_ns : s->d_clock;
	/* stamped with its frame's index (a part of a frame overrun by a
	 * newer one is then a measurement of its own frame) */
	rt_retargeter_set_frame_index(&s->rt, (int64_t)seq);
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


/* ------------------------------------------------------- local streams */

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
		s = rd_stream_create(d, name, now);
		if (!s) {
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
		s->source_epoch++;
		s->origin = NULL;
	}
	s->local = 1;
	s->attached = 1;
	s->last_rx_ns = now;
	s->announces++;
	rd_stream_ann an = {
		.session = session,
		.hash = local_hash(wearer),
		.units = units,
		.up = up_z ? RETARGETD__V1__UP_AXIS__UP_Z : RETARGETD__V1__UP_AXIS__UP_Y,
		.has_layout = wearer->nchannels > 0,
		.nanchors = nanchors,
	};
	for (int k = 0; k < nanchors; k++)
		memcpy(an.anchors[k], anchors[k], sizeof an.anchors[k]);
	if (rd_stream_announce(d, s, &an)) {
		static int ident[RTW_MAX_JOINTS], none[RTW_MAX_JOINTS];
		for (int j = 0; j < wearer->njoints; j++) {
			ident[j] = j;
			none[j] = -1;
		}
		rd_stream_set_skeleton(d, s, wearer, wearer->njoints, ident, none);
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
	rd_drop why = rd_stream_dist_check(s, seq, 0, 0);
	if (why != RD_DROP_COUNT_) {
		s->drops[why]++;
		return rt_err_set(err, RT_ERR_INVALID, "stream %s: frame %llu dropped: %s", s->name,
				  (unsigned long long)seq, rd_drop_name(why));
	}
	for (int i = 0; i < n; i++) {
		s->d_buf[i] = m[i];
		s->d_buf[i].d = rd_stream_length_in(s, m[i].d);
	}
	return rd_stream_dist_take(d, s, seq, capture_ns, rx_ns, n, 0, 0, end_of_frame, err);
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
		/* frames not solved since the last solve (lost, overrun) are
		 * steps of the temporal model without a measurement */
		rt_retargeter_set_frame_index(&s->rt, (int64_t)s->p_seq);
		rc = rt_retarget_dist_solve(&s->rt, s->p_rx_ns, s->tgt_frame, &st);
	} else {
		positions_in(s);
		rc = rt_retarget_pose(&s->rt, (const double(*)[3])s->in_pos,
				      (const double(*)[3])s->in_end, NULL, s->tgt_frame, &st);
	}
	if (rc) {
		rd_stream_drop(d, s, RD_DROP_SOLVE);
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

	s->poses_sent += (uint64_t)rd_outputs_publish(d, s, s->p_seq, s->p_capture_ns, s->p_rx_ns);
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
