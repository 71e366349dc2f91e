/* retargetd core, internal: the distance-input state of a retargeter
 * (rt_retarget.h "distance input"). Allocated with the retargeter. */
#ifndef RT_DIST_H
#define RT_DIST_H

#include "rt_retarget.h"

int rt_dist_state_init(rt_retargeter *r, rt_err *err);
void rt_dist_state_free(rt_retargeter *r);
/* forget the held measurements and the body frame */
void rt_dist_state_reset(rt_retargeter *r);

/* The retargeting solve of rt_retarget_pose from its source points on:
 * r->p (this frame) and r->p_prev (the previous one) set, r->d and r->wf
 * filled and given to the solver (rt_solver_set_weights). Warm start or
 * cold start (src_frame may be NULL), stress-jump re-solve, alignment to
 * r->p, limb repair. Leaves the solution in r->x and adds to *st. t0: the
 * frame's start (for the budget), ts: the solve's (for st->solve_us), mu:
 * the temporal term's weight. Does not count the frame (r->frames). */
int rt_retarget_solve_points(rt_retargeter *r, const double *src_frame, int64_t t0,
			     int64_t ts, double mu, rt_frame_stats *st);

#endif
