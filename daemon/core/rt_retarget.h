/* retargetd core: the per-stream retargeter.
 *
 * One rt_retargeter per stream holds the warm start and a preallocated
 * workspace; rt_retarget_frame does the whole pipeline for one frame
 * without allocating:
 *
 *   source frame -> FK -> points p -> target distances d (eqs. 1-4)
 *   -> spectral-gradient solve from the previous frame's solution (eq. 5)
 *   -> align (no reflection), place the root, repair mirrored limbs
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
	int flips_repaired; /* torso + limb flips repaired this frame */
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
	double prev_stress;  /* eq. 5 of the previous frame */
	double (*pos)[3]; /* FK scratch, RT_MAX_JOINTS */
	double (*end)[3];
	double *scratch_frame; /* tgt.nchannels */
	long frames;	       /* frames solved since the last reset */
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
 * of end effectors then comes from the rest pose instead of the source,
 * and a cut restarts from the source pose rather than the rotation-transfer
 * pose. Only RT_METHOD_EDM (RT_ERR_INVALID otherwise, and for NaN/Inf). */
int rt_retarget_pose(rt_retargeter *r, const double (*pos)[3],
		     const double (*end)[3], const double *src_frame,
		     double *tgt_frame, rt_frame_stats *st);

#endif
