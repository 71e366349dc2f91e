/* retargetd core: the per-stream retargeter.
 *
 * One rt_retargeter per stream holds the warm start and a preallocated
 * workspace; rt_retarget_frame does the whole pipeline for one frame
 * without allocating:
 *
 *   source frame -> FK -> points p -> target distances d (eqs. 1-4)
 *   -> spectral-gradient solve from the previous frame's solution (eq. 5)
 *      with each elbow and knee kept on the source's side (bend_side)
 *   -> align (no reflection), place the root
 *   -> joint rotations on the target skeleton (rt_pose.h)
 */
#ifndef RT_RETARGET_H
#define RT_RETARGET_H

#include "rt_rig.h"
#include "rt_solver.h"

typedef enum rt_method {
	RT_METHOD_EDM = 0,	 /* the paper's method (default) */
	RT_METHOD_ROTATIONS = 1, /* baseline: local rotation transfer */
} rt_method;

typedef struct rt_retarget_opts {
	rt_method method;
	int iters;	  /* iteration cap per frame (default 50) */
	int first_iters;  /* cap for the first frame (default 1000) */
	double budget_ms; /* wall-clock deadline per frame (default 5) */
	double gtol;	  /* relative gradient tolerance (default 1e-5) */
	/* What we add to the paper (README "Beyond the paper"); each can be
	 * turned off, and rt_retarget_opts_paper turns them all off. */
	int precondition;    /* Laplacian-preconditioned spectral step (1) */
	int predict;	     /* warm start moved by the source's motion (1) */
	double contact_gain; /* C in 1 + C exp(-(d/tau / 0.1)^2) (100) */
	double temporal;     /* mu of the pull towards the prediction (10) */
	double bend_side;    /* weight of the bend-side term keeping each elbow
				and knee on the source's side (README "Beyond
				the paper"; 0: off) */
	/* Distance input (rt_retarget_distances): a measured pair missing
	 * from a frame keeps its last value this long, then drops out. */
	double hold_ms; /* (100) */
} rt_retarget_opts;

void rt_retarget_opts_default(rt_retarget_opts *o);
/* The paper's exact method: plain spectral gradient, warm start from the
 * previous solution as it is, the weights of eq. 6 only (bones boosted,
 * see rt_rig.c). */
void rt_retarget_opts_paper(rt_retarget_opts *o);

typedef struct rt_frame_stats {
	double solve_us; /* time in the solver */
	double frame_us; /* whole rt_retarget_frame */
	int iterations;
	double stress; /* eq. 5 at the solution */
	int converged;
	int deadline_hit;
	int flips_repaired; /* torso mirror images repaired this frame (limbs are
			       kept on their side in the solve) */
	/* distance input only */
	int pairs_measured; /* point pairs with a live measurement (fresh or held) */
	int anchored;	    /* 1: placed in the room by the anchors */
} rt_frame_stats;

typedef struct rt_retargeter {
	const rt_rig *rig;
	rt_retarget_opts opt;
	rt_solver solver;
	double *d;	 /* npairs target distances */
	double *wf;	 /* npairs weights of this frame (rig weights x contact) */
	double (*x)[3];	 /* np solved points (aligned): the warm start */
	double (*p)[3];	 /* np source points of the current frame */
	double (*p_prev)[3]; /* and of the previous one */
	double (*x_keep)[3]; /* the warm solution while a cold one is tried */
	double (*x_pred)[3]; /* a warm frame's start (the mirror test's reference) */
	double prev_stress;  /* eq. 5 of the previous frame */
	double (*pos)[3]; /* FK scratch, RT_MAX_JOINTS */
	double (*end)[3];
	long frames;	       /* frames solved since the last reset */
	/* distance input (allocated at init, used by rt_retarget_dist_*) */
	struct rt_dist_state *dist;
} rt_retargeter;

int rt_retargeter_init(rt_retargeter *r, const rt_rig *rig,
		       const rt_retarget_opts *o, rt_err *err);
void rt_retargeter_free(rt_retargeter *r);
/* Forget the warm start: the next frame is solved as a first frame. */
void rt_retargeter_reset(rt_retargeter *r);

/* Retarget one source frame (rig->src.nchannels values) into tgt_frame
 * (rig->tgt.nchannels values). Returns 0, or RT_ERR_INVALID if the source
 * frame holds a NaN or Inf (tgt_frame and the warm start are then left
 * untouched). Never allocates. */
int rt_retarget_frame(rt_retargeter *r, const double *src_frame,
		      double *tgt_frame, rt_frame_stats *st);

/* The same from source joint positions (rig->src.njoints, indexed by
 * source joint) and End Site positions (the same indexing; NULL when the
 * source has no End Site points), as a live stream delivers them.
 * src_frame, the source's channels, may be NULL: the twist of the root and
 * of end effectors then comes from the rest pose instead of the source
 * (which moves no joint: the same joint positions either way, the solve
 * and its cold start use the points only). Only RT_METHOD_EDM
 * (RT_ERR_INVALID otherwise, and for NaN/Inf). */
int rt_retarget_pose(rt_retargeter *r, const double (*pos)[3],
		     const double (*end)[3], const double *src_frame,
		     double *tgt_frame, rt_frame_stats *st);

/* ------------------------------------------------------ distance input
 *
 * A sensor suit measures distances between nodes worn on the body (and,
 * with UWB, to fixed anchors in the room) instead of positions. The wearer's
 * skeleton is the rig's source: it gives the bone lengths and tau. A
 * measured pair (u, v) of wearer joints becomes the target distance
 * ratio_uv * d (eq. 4) on the pair of points the joints sit at; pairs
 * neither measured nor bones get no weight (except a weak prior on pairs
 * two bones apart); confidence scales the weight. The wearer's own pose,
 * solved from the raw distances first, plays the part of a position
 * stream's source pose (prediction, alignment, limb repair): rt_dist.c.
 *
 * Anchors are points of the room with known positions (wearer units and
 * axes, Y up). Their ranges to body nodes place the body in the room: the
 * nodes' room positions are multilaterated and the wearer's pose is fitted
 * to them, and the target to the wearer's pose as for a position stream
 * (rotation, no reflection; root on leg_ratio x the wearer's root).
 * Without anchors the output is in a body frame: the first frame is placed
 * with its root at the origin and oriented as the wearer's rest pose; each
 * later frame is rigidly fitted (torso-weighted) to the one before, so the
 * body frame never spins or mirrors (and does not follow the wearer walking
 * or turning, which distances cannot see). The mirror image the distances
 * cannot exclude is decided by anatomy: feet point forwards and knees bend
 * forwards in the pelvis frame (legs and their sides found from the rig and
 * the joint names, right-handed axes).
 *
 * A retargeter takes one kind of input: positions (rt_retarget_frame,
 * rt_retarget_pose) or distances (rt_retarget_dist_*); reset it to switch. */

#define RT_MAX_ANCHORS 16
/* Node id of anchor k (0 <= k < RT_MAX_ANCHORS) in rt_dist_meas.b. */
#define RT_ANCHOR_NODE(k) (-1 - (k))
#define RT_IS_ANCHOR_NODE(b) ((b) < 0 && (b) >= -RT_MAX_ANCHORS)
#define RT_ANCHOR_INDEX(b) (-1 - (b))

typedef struct rt_dist_meas {
	int a;	     /* wearer (source) joint index */
	int b;	     /* wearer joint index, or RT_ANCHOR_NODE(k) */
	double d;    /* measured distance, wearer units (>= 0) */
	double conf; /* confidence in (0, 1]; 0: no measurement (ignored) */
} rt_dist_meas;

/* Configure the room anchors (wearer units, Y up); n = 0: none. Returns 0
 * or RT_ERR_INVALID (n out of range, a non-finite coordinate). Setup only
 * (does not allocate, may be called again). */
int rt_retargeter_set_anchors(rt_retargeter *r, int n, const double (*pos)[3],
			      rt_err *err);

/* The source's frame time in seconds (0: unknown, the default): the
 * temporal model of the distances steps by it once a solved frame, and
 * hold_ms counts in solved frames of it (a pair is held while it was
 * measured at most hold_ms + half a frame before the frame solved), so
 * that the times measurements come with (receive times) change nothing.
 * Unknown, the step is learned from the solve times (the median
 * interval) and hold_ms is judged on the times given. Setup only.
 * Returns 0 or RT_ERR_INVALID (negative or not finite). */
int rt_retargeter_set_frame_time(rt_retargeter *r, double seconds, rt_err *err);

/* With a frame time: the index of the frame the next measurements
 * (rt_retarget_dist_update) and the next solve belong to (a stream's
 * sequence number: any origin, increasing). Frames skipped between two
 * solves (lost, or never solved: a daemon's overrun) are then steps of the
 * temporal model without a measurement and held measurements age by them.
 * Not called, every solve is the frame after the last one. */
void rt_retargeter_set_frame_index(rt_retargeter *r, int64_t index);

/* Take in measurements at time t_ns (any clock, monotonic per stream):
 * each replaces the held value of its pair. Pairs of two joints at the
 * same point (a zero-length bone) and bone pairs (the skeleton knows their
 * length better than a sensor) are ignored. Validates the whole batch
 * first: a joint index out of range, an anchor not configured, a == b, a
 * negative or non-finite distance or a confidence outside [0, 1] refuses
 * it all (RT_ERR_INVALID, err names the entry and what was wrong; nothing
 * is taken in). Never allocates. */
int rt_retarget_dist_update(rt_retargeter *r, const rt_dist_meas *m, int n,
			    int64_t t_ns, rt_err *err);

/* Solve one frame at time t_ns from the measurements held (those older than
 * hold_ms drop out) into tgt_frame (rig->tgt.nchannels values). Only
 * RT_METHOD_EDM. Never allocates. */
int rt_retarget_dist_solve(rt_retargeter *r, int64_t t_ns, double *tgt_frame,
			   rt_frame_stats *st);

/* rt_retarget_dist_update then rt_retarget_dist_solve. */
int rt_retarget_distances(rt_retargeter *r, const rt_dist_meas *m, int n,
			  int64_t t_ns, double *tgt_frame, rt_frame_stats *st,
			  rt_err *err);

/* ------------------------------------------------------ internal
 *
 * For the distance input (rt_dist.c), which shares the position path's
 * solve. */
/* The retargeting solve of rt_retarget_pose from its source points on:
 * r->p (this frame) and r->p_prev (the previous one) set, r->d and r->wf
 * filled and given to the solver (rt_solver_set_weights). Warm start or
 * cold start, stress-jump re-solve, alignment to
 * r->p, limb repair. Leaves the solution in r->x and adds to *st. t0: the
 * frame's start (for the budget), ts: the solve's (for st->solve_us), mu:
 * the temporal term's weight. Does not count the frame (r->frames). */
int rt_retarget_solve_points(rt_retargeter *r, int64_t t0,
			     int64_t ts, double mu, rt_frame_stats *st);

#endif
