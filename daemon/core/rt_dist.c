/* retargetd core: retargeting from measured distances (a sensor suit).
 *
 * The EDM formulation needs no positions: a frame is a set of target
 * distances and weights. What a suit measures is a sparse, noisy subset of
 * the source EDM. Each frame is solved in two steps:
 *
 *  1. The wearer's pose y from the tracked distances (wearer bones,
 *     measured pairs weighted w_uv x confidence x a robust factor against
 *     ranges longer than the pose (robust_update), a weak rest-pose prior
 *     on pairs two bones apart that no sensor measures). A real body produced these
 *     distances, so this problem is consistent: its minimum is the pose up
 *     to the noise, a rigid motion and a mirror image. Warm started; after
 *     a stress jump, and every RT_DIST_RESEED frames, also solved from a
 *     classical-MDS start (no local minima: a limb swung through the body,
 *     an arm folded the wrong way after a jump) and the better kept. The
 *     mirror image is decided by anatomy (chirality()), the rigid motion by
 *     the anchors (multilateration) or, without them, by a body frame kept
 *     continuous from frame to frame.
 *
 *  2. The target, exactly as a position stream's frame with the wearer's
 *     pose y as the source points (all pairs, eqs. 1-4, contact factor,
 *     prediction from y's motion, temporal term, alignment to y, limb
 *     repair against y): a positions frame.
 *
 * Noise does not reach the output as jitter: every measured distance is
 * tracked by a constant-velocity Kalman filter that adapts to speed
 * (rt_track.h, filter_step) before step 1, and the wearer's placed pose
 * by another (per point and axis, pose_filter) before step 2. README
 * "Sensor suits" has the alternatives measured.
 *
 * Step 1 is what makes step 2 work: solved directly (measured: the target
 * problem alone, warm started from the previous frame), the 5 mm-noise
 * error of the default suit against the pose retargeted from positions was
 * 3-4 cm on Bandai walks and runs (against 1.4-1.8 cm), because a target
 * problem whose proportions changed has minima a real body's does not, and
 * nothing predicts the motion.
 *
 * Measurements are held: each pair keeps its track (predicted through
 * the gap) for hold_ms and then drops out, so a frame missing some pairs
 * (dropouts, a lost datagram) does not change the problems' weights,
 * which also spares the preconditioners a rebuild. With a frame time
 * (rt_retargeter_set_frame_time) the hold counts solved frames.
 */
#include "rt_dist.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "rt_math.h"
#include "rt_pose.h"
#include "rt_track.h"

/* Weight of the rest-pose prior on unmeasured pairs two bones apart,
 * relative to the pair's solver weight. Small enough that a measured pair
 * always wins. */
#define RT_DIST_PRIOR 0.02
/* Body-frame fit: torso points (within two edges of the root) weigh 1,
 * the others this much. */
#define RT_DIST_LIMB_FIT 0.05
/* As RT_JUMP in rt_retarget.c: a frame whose stress jumps past this
 * multiple of the previous one is solved again from the rest pose. */
#define RT_DIST_JUMP 3.0
/* Gauss-Newton iterations of a node's multilateration per frame (warm
 * started from the previous frame's estimate). */
#define RT_DIST_GN 4

#define CONTACT_WIDTH 0.1
/* (A temporal term on the wearer's solve, anchored at that prediction, was
 * measured to cost accuracy without reducing the jitter: mu = 1 / 3 / 10
 * gave 3.9 / 4.2 / 5.3 cm on a Bandai walk against 1.4 cm without.) */
/* The wearer's warm start: the previous pose moved on by this fraction of
 * its last frame-to-frame motion (the 50 iterations a frame do not always
 * converge it: measured, 0 / 0.5 / 1 gave 1.53 / 1.41 / 1.40 cm on average
 * over the 11 takes above; 0.5 overshoots less on noise). */
#define RT_DIST_VELOCITY 0.5
/* as RT_PRECOND_TOL in rt_retarget.c */
#define RT_DIST_PRECOND_TOL 0.25

/* Classical MDS start (see mds_start): at most this many sensed points,
 * Jacobi sweeps at most RT_DIST_JACOBI. */
#define RT_DIST_MDS_MAX 64
#define RT_DIST_JACOBI 30
/* A warm solution is checked against a fresh cold one every this many
 * frames; the cold one replaces it only when its stress is below
 * RT_DIST_COLD_GAIN x the warm one's. */
#define RT_DIST_RESEED 30
#define RT_DIST_COLD_GAIN 0.8
/* (Capping the wearer's solve at 20 warm iterations, or its checks from
 * the MDS start at 100, and checking every 60 frames instead of 30, was
 * measured: CPU per frame 3.2x -> 2.6x a positions frame on CMU 13_29,
 * but the bundled 13_29 cut came out at 3.1-4.6 cm instead of 1.1, the
 * Bandai walk at 1.9 instead of 1.2: kept as it was.) */
/* A pose is mirrored when its chirality (about +-1 for a clear pose) is
 * below -RT_DIST_CHIRAL (hysteresis: a pose that cannot tell never
 * toggles). */
#define RT_DIST_CHIRAL 0.1
/* Process noise of the distance tracks: q = RT_DIST_Q x L^2 per s^3, L the
 * longest chain of the wearer (fingertip to toe, about 2 m), and of the
 * tracks of the wearer's pose, RT_DIST_YQ x L^2. Measured (default suit,
 * 5 mm, 10% dropout, 11 takes; jitter ratio / mean joint error): pairs
 * only at 0.1 / 1 / 10 gave 6.4 / 9.2 / 13.3 and 0.81 / 0.78 / 0.80 cm on
 * CMU 13_29; below 0.3 the body frame lags the turns; the pose tracks at
 * 0.03 / 0.1 / 0.3 / 1 with the pairs at 1: 4.0 / 4.8 / 5.6 / 6.6 and
 * 0.87 / 0.84 / 0.82 / 0.81 cm. */
#define RT_DIST_Q 1.0
#define RT_DIST_YQ 0.1
/* The noise estimate: the median of this many frames' figures. */
#define RT_DIST_NOISE_N 31
/* see restart_cut */
#define RT_DIST_CUT 100.0
typedef struct rt_noise_est {
	double ring[RT_DIST_NOISE_N];
	long n;
	double sig2;
} rt_noise_est;

typedef struct rt_dist_state {
	int np, npairs;
	int src_pt[RT_MAX_JOINTS]; /* wearer joint -> point, -1: none */
	/* per pair: the held measurement */
	double *meas;	 /* wearer units */
	double *conf;
	int64_t *t_meas; /* 0 with conf 0: never measured */
	unsigned char *kind; /* 1 bone, 2 prior, 0 other */
	unsigned short *pu, *pv; /* the pair's points */
	double *rest;	 /* target rest distance (prior pairs) */
	/* anchors */
	int nanchors;
	double anchor[RT_MAX_ANCHORS][3];
	double *ar;	 /* np x RT_MAX_ANCHORS ranges */
	double *ac;	 /* confidence */
	int64_t *at;
	double (*room)[3]; /* np multilaterated node positions */
	unsigned char *room_ok;
	/* the body frame */
	double (*rest_pts)[3]; /* the wearer's rest pose, root at the origin */
	rt_solver ssolver;     /* the wearer's pose from the raw distances */
	double *ds, *ws;       /* its distances and weights */
	double *fitw;	       /* body-frame fit weights */
	double (*ref)[3];      /* the previous frame's pose */
	double (*x_cold)[3];
	double (*y_prev)[3];   /* the wearer's pose two frames ago */
	/* classical MDS start */
	int *deg;	       /* live measured pairs of each point this frame */
	int mds_cap;
	int *mds_pt;	       /* the sensed points, mds_cap */
	double *mB, *mV;       /* mds_cap^2 each */
	double (*mX)[3];       /* mds_cap */
	long since_cold;       /* frames (of the frame clock) since the last cold solve */
	double prev_stress;    /* the wearer solve's, previous frame */
	/* chirality (see chirality()) */
	int chiral_ok, chiral_sign;
	int hip[2], knee[2], ankle[2], leaf[2];
	int nspine;
	int spine[RT_MAX_POINTS];
	/* the temporal model (see filter_step) */
	rt_track *trk;		/* npairs */
	rt_track *atrk;		/* np x RT_MAX_ANCHORS */
	unsigned char *fresh;	/* npairs: measured since the last solve */
	unsigned char *afresh;	/* np x RT_MAX_ANCHORS */
	double *scr;		/* npairs + np x RT_MAX_ANCHORS scratch */
	rt_noise_est ne, ane;	/* measurement noise: pairs, anchor ranges */
	int64_t t_solve;	/* the last solve's time, 0: none yet */
	double dt_nom;		/* the usual interval between solves (s) */
	double dt_ring[RT_DIST_NOISE_N];
	double frame_time;	/* given (rt_retargeter_set_frame_time), 0: none */
	long ndt;
	/* the frame clock (with a frame time): the frame being solved, in
	 * frames since the first solve, advanced by the frame indices given
	 * (rt_retargeter_set_frame_index; one a solve without them) */
	int64_t idx_next, idx_last; /* given; the last solve's */
	int idx_set;
	int64_t fclock;		/* the last solve's frame */
	int gap;		/* frames since the last solve (this solve's) */
	double q, v2;		/* process noise intensity, initial rate variance */
	rt_track *ytrk;		/* np x 3: the wearer's pose */
	rt_noise_est yne;
	double (*yraw)[3], (*yrawprev)[3], (*yfprev)[3];
	double *rob;		/* npairs: robust weight from the last residual */
	int *cut;		/* max(npairs, 3 np): surprised tracks (restart_cut) */
	double yq;
} rt_dist_state;

static void chiral_setup(const rt_rig *rig, rt_dist_state *s);
static void filter_reset(rt_dist_state *s);
static int64_t hold_clock(const rt_retargeter *r, int64_t t_ns);
static int64_t frame_clock(const rt_retargeter *r);
static int frame_gap(const rt_retargeter *r);

static void rest_points(const rt_rig *rig, double (*pts)[3])
{
	const rt_skeleton *t = &rig->src;
	double pos[RT_MAX_JOINTS][3], end[RT_MAX_JOINTS][3];
	for (int j = 0; j < t->njoints; j++) {
		const rt_joint *jt = &t->joints[j];
		if (jt->parent < 0)
			rt_v3set(pos[j], 0, 0, 0);
		else
			rt_v3add(pos[j], pos[jt->parent], jt->offset);
		if (jt->has_end)
			rt_v3add(end[j], pos[j], jt->end_offset);
		else
			rt_v3copy(end[j], pos[j]);
	}
	rt_rig_src_points(rig, (const double(*)[3])pos, (const double(*)[3])end, pts);
	double r0[3];
	rt_v3copy(r0, pts[0]);
	for (int q = 0; q < rig->np; q++)
		rt_v3sub(pts[q], pts[q], r0);
}

int rt_dist_state_init(rt_retargeter *r, rt_err *err)
{
	const rt_rig *rig = r->rig;
	const int np = rig->np, npairs = rig->npairs;
	rt_dist_state *s = calloc(1, sizeof *s);
	if (!s)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for the distance input");
	r->dist = s;
	s->np = np;
	s->npairs = npairs;
	s->meas = calloc((size_t)npairs, sizeof(double));
	s->conf = calloc((size_t)npairs, sizeof(double));
	s->t_meas = calloc((size_t)npairs, sizeof(int64_t));
	s->kind = calloc((size_t)npairs, 1);
	s->pu = calloc((size_t)npairs, sizeof(unsigned short));
	s->pv = calloc((size_t)npairs, sizeof(unsigned short));
	s->rest = calloc((size_t)npairs, sizeof(double));
	s->ar = calloc((size_t)np * RT_MAX_ANCHORS, sizeof(double));
	s->ac = calloc((size_t)np * RT_MAX_ANCHORS, sizeof(double));
	s->at = calloc((size_t)np * RT_MAX_ANCHORS, sizeof(int64_t));
	s->room = calloc((size_t)np, sizeof(double[3]));
	s->room_ok = calloc((size_t)np, 1);
	s->rest_pts = calloc((size_t)np, sizeof(double[3]));
	s->fitw = calloc((size_t)np, sizeof(double));
	s->ref = calloc((size_t)np, sizeof(double[3]));
	s->x_cold = calloc((size_t)np, sizeof(double[3]));
	s->ds = calloc((size_t)npairs, sizeof(double));
	s->y_prev = calloc((size_t)np, sizeof(double[3]));
	s->ws = calloc((size_t)npairs, sizeof(double));
	s->deg = calloc((size_t)np, sizeof(int));
	s->mds_cap = np < RT_DIST_MDS_MAX ? np : RT_DIST_MDS_MAX;
	s->mds_pt = calloc((size_t)s->mds_cap, sizeof(int));
	s->mB = calloc((size_t)s->mds_cap * (size_t)s->mds_cap, sizeof(double));
	s->mV = calloc((size_t)s->mds_cap * (size_t)s->mds_cap, sizeof(double));
	s->mX = calloc((size_t)s->mds_cap, sizeof(double[3]));
	s->trk = calloc((size_t)npairs, sizeof(rt_track));
	s->atrk = calloc((size_t)np * RT_MAX_ANCHORS, sizeof(rt_track));
	s->fresh = calloc((size_t)npairs, 1);
	s->afresh = calloc((size_t)np * RT_MAX_ANCHORS, 1);
	s->scr = calloc((size_t)npairs + (size_t)np * RT_MAX_ANCHORS, sizeof(double));
	s->ytrk = calloc((size_t)np * 3, sizeof(rt_track));
	s->yraw = calloc((size_t)np, sizeof(double[3]));
	s->rob = calloc((size_t)npairs, sizeof(double));
	s->cut = calloc((size_t)(npairs > 3 * np ? npairs : 3 * np), sizeof(int));
	if (!s->rob || !s->cut)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for the distance input");
	for (int k = 0; k < npairs; k++)
		s->rob[k] = 1;
	s->yrawprev = calloc((size_t)np, sizeof(double[3]));
	s->yfprev = calloc((size_t)np, sizeof(double[3]));
	if (!s->ytrk || !s->yraw || !s->yrawprev || !s->yfprev || !s->trk || !s->atrk ||
	    !s->fresh || !s->afresh || !s->scr)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for the distance input");
	if (!s->y_prev || !s->ds || !s->ws || !s->pu || !s->pv || !s->deg || !s->mds_pt || !s->mB || !s->mV || !s->mX)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for the distance input");
	if (!s->meas || !s->conf || !s->t_meas || !s->kind || !s->rest || !s->ar || !s->ac ||
	    !s->at || !s->room || !s->room_ok || !s->rest_pts || !s->fitw || !s->ref ||
	    !s->x_cold)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for the distance input");

	for (int j = 0; j < RT_MAX_JOINTS; j++)
		s->src_pt[j] = -1;
	for (int j = 0; j < rig->tgt.njoints; j++) {
		int sj = rig->map[j];
		if (sj >= 0 && sj < RT_MAX_JOINTS)
			s->src_pt[sj] = rig->joint_pt[j];
	}
	rest_points(rig, s->rest_pts);
	/* depth of each point in the tree (points come parents first) */
	int depth[RT_MAX_POINTS];
	for (int q = 0; q < np; q++) {
		depth[q] = rig->pt_parent[q] < 0 ? 0 : depth[rig->pt_parent[q]] + 1;
		s->fitw[q] = depth[q] <= 2 ? 1.0 : RT_DIST_LIMB_FIT;
	}
	chiral_setup(rig, s);
	/* the process noise, in the body's own size: L, the longest chain */
	double L = 0;
	for (int k = 0; k < npairs; k++)
		L = fmax(L, rig->tau_src[k]);
	s->q = RT_DIST_Q * L * L;
	s->yq = RT_DIST_YQ * L * L;
	s->v2 = L * L;
	filter_reset(s);
	memcpy(s->ws, rig->w, sizeof(double) * (size_t)npairs);
	int rc = rt_solver_init(&s->ssolver, np, s->ws, err);
	if (!rc && r->opt.precondition) {
		rc = rt_solver_precondition(&s->ssolver, 1, r->opt.temporal, err);
		s->ssolver.pre_tol = RT_DIST_PRECOND_TOL;
	}
	if (rc)
		return rc;
	for (int u = 0; u < np; u++)
		for (int v = u + 1; v < np; v++) {
			int k = rt_pair_index(np, u, v);
			s->pu[k] = (unsigned short)u;
			s->pv[k] = (unsigned short)v;
			if (rig->path_pts[k] == 2)
				s->kind[k] = 1;
			else if (rig->path_pts[k] == 3) {
				s->kind[k] = 2;
				s->rest[k] = rt_v3dist(s->rest_pts[u], s->rest_pts[v]);
			}
		}
	return 0;
}

void rt_dist_state_free(rt_retargeter *r)
{
	rt_dist_state *s = r->dist;
	if (!s)
		return;
	free(s->meas);
	free(s->conf);
	free(s->t_meas);
	free(s->kind);
	free(s->pu);
	free(s->pv);
	free(s->rest);
	free(s->ar);
	free(s->ac);
	free(s->at);
	free(s->room);
	free(s->room_ok);
	free(s->rest_pts);
	free(s->fitw);
	free(s->ref);
	free(s->x_cold);
	rt_solver_free(&s->ssolver);
	free(s->ds);
	free(s->y_prev);
	free(s->ws);
	free(s->deg);
	free(s->mds_pt);
	free(s->mB);
	free(s->mV);
	free(s->mX);
	free(s->trk);
	free(s->ytrk);
	free(s->yraw);
	free(s->rob);
	free(s->cut);
	free(s->yrawprev);
	free(s->yfprev);
	free(s->atrk);
	free(s->fresh);
	free(s->afresh);
	free(s->scr);
	free(s);
	r->dist = NULL;
}

void rt_dist_state_reset(rt_retargeter *r)
{
	rt_dist_state *s = r->dist;
	if (!s)
		return;
	memset(s->conf, 0, sizeof(double) * (size_t)s->npairs);
	memset(s->t_meas, 0, sizeof(int64_t) * (size_t)s->npairs);
	memset(s->ac, 0, sizeof(double) * (size_t)s->np * RT_MAX_ANCHORS);
	memset(s->at, 0, sizeof(int64_t) * (size_t)s->np * RT_MAX_ANCHORS);
	memset(s->room_ok, 0, (size_t)s->np);
	filter_reset(s);
}

int rt_retargeter_set_anchors(rt_retargeter *r, int n, const double (*pos)[3], rt_err *err)
{
	rt_dist_state *s = r->dist;
	if (n < 0 || n > RT_MAX_ANCHORS || (n > 0 && !pos))
		return rt_err_set(err, RT_ERR_INVALID, "%d anchors: at most %d", n, RT_MAX_ANCHORS);
	for (int k = 0; k < n; k++)
		for (int i = 0; i < 3; i++)
			if (!isfinite(pos[k][i]))
				return rt_err_set(err, RT_ERR_INVALID,
						  "anchor %d: coordinate %d is not finite", k, i);
	for (int k = 0; k < n; k++)
		rt_v3copy(s->anchor[k], pos[k]);
	if (n != s->nanchors) {
		memset(s->ac, 0, sizeof(double) * (size_t)s->np * RT_MAX_ANCHORS);
		memset(s->at, 0, sizeof(int64_t) * (size_t)s->np * RT_MAX_ANCHORS);
		memset(s->room_ok, 0, (size_t)s->np);
	}
	s->nanchors = n;
	return 0;
}

int rt_retargeter_set_frame_time(rt_retargeter *r, double seconds, rt_err *err)
{
	if (!(seconds >= 0) || !isfinite(seconds))
		return rt_err_set(err, RT_ERR_INVALID, "frame time %g: not a finite value >= 0",
				  seconds);
	r->dist->frame_time = seconds;
	return 0;
}

void rt_retargeter_set_frame_index(rt_retargeter *r, int64_t index)
{
	r->dist->idx_next = index;
	r->dist->idx_set = 1;
}

/* ------------------------------------------------------------- updates */

int rt_retarget_dist_update(rt_retargeter *r, const rt_dist_meas *m, int n, int64_t t_ns,
			    rt_err *err)
{
	rt_dist_state *s = r->dist;
	const int nj = r->rig->src.njoints;
	if (n < 0 || (n > 0 && !m))
		return rt_err_set(err, RT_ERR_INVALID, "invalid measurement count %d", n);
	for (int i = 0; i < n; i++) {
		const rt_dist_meas *e = &m[i];
		if (e->a < 0 || e->a >= nj)
			return rt_err_set(err, RT_ERR_INVALID,
					  "measurement %d: node %d is not a joint of the wearer (%d joints)",
					  i, e->a, nj);
		if (RT_IS_ANCHOR_NODE(e->b)) {
			if (RT_ANCHOR_INDEX(e->b) >= s->nanchors)
				return rt_err_set(err, RT_ERR_INVALID,
						  "measurement %d: anchor %d is not configured (%d anchors)",
						  i, RT_ANCHOR_INDEX(e->b), s->nanchors);
		} else if (e->b < 0 || e->b >= nj) {
			return rt_err_set(err, RT_ERR_INVALID,
					  "measurement %d: node %d is not a joint of the wearer (%d joints) nor an anchor",
					  i, e->b, nj);
		} else if (e->a == e->b) {
			return rt_err_set(err, RT_ERR_INVALID,
					  "measurement %d: a distance from joint %d to itself", i, e->a);
		}
		if (!isfinite(e->d) || e->d < 0)
			return rt_err_set(err, RT_ERR_INVALID,
					  "measurement %d (%d-%d): distance %g is not a finite value >= 0",
					  i, e->a, e->b, e->d);
		if (!(e->conf >= 0 && e->conf <= 1))
			return rt_err_set(err, RT_ERR_INVALID,
					  "measurement %d (%d-%d): confidence %g is not in [0, 1]", i,
					  e->a, e->b, e->conf);
	}
	const int64_t th = hold_clock(r, t_ns);
	for (int i = 0; i < n; i++) {
		const rt_dist_meas *e = &m[i];
		if (e->conf <= 0)
			continue;
		int u = s->src_pt[e->a];
		if (u < 0)
			continue;
		if (RT_IS_ANCHOR_NODE(e->b)) {
			int k = u * RT_MAX_ANCHORS + RT_ANCHOR_INDEX(e->b);
			s->ar[k] = e->d;
			s->ac[k] = e->conf;
			s->at[k] = th;
			s->afresh[k] = 1;
			continue;
		}
		int v = s->src_pt[e->b];
		if (v < 0 || v == u)
			continue; /* joints merged into one point */
		int k = u < v ? rt_pair_index(s->np, u, v) : rt_pair_index(s->np, v, u);
		if (s->kind[k] == 1)
			continue; /* a bone: the skeleton knows it better */
		s->meas[k] = e->d;
		s->conf[k] = e->conf;
		s->t_meas[k] = th;
		s->fresh[k] = 1;
	}
	return 0;
}

/* ---------------------------------------------------------------- solve */

/* The hold time; with a frame time, half a frame more: a pair missing
 * for hold_ms exactly (12 frames at 120 Hz for 100 ms) is then held
 * whatever the jitter of the times it is stamped with (a daemon's
 * receive times), not dropped on one transport and kept on another. */
static int64_t hold_ns(const rt_retargeter *r)
{
	double ft = r->dist->frame_time;
	return (int64_t)(r->opt.hold_ms * 1e6 + (ft > 0 ? 0.5 * ft * 1e9 : 0));
}

/* Frames from the last solve to the one about to be solved: 1, or with
 * frame indices given (rt_retargeter_set_frame_index) their difference,
 * so that frames never solved (lost, or replaced by a newer one before
 * their solve: a daemon's overrun) are steps of the temporal model without
 * a measurement and the filters run on the frames' time, not the solves'.
 * At most the hold in frames and one more: past it every measurement has
 * dropped out (the wearer's pose track is then predicted no further). */
static int frame_gap(const rt_retargeter *r)
{
	const rt_dist_state *s = r->dist;
	double ft = s->frame_time;
	if (r->frames == 0 || !(ft > 0) || !s->idx_set)
		return 1;
	int64_t d = s->idx_next - s->idx_last;
	int64_t gmax = (int64_t)(r->opt.hold_ms * 1e-3 / ft) + 2;
	return d < 1 ? 1 : d > gmax ? (int)gmax : (int)d;
}

/* The frame about to be solved on the frame clock: 0 first, then the last
 * solve's and frame_gap. */
static int64_t frame_clock(const rt_retargeter *r)
{
	return r->frames == 0 ? 0 : r->dist->fclock + frame_gap(r);
}

/* The clock measurements are held by: with a frame time, the frames
 * solved (the frame about to be solved, times the frame time), so that a
 * pair is held for the same frames whatever the times it came with (a
 * daemon's receive times jitter under load, and a burst of dropouts
 * longer than the hold time made a daemon drop a pair a frame earlier or
 * later than the same measurements in-process: measured 15 mm apart on
 * a loaded machine with the UWB model); without one, the times given. */
static int64_t hold_clock(const rt_retargeter *r, int64_t t_ns)
{
	double ft = r->dist->frame_time;
	return ft > 0 ? (int64_t)llround((double)frame_clock(r) * ft * 1e9) : t_ns;
}

static inline int live(int64_t t, double c, int64_t now, int64_t hold)
{
	return c > 0 && now - t <= hold;
}

static double contact(double w, double d, double tau, double cg)
{
	if (cg > 0 && tau > 0) {
		double nd = d / tau / CONTACT_WIDTH;
		if (nd < 6)
			w *= 1 + cg * exp(-nd * nd);
	}
	return w;
}

/* ------------------------------------------------------ temporal model
 *
 * Every measured distance (body pairs and anchor ranges alike) is tracked
 * by a constant-velocity Kalman filter (rt_track.h) stepped once per
 * solve: updated with the measurement that arrived since the last solve,
 * or only predicted when none did (a dropout), and dropped once its hold
 * time is over. Both solves see the filtered values. The measurement
 * noise is estimated from the data: the second difference of a pair's
 * raw measurements over three consecutive frames is 6 sigma^2 of noise
 * plus the motion's own acceleration, so the lower quartile of its
 * magnitude over all pairs (the still ones: torso pairs) gives sigma,
 * and the median of the last RT_DIST_NOISE_N frames' figures the
 * estimate. A confidence c scales R by 1/c. */

static void filter_reset(rt_dist_state *s)
{
	for (int k = 0; k < s->npairs; k++) {
		s->trk[k].on = 0;
		s->trk[k].nz = 0;
		s->fresh[k] = 0;
	}
	for (int k = 0; k < s->np * RT_MAX_ANCHORS; k++) {
		s->atrk[k].on = 0;
		s->atrk[k].nz = 0;
		s->afresh[k] = 0;
	}
	memset(&s->ne, 0, sizeof s->ne);
	memset(&s->ane, 0, sizeof s->ane);
	memset(&s->yne, 0, sizeof s->yne);
	for (int k = 0; k < s->npairs; k++)
		s->rob[k] = 1;
	for (int k = 0; k < s->np * 3; k++) {
		s->ytrk[k].on = 0;
		s->ytrk[k].nz = 0;
	}

	s->t_solve = 0;
	s->dt_nom = 0;
	s->ndt = 0;
	s->fclock = 0;
	s->idx_last = 0;
	s->idx_set = 0;
	s->gap = 1;
}

/* |z - 2 z1 + z2| / (0.3186 sqrt 6): the lower quartile of |N(0, 1)| is
 * 0.3186 */
#define RT_DIST_Q25 (0.31864 * 2.44949)

static void noise_update(rt_noise_est *ne, double *scr, int n)
{
	if (n < 8)
		return;
	double q = rt_track_select(scr, n, n / 4) / RT_DIST_Q25;
	ne->ring[ne->n % RT_DIST_NOISE_N] = q * q;
	ne->n++;
	/* the median of the last RT_DIST_NOISE_N frames' figures: a cut or
	 * a jump spoils the two frames whose second differences span it,
	 * not the estimate */
	int m = ne->n < RT_DIST_NOISE_N ? ne->n : RT_DIST_NOISE_N;
	double tmp[RT_DIST_NOISE_N];
	memcpy(tmp, ne->ring, sizeof(double) * (size_t)m);
	ne->sig2 = rt_track_select(tmp, m, m / 2);
}

/* One step of one track over gap frames of dt; collects the raw second
 * difference into scr. A fresh measurement was taken age frames before
 * the frame solved (0 but in a frame never solved: a daemon's overrun):
 * the track is predicted to that frame, updated, and predicted on; the
 * frames between are steps without a measurement. One of a frame after it
 * (age < 0: a newer frame's part came before this frame's solve) is taken
 * as this frame's (held back for its own frame instead, this frame
 * predicted: 8.4 mm against 2.2-2.8 in test_dist_wire's lossy stream).
 * Second differences only of measurements of consecutive frames. */
static int track_one(rt_track *t, unsigned char *fresh, int is_live, double z, double conf,
		     double sig2, double floor2, double dt, int gap, int age, double q, double v2,
		     double *scr, int *nscr)
{
	int cut = 0;
	if (!is_live) {
		t->on = 0;
		t->nz = 0;
		*fresh = 0;
		return 0;
	}
	double R = fmax(sig2, floor2) / (conf > 1e-6 ? conf : 1e-6);
	if (*fresh) {
		age = age < 0 ? 0 : age >= gap ? gap - 1 : age;
		if (gap != 1 || age != 0)
			t->nz = 0;
		if (t->nz >= 2)
			scr[(*nscr)++] = fabs(z - 2 * t->z1 + t->z2);
		t->z2 = t->z1;
		t->z1 = z;
		t->nz++;
		if (!t->on) {
			rt_track_start(t, z, R, v2);
			if (age > 0)
				rt_track_step(t, age * dt, q, 0, 0, R);
		} else {
			if (gap - age > 1)
				rt_track_step(t, (gap - age - 1) * dt, q, 0, 0, R);
			cut = rt_track_step(t, dt, q, 1, z, R) > RT_DIST_CUT ? 1 : -1;
			if (age > 0)
				rt_track_step(t, age * dt, q, 0, 0, R);
		}
	} else {
		t->nz = 0;
		if (t->on)
			rt_track_step(t, gap * dt, q, 0, 0, R);
	}
	*fresh = 0;
	return cut;
}

/* How many frames before now a measurement stamped t (the hold clock) was
 * taken: 0 without a frame time. */
static int meas_age(const rt_dist_state *s, int64_t now, int64_t t)
{
	if (!(s->frame_time > 0))
		return 0;
	double a = (double)(now - t) * 1e-9 / s->frame_time;
	return a > 1e6 ? 1000000 : a < -1e6 ? -1000000 : (int)lround(a);
}

/* A cut: most of the tracks updated this frame were surprised by more
 * than RT_DIST_CUT (sigma^2 units) at once. Not a fast move (a limb) but
 * the whole body elsewhere (a jump in a take, CMU's T-pose reference
 * frame, a restarted sender): their rates are meaningless, they start
 * again at their measurements. */
static void restart_cut(rt_track *t, int n, const int *surprised, int nsurprised, int nupdated,
			double sig2, double floor2, double v2)
{
	if (nupdated < 8 || 2 * nsurprised <= nupdated)
		return;
	for (int k = 0; k < n; k++)
		if (surprised[k])
			rt_track_start(&t[k], t[k].z1, fmax(sig2, floor2), v2);
}

static void filter_step(rt_retargeter *r, int64_t now)
{
	rt_dist_state *s = r->dist;
	const int64_t hold = hold_ns(r);
	double dt = 0;
	if (s->t_solve && now > s->t_solve) {
		/* one step of the usual interval: the median of the last
		 * RT_DIST_NOISE_N intervals, rounded to 2% steps, so that
		 * receive-time jitter (a daemon's) changes nothing: a stream
		 * gives the same poses whatever the transport and the load.
		 * (Counting the frames a gap lost made a daemon's poses depend
		 * on its scheduling: measured 11 mm between a local device and
		 * the same frames over UDP.) */
		double raw = (double)(now - s->t_solve) * 1e-9;
		s->dt_ring[s->ndt % RT_DIST_NOISE_N] = raw;
		s->ndt++;
		int m = s->ndt < RT_DIST_NOISE_N ? (int)s->ndt : RT_DIST_NOISE_N;
		double tmp[RT_DIST_NOISE_N];
		memcpy(tmp, s->dt_ring, sizeof(double) * (size_t)m);
		double med = rt_track_select(tmp, m, m / 2);
		s->dt_nom = exp(0.02 * round(log(med) / 0.02));
		dt = s->dt_nom;
	}
	s->t_solve = now;
	if (s->frame_time > 0)
		dt = s->dt_nom = s->frame_time;
	const double floor2 = 1e-12 * s->v2;
	int n = 0;
	int nup = 0, nsur = 0;
	for (int k = 0; k < s->npairs; k++) {
		s->cut[k] = 0;
		if (s->kind[k] == 1)
			continue;
		int c = track_one(&s->trk[k], &s->fresh[k], live(s->t_meas[k], s->conf[k], now, hold),
				  s->meas[k], s->conf[k], s->ne.sig2, floor2, dt, s->gap,
				  meas_age(s, now, s->t_meas[k]), s->q, s->v2, s->scr, &n);
		nup += c != 0;
		nsur += c > 0;
		s->cut[k] = c > 0;
	}
	restart_cut(s->trk, s->npairs, s->cut, nsur, nup, s->ne.sig2, floor2, s->v2);
	noise_update(&s->ne, s->scr, n);
	if (s->nanchors) {
		n = 0;
		for (int q = 0; q < s->np; q++)
			for (int a = 0; a < s->nanchors; a++) {
				int k = q * RT_MAX_ANCHORS + a;
				track_one(&s->atrk[k], &s->afresh[k], live(s->at[k], s->ac[k], now, hold),
					  s->ar[k], s->ac[k], s->ane.sig2, floor2, dt, s->gap,
					  meas_age(s, now, s->at[k]), s->q, s->v2, s->scr, &n);
			}
		noise_update(&s->ane, s->scr, n);
	}
}

/* The wearer's pose r->p through the per-point tracks. */
static void pose_filter(rt_retargeter *r, int64_t now)
{
	rt_dist_state *s = r->dist;
	(void)now;
	const double dt = s->dt_nom > 0 ? s->dt_nom : 0;
	const double floor2 = 1e-12 * s->v2;
	int n = 0;
	double (*y)[3] = r->p;
	int nup = 0, nsur = 0;
	for (int q = 0; q < s->np; q++)
		for (int i = 0; i < 3; i++) {
			unsigned char fr = 1;
			int c = track_one(&s->ytrk[q * 3 + i], &fr, 1, y[q][i], 1, s->yne.sig2, floor2,
					  dt, s->gap, 0, s->yq, s->v2, s->scr, &n);
			nup += c != 0;
			nsur += c > 0;
			s->cut[q * 3 + i] = c > 0;
		}
	restart_cut(s->ytrk, s->np * 3, s->cut, nsur, nup, s->yne.sig2, floor2, s->v2);
	for (int q = 0; q < s->np; q++)
		for (int i = 0; i < 3; i++)
			y[q][i] = s->ytrk[q * 3 + i].x;
	noise_update(&s->yne, s->scr, n);
}

/* A measured distance longer than the solved pose says by more than the
 * noise is a path around the body (UWB: the body blocks the line of
 * sight, the pulse goes around it) or a reflection: never shorter. Its
 * next frame's weight is cut by the Cauchy factor of that excess in units
 * of RT_DIST_ROBUST sigma. Measured on the UWB model (Bandai walk, mean
 * joint error): 5.2 cm without, see README with. */
#define RT_DIST_ROBUST 3.0
static void robust_update(rt_retargeter *r)
{
	rt_dist_state *s = r->dist;
	/* sigma at least 1e-3 L (2 mm on a body): without noise the excess
	 * is the solve's own residual, not a path around the body (measured
	 * at 0 mm on the Bandai walk, 1.8 cm with no floor, against 1.1 at
	 * 2 mm noise) */
	const double sig = sqrt(fmax(s->ne.sig2, 1e-6 * s->v2)) * RT_DIST_ROBUST;
	for (int k = 0; k < s->npairs; k++) {
		if (s->kind[k] == 1 || !s->trk[k].on) {
			s->rob[k] = 1;
			continue;
		}
		double e = s->trk[k].x - rt_v3dist(r->p[s->pu[k]], r->p[s->pv[k]]);
		double x = e > 0 ? e / sig : 0;
		s->rob[k] = 1 / (1 + x * x);
	}
}

/* The wearer's problem of this frame: the measured distances as they are,
 * the wearer's bones, the rest-pose prior. Counts each point's live
 * measurements (s->deg). Returns the live pairs. */
static int build_source(rt_retargeter *r, int64_t now)
{
	const rt_rig *rig = r->rig;
	rt_dist_state *s = r->dist;
	const int64_t hold = hold_ns(r);
	int nlive = 0;
	memset(s->deg, 0, sizeof(int) * (size_t)rig->np);
	for (int k = 0; k < rig->npairs; k++) {
		double w = 0, d = 0;
		if (s->kind[k] == 1) {
			d = rig->tau_src[k];
			w = rig->w[k];
		} else if (live(s->t_meas[k], s->conf[k], now, hold)) {
			d = s->trk[k].x;
			w = contact(rig->w[k] * s->conf[k] * s->rob[k], d, rig->tau_src[k],
				    r->opt.contact_gain);
			nlive++;
			s->deg[s->pu[k]]++;
			s->deg[s->pv[k]]++;
		} else if (s->kind[k] == 2) {
			d = s->rest[k];
			w = RT_DIST_PRIOR * rig->w[k];
		}
		s->ds[k] = d;
		s->ws[k] = w;
	}
	rt_solver_set_weights(&s->ssolver, s->ws);
	return nlive;
}

/* The target's problem: a position stream's, with the wearer's filtered
 * pose r->p as the source points (eqs. 1-4 on all pairs, the contact
 * factor). Measured (default suit, 5 mm, 10% dropout, mean joint error
 * after a rigid fit): against eq. 4 on the measured pairs with the weak
 * prior elsewhere, 1.13 -> 0.81 cm on CMU 13_29, 1.26 -> 1.06 on the
 * Bandai walk, 1.35 -> 0.81 on 131_01: the wearer's pose is the
 * least-squares fit of all the measurements and of the body, better than
 * any one of them, and the problem then has no pair without a weight. */
static void build_target(rt_retargeter *r)
{
	const rt_rig *rig = r->rig;
	rt_rig_target_distances(rig, (const double(*)[3])r->p, r->d);
	for (int k = 0; k < rig->npairs; k++)
		r->wf[k] = rig->path_pts[k] >= 3 ? contact(rig->w[k], r->d[k], rig->tau_tgt[k],
							   r->opt.contact_gain)
						 : rig->w[k];
	rt_solver_set_weights(&r->solver, r->wf);
}

/* Weighted rigid fit of x onto ref (points with weight w > 0; w NULL: all
 * 1): x <- R (x - cx) + t, R a proper rotation, unless the mirror image of
 * x fits clearly better (then x is mirrored first and 1 is returned). With
 * root non-NULL the root point lands on it, otherwise the weighted
 * centroids coincide. */
static int fit_to(int n, double (*x)[3], const double (*ref)[3], const double *w,
		  const double *root, int mirror)
{
	double cx[3] = {0, 0, 0}, cr[3] = {0, 0, 0}, sw = 0;
	for (int i = 0; i < n; i++) {
		double wi = w ? w[i] : 1;
		rt_v3axpy(cx, cx, wi, x[i]);
		rt_v3axpy(cr, cr, wi, ref[i]);
		sw += wi;
	}
	if (!(sw > 0))
		return 0;
	rt_v3scale(cx, cx, 1 / sw);
	rt_v3scale(cr, cr, 1 / sw);
	double a[RT_MAX_POINTS][3], m[RT_MAX_POINTS][3], b[RT_MAX_POINTS][3];
	for (int i = 0; i < n; i++) {
		rt_v3sub(a[i], x[i], cx);
		rt_v3sub(b[i], ref[i], cr);
		rt_v3set(m[i], -a[i][0], a[i][1], a[i][2]);
	}
	double q[4], qm[4];
	rt_best_rotation(n, (const double(*)[3])a, (const double(*)[3])b, w, q);
	rt_best_rotation(n, (const double(*)[3])m, (const double(*)[3])b, w, qm);
	double e = 0, em = 0;
	for (int i = 0; i < n; i++) {
		double wi = w ? w[i] : 1, v[3];
		rt_qrot(v, q, a[i]);
		rt_v3sub(v, v, b[i]);
		e += wi * rt_v3dot(v, v);
		rt_qrot(v, qm, m[i]);
		rt_v3sub(v, v, b[i]);
		em += wi * rt_v3dot(v, v);
	}
	int flipped = mirror && em < 0.5 * e;
	if (flipped) {
		memcpy(a, m, sizeof(double[3]) * (size_t)n);
		rt_qcopy(q, qm);
	}
	double shift[3];
	if (root) {
		double r0[3];
		rt_qrot(r0, q, a[0]);
		rt_v3sub(shift, root, r0);
	} else {
		rt_v3copy(shift, cr);
	}
	for (int i = 0; i < n; i++) {
		rt_qrot(x[i], q, a[i]);
		rt_v3add(x[i], x[i], shift);
	}
	return flipped;
}

/* Solve the 3x3 system N y = b (Cramer); 1 if N is singular. */
static int rt_solve3(const double N[9], const double b[3], double y[3])
{
	double c0 = N[4] * N[8] - N[5] * N[7], c1 = N[5] * N[6] - N[3] * N[8],
	       c2 = N[3] * N[7] - N[4] * N[6];
	double det = N[0] * c0 + N[1] * c1 + N[2] * c2;
	double scale = fabs(N[0]) + fabs(N[4]) + fabs(N[8]);
	if (!(fabs(det) > 1e-14 * scale * scale * scale))
		return 1;
	double inv = 1 / det;
	y[0] = (b[0] * c0 + N[1] * (b[2] * N[5] - b[1] * N[8]) + N[2] * (b[1] * N[7] - b[2] * N[4])) * inv;
	y[1] = (N[0] * (b[1] * N[8] - b[2] * N[5]) + b[0] * c1 + N[2] * (b[2] * N[3] - b[1] * N[6])) * inv;
	y[2] = (N[0] * (b[2] * N[4] - b[1] * N[7]) + N[1] * (b[1] * N[6] - b[2] * N[3]) + b[0] * c2) * inv;
	return 0;
}

/* Multilaterate every point with at least 4 live anchor ranges (3 once it
 * has an estimate to start from): Gauss-Newton on
 * sum_k c_k (|y - A_k| - r_k)^2 from the previous estimate, or from the
 * linear least-squares solution of the range differences. Returns the
 * number of points placed. */
static int multilaterate(rt_dist_state *s, int64_t now, int64_t hold)
{
	int placed = 0;
	for (int q = 0; q < s->np; q++) {
		const double *cc = &s->ac[q * RT_MAX_ANCHORS];
		double rr[RT_MAX_ANCHORS];
		for (int k = 0; k < s->nanchors; k++) {
			const rt_track *t = &s->atrk[q * RT_MAX_ANCHORS + k];
			rr[k] = t->on ? t->x : s->ar[q * RT_MAX_ANCHORS + k];
		}
		const int64_t *tt = &s->at[q * RT_MAX_ANCHORS];
		int idx[RT_MAX_ANCHORS], m = 0;
		for (int k = 0; k < s->nanchors; k++)
			if (live(tt[k], cc[k], now, hold))
				idx[m++] = k;
		if (m < 3 || (m < 4 && !s->room_ok[q])) {
			s->room_ok[q] = 0;
			continue;
		}
		double y[3];
		if (s->room_ok[q]) {
			rt_v3copy(y, s->room[q]);
		} else {
			/* |y - A_k|^2 - |y - A_0|^2 = r_k^2 - r_0^2 is linear in
			 * y: 2 (A_0 - A_k) . y = r_k^2 - r_0^2 - |A_k|^2 + |A_0|^2 */
			double N[9] = {0}, rhs[3] = {0};
			const double *A0 = s->anchor[idx[0]];
			for (int i = 1; i < m; i++) {
				const double *Ak = s->anchor[idx[i]];
				double row[3], c;
				for (int j = 0; j < 3; j++)
					row[j] = 2 * (A0[j] - Ak[j]);
				c = rr[idx[i]] * rr[idx[i]] - rr[idx[0]] * rr[idx[0]] -
				    rt_v3dot(Ak, Ak) + rt_v3dot(A0, A0);
				for (int a = 0; a < 3; a++) {
					rhs[a] += row[a] * c;
					for (int b = 0; b < 3; b++)
						N[3 * a + b] += row[a] * row[b];
				}
			}
			if (rt_solve3(N, rhs, y)) {
				s->room_ok[q] = 0;
				continue;
			}
		}
		for (int it = 0; it < RT_DIST_GN; it++) {
			double N[9] = {0}, g[3] = {0}, dy[3];
			for (int i = 0; i < m; i++) {
				int k = idx[i];
				double v[3];
				rt_v3sub(v, y, s->anchor[k]);
				double l = rt_v3norm(v);
				if (l <= 1e-12)
					continue;
				rt_v3scale(v, v, 1 / l); /* the Jacobian row */
				double res = l - rr[k], c = cc[k];
				for (int a = 0; a < 3; a++) {
					g[a] -= c * v[a] * res;
					for (int b = 0; b < 3; b++)
						N[3 * a + b] += c * v[a] * v[b];
				}
			}
			/* a touch of damping keeps a near-degenerate geometry
			 * (3 anchors, a node on their plane) finite */
			double tr = N[0] + N[4] + N[8];
			for (int a = 0; a < 3; a++)
				N[4 * a] += 1e-9 * tr + 1e-300;
			if (rt_solve3(N, g, dy))
				break;
			rt_v3add(y, y, dy);
		}
		if (isfinite(y[0]) && isfinite(y[1]) && isfinite(y[2])) {
			rt_v3copy(s->room[q], y);
			s->room_ok[q] = 1;
			placed++;
		} else {
			s->room_ok[q] = 0;
		}
	}
	return placed;
}



/* ------------------------------------------------------------ chirality
 *
 * Distances cannot tell a pose from its mirror image, and a pose that
 * passes through a (nearly) planar configuration — CMU's T-pose, arms and
 * legs spread in a jumping jack — can come out of it either way round: the
 * body then faces backwards with its knees bent forwards. Anatomy decides:
 * in the pelvis frame (lateral: one hip to the other; up: root to the
 * spine) the feet point forwards and the knees bend forwards, so the
 * triple products det[lateral, up, foot] and det[lateral, up, knee bend]
 * have one sign for a body and the other for its mirror image. The target's
 * rest pose gives the sign (its feet point forwards; its knees are
 * straight and do not count there). Which points are legs, hips, knees and
 * spine comes from the rig: the legs end in the two lowest leaves of the
 * rest pose, the spine in the highest. */

static double triple(const double a[3], const double b[3], const double c[3])
{
	double n[3];
	rt_v3cross(n, a, b);
	return rt_v3dot(n, c);
}

/* perpendicular offset of b from the line a-c */
static void bend_vec(const double a[3], const double b[3], const double c[3], double e[3])
{
	double ac[3], ab[3];
	rt_v3sub(ac, c, a);
	rt_v3sub(ab, b, a);
	double l2 = rt_v3dot(ac, ac);
	if (l2 <= 0) {
		rt_v3set(e, 0, 0, 0);
		return;
	}
	rt_v3axpy(e, ab, -rt_v3dot(ab, ac) / l2, ac);
}

/* The anatomical chirality of x: > 0 the rest pose's way round, < 0 its
 * mirror image, about 0 when the pose cannot tell (legs straight, feet
 * along the spine...). Scaled to about +-1 for a clear pose. */
static double chirality(const rt_dist_state *s, const double (*x)[3])
{
	if (!s->chiral_ok)
		return 0;
	double lat[3], up[3] = {0, 0, 0}, c = 0, norm = 0;
	rt_v3sub(lat, x[s->hip[0]], x[s->hip[1]]);
	for (int i = 0; i < s->nspine; i++) {
		double v[3];
		rt_v3sub(v, x[s->spine[i]], x[0]);
		rt_v3add(up, up, v);
	}
	double nl = rt_v3norm(lat), nu = rt_v3norm(up);
	if (nl <= 0 || nu <= 0)
		return 0;
	for (int l = 0; l < 2; l++) {
		double f[3], e[3];
		rt_v3sub(f, x[s->leaf[l]], x[s->ankle[l]]);
		c += triple(lat, up, f);
		norm += rt_v3norm(f);
		if (s->knee[l] >= 0) {
			/* a knee counts once clearly bent: a straight one may be
			 * a little hyperextended */
			bend_vec(x[s->hip[l]], x[s->knee[l]], x[s->ankle[l]], e);
			double th = rt_v3dist(x[s->hip[l]], x[s->knee[l]]);
			if (rt_v3norm(e) > 0.2 * th)
				c += triple(lat, up, e);
		}
	}
	return norm > 0 ? s->chiral_sign * c / (nl * nu * norm) : 0;
}

/* +1 if a joint name says left, -1 right, 0 neither: "Left..."/"Right...",
 * "..._L"/"..._R", ".L"/".R", and a lone "L"/"l" or "R"/"r" before a
 * capital ("LHipJoint", "lThigh"). */
static int name_side(const char *n)
{
	size_t len = strlen(n);
	if (strncasecmp(n, "left", 4) == 0 || strstr(n, "Left") || strstr(n, "_left"))
		return 1;
	if (strncasecmp(n, "right", 5) == 0 || strstr(n, "Right") || strstr(n, "_right"))
		return -1;
	if (len >= 2 && (n[len - 2] == '_' || n[len - 2] == '.')) {
		if (n[len - 1] == 'L' || n[len - 1] == 'l')
			return 1;
		if (n[len - 1] == 'R' || n[len - 1] == 'r')
			return -1;
	}
	if (len >= 2 && n[1] >= 'A' && n[1] <= 'Z') {
		if (n[0] == 'L' || n[0] == 'l')
			return 1;
		if (n[0] == 'R' || n[0] == 'r')
			return -1;
	}
	return 0;
}

/* Find the legs (the root's unbranched child chains), their hips, knees
 * (the middle of the chain's hinge with the longest bones), ankles and
 * feet, which leg is the left one (by name), and the chest (the
 * shallowest branching point above the root). Without all of them the
 * chirality test is off. */
static void chiral_setup(const rt_rig *rig, rt_dist_state *s)
{
	const int np = rig->np;
	s->chiral_ok = 0;
	int legs[2], nlegs = 0, chest = -1;
	for (int c = 1; c < np; c++) {
		if (rig->pt_parent[c] != 0)
			continue;
		/* an unbranched chain of at least 4 points? */
		int q = c, len = 1, branched = 0;
		while (rig->pt_nchild[q] > 0) {
			if (rig->pt_nchild[q] > 1) {
				branched = 1;
				break;
			}
			int next = -1;
			for (int t = q + 1; t < np; t++)
				if (rig->pt_parent[t] == q) {
					next = t;
					break;
				}
			q = next;
			len++;
		}
		if (!branched && len >= 4 && nlegs < 2)
			legs[nlegs++] = c;
	}
	if (nlegs != 2)
		return;
	int depth_best = 1 << 30;
	for (int q = 1; q < np; q++) {
		if (rig->pt_nchild[q] < 2)
			continue;
		int d = 0;
		for (int t = q; t > 0; t = rig->pt_parent[t])
			d++;
		if (d < depth_best) {
			depth_best = d;
			chest = q;
		}
	}
	if (chest < 0)
		return;
	int side[2];
	for (int l = 0; l < 2; l++) {
		/* the chain's hinges: (a, b, c) with a, b, c on the chain */
		double best = 0;
		s->knee[l] = -1;
		for (int h = 0; h < rig->nhinges; h++) {
			int a = rig->hinge[h][0], b = rig->hinge[h][1], c = rig->hinge[h][2];
			int top = a;
			while (top > 0 && rig->pt_parent[top] != 0)
				top = rig->pt_parent[top];
			if (top != legs[l])
				continue;
			double m = fmin(rig->pt_len_tgt[b], rig->pt_len_tgt[c]);
			if (m > best) {
				best = m;
				s->hip[l] = a;
				s->knee[l] = b;
				s->ankle[l] = c;
			}
		}
		if (s->knee[l] < 0)
			return;
		/* the foot: the ankle's child (a toe, or the End Site) */
		s->leaf[l] = -1;
		for (int t = s->ankle[l] + 1; t < np; t++)
			if (rig->pt_parent[t] == s->ankle[l]) {
				s->leaf[l] = t;
				break;
			}
		if (s->leaf[l] < 0)
			return;
		int j = rig->pt_joint[legs[l]];
		side[l] = name_side(rig->tgt.joints[j].name);
		if (!side[l])
			side[l] = name_side(rig->tgt.joints[rig->pt_joint[s->hip[l]]].name);
	}
	if (side[0] == 0 || side[0] != -side[1])
		return;
	if (side[0] < 0) { /* leg 0 is the left one */
		int t;
#define SWAP(f) (t = s->f[0], s->f[0] = s->f[1], s->f[1] = t)
		SWAP(hip);
		SWAP(knee);
		SWAP(ankle);
		SWAP(leaf);
#undef SWAP
	}
	s->nspine = 1;
	s->spine[0] = chest;
	/* facing +Z with +Y up, a body's left is +X (right-handed axes, as
	 * BVH files are): det[left - right, up, forward] > 0 */
	s->chiral_sign = 1;
	s->chiral_ok = 1;
}

static void mirror_pts(int n, double (*x)[3])
{
	for (int i = 0; i < n; i++)
		x[i][0] = -x[i][0];
}

/* --------------------------------------------------------- the MDS start
 *
 * A warm start only finds the nearest minimum, and a body's distance
 * problem has wrong ones: a limb swung through the torso, an arm folded
 * the other way round after a jump. Classical MDS (Torgerson) has no
 * local minima: the points the suit senses measure (nearly) every pair
 * between them, so their double-centred squared target EDM
 * B = -1/2 J D^2 J gives their configuration, up to a rigid motion and a
 * mirror image, from its top three eigenvectors. The rest of the points
 * (fingers, mid-spine: not sensed) are hung on it with the reference
 * pose's local offsets, and the solver takes it from there. */

/* Cyclic Jacobi: eigen-decomposition of the symmetric m x m matrix A
 * (destroyed: its diagonal ends up holding the eigenvalues), eigenvectors
 * in the columns of V. */
static void jacobi(int m, double *A, double *V)
{
	for (int i = 0; i < m; i++)
		for (int j = 0; j < m; j++)
			V[i * m + j] = i == j;
	for (int sweep = 0; sweep < RT_DIST_JACOBI; sweep++) {
		double off = 0, tot = 0;
		for (int i = 0; i < m; i++)
			for (int j = 0; j < m; j++) {
				double a = A[i * m + j] * A[i * m + j];
				tot += a;
				if (i != j)
					off += a;
			}
		if (off <= 1e-22 * tot)
			break;
		for (int p = 0; p < m - 1; p++)
			for (int q = p + 1; q < m; q++) {
				double apq = A[p * m + q];
				if (fabs(apq) <= 1e-300)
					continue;
				double theta = (A[q * m + q] - A[p * m + p]) / (2 * apq);
				double t = (theta >= 0 ? 1 : -1) / (fabs(theta) + sqrt(theta * theta + 1));
				double c = 1 / sqrt(t * t + 1), sn = t * c;
				for (int k = 0; k < m; k++) {
					double akp = A[k * m + p], akq = A[k * m + q];
					A[k * m + p] = c * akp - sn * akq;
					A[k * m + q] = sn * akp + c * akq;
				}
				for (int k = 0; k < m; k++) {
					double apk = A[p * m + k], aqk = A[q * m + k];
					A[p * m + k] = c * apk - sn * aqk;
					A[q * m + k] = sn * apk + c * aqk;
				}
				for (int k = 0; k < m; k++) {
					double vkp = V[k * m + p], vkq = V[k * m + q];
					V[k * m + p] = c * vkp - sn * vkq;
					V[k * m + q] = sn * vkp + c * vkq;
				}
			}
	}
}

/* Fill x with a start from classical MDS on the sensed points, oriented
 * (rotation, mirror) to fit ref. Returns -1 when fewer than 4 points are
 * sensed (x untouched). */
static int mds_start(rt_retargeter *r, const double (*ref)[3], double (*x)[3])
{
	const rt_rig *rig = r->rig;
	rt_dist_state *s = r->dist;
	const int np = rig->np;
	int m = 0;
	for (int q = 0; q < np && m < s->mds_cap; q++)
		if (s->deg[q] >= 3)
			s->mds_pt[m++] = q;
	if (m < 4)
		return -1;
	double *B = s->mB;
	/* squared target distances: measured or bone; a pair with neither
	 * (a dropout past its hold) takes the reference pose's */
	for (int i = 0; i < m; i++) {
		B[i * m + i] = 0;
		for (int j = i + 1; j < m; j++) {
			int u = s->mds_pt[i], v = s->mds_pt[j], k = rt_pair_index(np, u, v);
			double d = s->ws[k] > 0 && s->kind[k] != 2 ? s->ds[k] : rt_v3dist(ref[u], ref[v]);
			B[i * m + j] = B[j * m + i] = d * d;
		}
	}
	double mean = 0, row[RT_DIST_MDS_MAX];
	for (int i = 0; i < m; i++) {
		row[i] = 0;
		for (int j = 0; j < m; j++)
			row[i] += B[i * m + j];
		row[i] /= m;
		mean += row[i] / m;
	}
	for (int i = 0; i < m; i++)
		for (int j = 0; j < m; j++)
			B[i * m + j] = -0.5 * (B[i * m + j] - row[i] - row[j] + mean);
	jacobi(m, B, s->mV);
	/* the three largest eigenvalues */
	int top[3] = {-1, -1, -1};
	for (int t = 0; t < 3; t++)
		for (int i = 0; i < m; i++) {
			if (i == top[0] || i == top[1])
				continue;
			if (top[t] < 0 || B[i * m + i] > B[top[t] * m + top[t]])
				top[t] = i;
		}
	for (int i = 0; i < m; i++)
		for (int t = 0; t < 3; t++) {
			double l = B[top[t] * m + top[t]];
			s->mX[i][t] = s->mV[i * m + top[t]] * sqrt(l > 0 ? l : 0);
		}
	/* the right way round (chirality, on the sensed points only), then
	 * rotated onto the reference */
	double refs[RT_DIST_MDS_MAX][3], w[RT_DIST_MDS_MAX];
	for (int i = 0; i < m; i++) {
		rt_v3copy(x[s->mds_pt[i]], s->mX[i]);
		rt_v3copy(refs[i], ref[s->mds_pt[i]]);
		w[i] = 1;
	}
	if (chirality(s, (const double(*)[3])x) < 0)
		mirror_pts(m, s->mX);
	fit_to(m, s->mX, (const double(*)[3])refs, w, NULL, 0);
	/* hang the points not sensed on their parents, with the
	 * reference's local offsets (points come parents first) */
	for (int q = 0; q < np; q++)
		s->deg[q] = -1 - s->deg[q]; /* mark: < 0, restored below */
	for (int i = 0; i < m; i++) {
		int q = s->mds_pt[i];
		rt_v3copy(x[q], s->mX[i]);
		s->deg[q] = -1 - s->deg[q];
	}
	for (int q = 0; q < np; q++) {
		if (s->deg[q] >= 0)
			continue;
		s->deg[q] = -1 - s->deg[q];
		int a = rig->pt_parent[q];
		if (a < 0) {
			rt_v3copy(x[q], ref[q]);
			continue;
		}
		double off[3];
		rt_v3sub(off, ref[q], ref[a]);
		rt_v3add(x[q], x[a], off);
	}
	return 0;
}

/* Place the wearer's pose y (r->p): in the room when enough points are
 * multilaterated, otherwise in the body frame (fitted to ref, the previous
 * frame's y; on the first frame to the rest pose with the root at the
 * origin), the right way round (chirality). Returns 1 if placed by the
 * anchors. */
static int place(rt_retargeter *r, double (*ref)[3], int first, int64_t now, int *flips)
{
	const rt_rig *rig = r->rig;
	rt_dist_state *s = r->dist;
	const int np = rig->np;
	double (*y)[3] = r->p;
	if (s->nanchors >= 3) {
		const int64_t hold = hold_ns(r);
		int placed = multilaterate(s, now, hold);
		if (placed >= 3) {
			double w[RT_MAX_POINTS];
			for (int q = 0; q < np; q++)
				w[q] = s->room_ok[q] ? 1 : 0;
			*flips += fit_to(np, y, (const double(*)[3])s->room, w,
					 s->room_ok[0] ? s->room[0] : NULL, 1);
			return 1;
		}
	}
	if (chirality(s, (const double(*)[3])y) < -RT_DIST_CHIRAL) {
		mirror_pts(np, y);
		(*flips)++;
	}
	fit_to(np, y, first ? (const double(*)[3])s->rest_pts : (const double(*)[3])ref, s->fitw,
	       first ? s->rest_pts[0] : NULL, 0);
	return 0;
}

static int solve_src(rt_retargeter *r, int iters, int64_t deadline, rt_solve_info *info)
{
	rt_dist_state *s = r->dist;
	return rt_solver_solve(&s->ssolver, s->ds, r->p, iters, r->opt.gtol, deadline, info);
}

/* The wearer's pose from the raw distances, into r->p (see the top of the
 * file): warm from the previous one, checked against a solve from the MDS
 * start after a jump and every RT_DIST_RESEED frames. */
static int solve_wearer(rt_retargeter *r, int first, int64_t deadline, rt_solve_info *info)
{
	const rt_rig *rig = r->rig;
	rt_dist_state *s = r->dist;
	const int np = rig->np;
	int rc;
	rt_solver_set_anchor(&s->ssolver, NULL, 0);
	if (first) {
		/* twice: the points no sensor sees are hung on the MDS
		 * configuration with the reference's local offsets, and the rest
		 * pose's (a T-pose, or Bandai's limbs along their local X) can
		 * be far from this pose's; the second time they come from the
		 * first solution */
		s->since_cold = 0;
		if (mds_start(r, (const double(*)[3])s->rest_pts, r->p)) {
			memcpy(r->p, s->rest_pts, sizeof(double[3]) * (size_t)np);
			return solve_src(r, r->opt.first_iters, deadline, info);
		}
		rc = solve_src(r, r->opt.first_iters, deadline, info);
		if (rc || info->deadline_hit)
			return rc;
		memcpy(s->x_cold, r->p, sizeof(double[3]) * (size_t)np);
		rt_solve_info again;
		if (mds_start(r, (const double(*)[3])s->x_cold, r->p) ||
		    solve_src(r, r->opt.first_iters, deadline, &again) ||
		    !(again.stress < info->stress)) {
			memcpy(r->p, s->x_cold, sizeof(double[3]) * (size_t)np);
			return 0;
		}
		again.iterations += info->iterations;
		*info = again;
		return 0;
	}
	memcpy(s->ref, r->p, sizeof(double[3]) * (size_t)np);
	/* warm start: the previous pose moved on at its velocity */
	if (r->frames >= 2 && r->opt.predict)
		for (int q = 0; q < np; q++)
			for (int i = 0; i < 3; i++)
				r->p[q][i] += RT_DIST_VELOCITY * (r->p[q][i] - s->y_prev[q][i]);
	rc = solve_src(r, r->opt.iters, deadline, info);
	double scale = 0;
	for (int k = 0; k < rig->npairs; k++)
		scale += s->ws[k] * s->ds[k] * s->ds[k];
	int jump = info->stress > RT_DIST_JUMP * s->prev_stress + 1e-9 * scale;
	if (rc || info->deadline_hit || !(jump || (s->since_cold += s->gap) >= RT_DIST_RESEED))
		return rc;
	/* a jump, or time to check that the warm start has not settled in a
	 * wrong minimum: solve from the MDS start too and keep the better (by
	 * a margin, unless it was a jump, so that noise does not toggle
	 * between the two) */
	s->since_cold = 0;
	memcpy(s->x_cold, r->p, sizeof(double[3]) * (size_t)np);
	if (mds_start(r, (const double(*)[3])s->x_cold, r->p)) {
		memcpy(r->p, s->x_cold, sizeof(double[3]) * (size_t)np);
		return 0;
	}
	rt_solve_info cold;
	rc = solve_src(r, r->opt.first_iters, deadline, &cold);
	cold.iterations += info->iterations;
	cold.deadline_hit |= info->deadline_hit;
	double gain = jump ? 1.0 : RT_DIST_COLD_GAIN;
	if (!rc && !(cold.stress < gain * info->stress)) {
		memcpy(r->p, s->x_cold, sizeof(double[3]) * (size_t)np);
		cold.stress = info->stress;
		cold.converged = info->converged;
	}
	*info = cold;
	return rc;
}

int rt_retarget_dist_solve(rt_retargeter *r, int64_t t_ns, double *tgt_frame,
			   rt_frame_stats *st)
{
	const rt_rig *rig = r->rig;
	rt_dist_state *s = r->dist;
	const int np = rig->np;
	int64_t t0 = rt_now_ns();
	rt_frame_stats fs;
	memset(&fs, 0, sizeof fs);
	if (r->opt.method != RT_METHOD_EDM)
		return RT_ERR_INVALID;
	int64_t deadline = r->opt.budget_ms > 0 ? t0 + (int64_t)(r->opt.budget_ms * 1e6) : 0;
	const int first = r->frames == 0;

	/* 1. the wearer's pose, r->p (the previous one kept in r->p_prev for
	 * the prediction) */
	memcpy(s->y_prev, r->p_prev, sizeof(double[3]) * (size_t)np);
	memcpy(r->p_prev, r->p, sizeof(double[3]) * (size_t)np);
	s->gap = frame_gap(r);
	const int64_t th = hold_clock(r, t_ns);
	filter_step(r, th);
	fs.pairs_measured = build_source(r, th);
	rt_solve_info info;
	int rc = solve_wearer(r, first, deadline, &info);
	if (rc)
		return rc;
	s->prev_stress = info.stress;
	robust_update(r);
	fs.anchored = place(r, s->ref, first, th, &fs.flips_repaired);
	{
		memcpy(s->yraw, r->p, sizeof(double[3]) * (size_t)np);
		memcpy(s->yrawprev, r->p_prev, sizeof(double[3]) * (size_t)np);
		pose_filter(r, t_ns);
		if (!first)
			memcpy(r->p_prev, s->yfprev, sizeof(double[3]) * (size_t)np);
	}
	int src_iters = info.iterations, src_deadline = info.deadline_hit;

	/* 2. the target, from the measured distances (eq. 4), exactly as a
	 * position stream's frame from there on: warm start predicted by the
	 * wearer's motion, temporal term, alignment to the wearer's pose,
	 * limb repair */
	build_target(r);
	rt_frame_stats ts;
	memset(&ts, 0, sizeof ts);
	rc = rt_retarget_solve_points(r, t0, t0, r->opt.temporal, &ts);
	if (rc)
		return rc;
	fs.iterations = ts.iterations + src_iters;
	fs.deadline_hit = ts.deadline_hit | src_deadline;
	fs.flips_repaired += ts.flips_repaired;
	fs.stress = ts.stress;
	fs.converged = ts.converged;
	fs.solve_us = ts.solve_us;
	{
		memcpy(s->yfprev, r->p, sizeof(double[3]) * (size_t)np);
		memcpy(r->p, s->yraw, sizeof(double[3]) * (size_t)np);
		memcpy(r->p_prev, s->yrawprev, sizeof(double[3]) * (size_t)np);
	}
	rt_pose_rotations(rig, NULL, (const double(*)[3])r->x, tgt_frame);
	s->fclock = frame_clock(r);
	s->idx_last = s->idx_next;
	r->frames++;
	fs.frame_us = (double)(rt_now_ns() - t0) / 1e3;
	if (st)
		*st = fs;
	return 0;
}

int rt_retarget_distances(rt_retargeter *r, const rt_dist_meas *m, int n, int64_t t_ns,
			  double *tgt_frame, rt_frame_stats *st, rt_err *err)
{
	int rc = rt_retarget_dist_update(r, m, n, t_ns, err);
	if (rc)
		return rc;
	rc = rt_retarget_dist_solve(r, t_ns, tgt_frame, st);
	if (rc)
		rt_err_set(err, rc, "the solver refused the frame");
	return rc;
}
