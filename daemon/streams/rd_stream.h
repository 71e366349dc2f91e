/* retargetd: streams — the per-stream part of the pipeline.
 *
 * A stream is one performer: a wearer skeleton announced by some input
 * adapter, the rig that pairs it with its profile's target, a one-slot
 * mailbox of the newest frame, the solver state and its counters. Input
 * adapters feed it through the functions below; rd_streams_solve_pending
 * solves what is in the mailboxes and hands each pose to the publishers
 * (rd_output.h). Nothing here knows a socket, a device or a wire format
 * of the outputs.
 */
#ifndef RD_STREAM_H
#define RD_STREAM_H

#include <stdint.h>

#include "rd_hist.h"
#include "rd_host.h"
#include "rt_retarget.h"
#include "rt_wire.h"

#define RD_OLD_SESSIONS 4 /* retired sender sessions remembered */

/* Why a frame of a known stream was dropped (counted per stream). */
typedef enum rd_drop {
	RD_DROP_LATE = 0,      /* older than the newest frame accepted (reordered, late) */
	RD_DROP_DUPLICATE,     /* that sequence (or that part) was already accepted */
	RD_DROP_INCOMPLETE,    /* a split frame overtaken before all its parts came */
	RD_DROP_OVERRUN,       /* replaced in the mailbox by a newer frame before solved */
	RD_DROP_STALE_SESSION, /* from a sender session that was replaced */
	RD_DROP_JOINTS,        /* joint count differs from the announcement */
	RD_DROP_NOT_ANNOUNCED, /* another session or skeleton hash than announced */
	RD_DROP_NO_RIG,        /* the stream could not be paired with its profile */
	RD_DROP_SOLVE,         /* the solver refused the frame */
	RD_DROP_INPUT,         /* positions to a distance stream or distances to a
	                        * position stream (the first frame of a session decides) */
	RD_DROP_PARTS,         /* a distance part whose part count is not its frame's */
	RD_DROP_DIST_NODE,     /* a distance pair naming no wearer joint: past the
	                        * announced joints, or an End Site joint */
	RD_DROP_DIST_REFUSED,  /* the retargeter refused a batch of distances (an
	                        * anchor not announced, ...: rt_retarget_dist_update) */
	RD_DROP_COUNT_
} rd_drop;

/* What a stream's frames carry (PROTOCOL.md "Distance streams"). */
typedef enum rd_input {
	RD_INPUT_NONE = 0,      /* no frame accepted in this session yet */
	RD_INPUT_POSITIONS = 1, /* Frame: joint positions */
	RD_INPUT_DISTANCES = 2, /* DistanceFrame (or a local source): distances */
} rd_input;

const char *rd_drop_name(rd_drop r);
/* "none", "positions", "distances" */
const char *rd_input_name(int input);

/* What an announcement says, whoever made it (a UDP Announce, a device):
 * units a Retargetd__V1__Units value, up a Retargetd__V1__UpAxis; the
 * anchors in the stream's units and axes. */
typedef struct rd_stream_ann {
	uint64_t session;
	uint32_t hash; /* the skeleton's identity (rtw_skeleton_hash) */
	int units, up;
	float frame_time;
	int has_layout;
	int nanchors;
	double anchors[RTW_MAX_ANCHORS][3];
} rd_stream_ann;

typedef struct rd_stream {
	int idx;
	uint64_t gen; /* unique per stream incarnation and target (see tgt_gen) */
	char name[RTW_MAX_NAME + 1];
	uint32_t name_hash;
	int64_t created_ns, last_rx_ns;
	/* who feeds it, for the status ("from ..."): set by its input
	 * adapter; source_epoch: bumped when another kind of source takes the
	 * name over (an adapter then forgets what it kept for the stream) */
	const char *(*origin)(void *ctx, const struct rd_stream *s, char *buf, size_t cap);
	void *origin_ctx;
	uint32_t source_epoch;

	/* the announcement */
	uint64_t session;
	uint64_t old_sessions[RD_OLD_SESSIONS];
	int nold;
	uint32_t src_hash;
	int units, up;
	float frame_time;
	float rate_frame_time; /* a local device's, from its rate_hz (0: none) */
	int has_layout;  /* the sender told its channel layout */
	int up_z;        /* announced Z up: converted to Y up inside */
	int ann_njoints; /* joints announced, End Site joints included */
	/* announced joint a is skeleton joint ann_joint[a], or (-1) the End
	 * Site of skeleton joint ann_end[a] (PROTOCOL.md "End Sites") */
	int ann_joint[RTW_MAX_JOINTS];
	int ann_end[RTW_MAX_JOINTS];
	rt_skeleton src; /* Y up */

	/* the profile and rig */
	char profile[RD_NAME_LEN];
	uint64_t profile_fp;
	int solver_paper; /* the rig was built with the paper's solver */
	int rigged;
	char rig_error[RT_ERR_LEN];
	rt_rig rig;
	rt_retargeter rt;
	double *tgt_frame;
	uint64_t tgt_gen;  /* bumped whenever the target skeleton is rebuilt */
	uint32_t tgt_hash; /* rtw_skeleton_hash of the target, in the stream's axes */
	/* the target's End Sites as published: a target file's all, the
	 * sender's own (scaled) otherwise; in the stream's axes */
	unsigned char tgt_has_end[RTW_MAX_JOINTS];
	float tgt_end[RTW_MAX_JOINTS][3];

	/* frames; frames_epoch: bumped when the frames in flight are to be
	 * forgotten (new session, new rig): inputs drop partial ones */
	uint32_t frames_epoch;
	int have_seq;
	uint64_t last_seq;
	int pending; /* the mailbox */
	uint64_t p_seq;
	int64_t p_capture_ns, p_rx_ns;
	float p_pos[RTW_MAX_JOINTS][3];
	double in_pos[RTW_MAX_JOINTS][3]; /* solve input (Y up) */
	double in_end[RTW_MAX_JOINTS][3];
	int input; /* rd_input of this session: its first accepted frame's */

	/* fed from inside the daemon (rd_stream_local), not over UDP; attached:
	 * its source is connected (the stream is then not retired) */
	int local, attached;
	/* room anchors, as announced (the stream's units and axes) */
	int nanchors;
	double anchors[RTW_MAX_ANCHORS][3];
	/* distance frames: the frame in progress, or the last one. Parts
	 * are independent: each is taken in when it arrives; the frame goes
	 * to the mailbox once all parts are in or a newer frame begins. */
	int d_valid, d_open;
	uint64_t d_seq;
	uint32_t d_parts; /* 0: a local source (complete at end_of_frame) */
	uint64_t d_have;  /* parts received, a bit each */
	int64_t d_capture_ns;
	int64_t d_clock; /* the retargeter's distance clock: never goes back */
	rt_dist_meas d_buf[RTW_MAX_DIST_PAIRS]; /* one part, in wearer joints */

	/* the last solve's output, in the stream's units and axes */
	float out_rot[RTW_MAX_JOINTS * 4];
	float out_pos[RTW_MAX_JOINTS * 3];
	float out_root[3];
	rt_frame_stats last;

	/* counters */
	uint64_t datagrams, frames_in, frames_out, drops[RD_DROP_COUNT_];
	uint64_t deadline_misses, solver_deadline_hits, sessions, lost, announces, rebuilds;
	uint64_t poses_sent;
	uint64_t dist_parts;   /* distance parts (local: batches) taken in */
	uint64_t dist_pairs;   /* measurements taken in */
	uint64_t dist_partial; /* distance frames solved with parts missing */
	uint64_t sources_gone; /* local: its source went away */
	rd_hist solve_hist, latency_hist;
} rd_stream;

int rd_streams_init(rd_daemon *d, rt_err *err);
void rd_streams_free(rd_daemon *d);
/* Solve the newest pending frame of every stream and publish it. */
void rd_streams_solve_pending(rd_daemon *d);
/* Retire streams silent for stream_timeout_ms. */
void rd_streams_tick(rd_daemon *d, int64_t now);
/* After a reload: rebuild the rig of every stream whose profile changed. */
void rd_streams_reprofile(rd_daemon *d);
rd_stream *rd_stream_find(rd_daemon *d, const char *name);

/* ------------------------------------------------- for input adapters */

/* A new stream of that name (not announced yet: rd_stream_announce next),
 * or NULL when max_streams are there (counted: d->streams_full). */
rd_stream *rd_stream_create(rd_daemon *d, const char *name, int64_t now);
/* A complete announcement for s: a new session or a new skeleton resets
 * the stream (PROTOCOL.md section 2); a repeat changes nothing but the
 * anchors. Returns 1 when the caller is to give the skeleton next
 * (rd_stream_set_skeleton), 0 when the stream keeps its rig. */
int rd_stream_announce(rd_daemon *d, rd_stream *s, const rd_stream_ann *an);
/* The announced skeleton: src (the stream's axes; Y up is made here),
 * its channel layout if has_layout, and the announced-joint maps (nann
 * joints, ann_joint / ann_end as in rd_stream); then the rig is built. */
void rd_stream_set_skeleton(rd_daemon *d, rd_stream *s, const rt_skeleton *src, int nann,
                            const int *ann_joint, const int *ann_end);
/* New room anchors of an announcement that is otherwise a repeat. */
void rd_stream_anchors(rd_stream *s, int n, const double (*a)[3]);
/* Whether a frame of (session, skeleton hash) belongs to s:
 * RD_DROP_COUNT_ if it does, else RD_DROP_STALE_SESSION (an older session:
 * not to be answered) or RD_DROP_NOT_ANNOUNCED (to be announced first).
 * Counted as one more datagram of s either way. */
rd_drop rd_stream_source_check(rd_stream *s, uint64_t session, uint32_t hash);
/* Count a drop (and log the ones that mean a broken sender). */
void rd_stream_drop(rd_daemon *d, rd_stream *s, rd_drop why);
/* A complete frame of positions (ann_njoints points in the stream's units
 * and axes, announced-joint order): into the mailbox. The caller checked
 * joints, rig, input kind and that seq is newer than the last. */
void rd_stream_positions(rd_stream *s, uint64_t seq, int64_t capture_ns, int64_t rx_ns,
                         const float (*pos)[3]);
/* Whether a part (parts 0: a local batch) of distance frame seq can be
 * taken: RD_DROP_COUNT_, or why not (the caller counts it). */
rd_drop rd_stream_dist_check(const rd_stream *s, uint64_t seq, uint32_t part, uint32_t parts);
/* Take in part `part` of `parts` (0: a local batch, complete at end) of
 * distance frame seq: s->d_buf[0..n), wearer joints, stream units. 0, or
 * RT_ERR_INVALID when the retargeter refused it (counted, logged). */
int rd_stream_dist_take(rd_daemon *d, rd_stream *s, uint64_t seq, int64_t capture_ns, int64_t rx_ns,
                        int n, uint32_t part, uint32_t parts, int end, rt_err *err);
/* A distance in the stream's units as the retargeter takes it. */
double rd_stream_length_in(const rd_stream *s, double d);

/* Streams fed from inside the daemon: a sensor device (inputs/devices/)
 * instead of a UDP sender. The stream is the same as a UDP one from there
 * on: profile by name, rig, solving, subscribers, counters, and the same
 * code takes the distances in. The pointer returned stays valid until
 * rd_stream_local_gone (or rd_daemon_free): while its source is attached
 * the stream is never retired, as a UDP stream whose sender keeps
 * announcing is not (libretarget-client re-announces every 2 s, idle or
 * not); after rd_stream_local_gone it is retired by the usual rule
 * (stream_timeout_ms without input, counted from then). A UDP Announce
 * cannot take the name of an attached local stream (dropped, counted
 * bad_announce); rd_stream_local takes over a UDP stream of that name
 * (the latest announcement wins, as between UDP senders). */

/* Create or re-announce a stream fed from inside the daemon (no UDP
 * peer); wearer in its own units/axes like an Announce (units: a
 * Retargetd__V1__Units value, up_z: Z up; End Sites as the skeleton's
 * has_end), profile chosen as for UDP streams by name; anchors in the
 * wearer's units and axes. The same session and skeleton again is a
 * repeat (only the anchors are updated); another session or skeleton
 * resets the stream as an Announce does. NULL with err on a bad argument
 * (name, skeleton, units, anchors) or a full stream table; a stream whose
 * wearer cannot be paired with its profile is returned unrigged, in the
 * error state a UDP stream gets (rig_error; its distances are refused). */
rd_stream *rd_stream_local(rd_daemon *d, const char *name, uint64_t session,
                           const rt_skeleton *wearer, int units, int up_z, int nanchors,
                           const double (*anchors)[3], rt_err *err);
/* Distances of frame seq (joint indices of the wearer skeleton as given;
 * b may be RT_ANCHOR_NODE(k); distances in the wearer's units) measured at
 * capture_ns (the source's clock) and received at rx_ns (CLOCK_MONOTONIC):
 * the same path as a UDP DistanceFrame part. Several calls may make one
 * frame (the same seq); end_of_frame = 1 on the last one hands the frame to
 * the solver, as does the first call of a newer seq. Returns 0, or
 * RT_ERR_INVALID / RT_ERR_LIMIT with err when the batch was dropped:
 * counted by reason (no rig, late, other input, more than
 * RTW_MAX_DIST_PAIRS, refused by the retargeter), or not at all when s has
 * no local source attached (gone, or a UDP sender's now). */
int rd_stream_local_distances(rd_daemon *d, rd_stream *s, uint64_t seq, int64_t capture_ns,
                              int64_t rx_ns, const rt_dist_meas *m, int n, int end_of_frame,
                              rt_err *err);
/* The source went away: counted, stream kept for its subscribers until
 * the usual retirement. */
void rd_stream_local_gone(rd_daemon *d, rd_stream *s);

#endif
