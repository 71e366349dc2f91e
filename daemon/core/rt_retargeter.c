/* retargetd core: a retargeter's life (rt_retarget.h): options, init, free
 * and reset, for both inputs: the position path (rt_retarget.c) and the
 * distance input's state (rt_dist.c). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "rt_dist.h"
#include "rt_retarget.h"

/* The preconditioner is rebuilt (O(n^3)) only when a frame's weights have
 * moved more than this from the ones it was built with: it need not be
 * exact, the line search absorbs the difference, and rebuilding it every
 * frame was two thirds of the solve time (retarget-bench). */
#define RT_PRECOND_TOL 0.25

/* The bend-side terms' default weight (rt_retarget.c frame_sides, README
 * "Beyond the paper": bend sides). */
#define RT_SIDE_WEIGHT 100.0

void rt_retarget_opts_default(rt_retarget_opts *o)
{
	o->method = RT_METHOD_EDM;
	o->iters = 50;
	o->first_iters = 1000;
	o->budget_ms = 5.0;
	o->gtol = 1e-5;
	o->precondition = 1;
	o->predict = 1;
	o->contact_gain = 100;
	o->temporal = 10;
	o->bend_side = RT_SIDE_WEIGHT;
	o->hold_ms = 100;
}

void rt_retarget_opts_paper(rt_retarget_opts *o)
{
	o->precondition = 0;
	o->predict = 0;
	o->contact_gain = 0;
	o->temporal = 0;
	o->bend_side = 0;
}

int rt_retargeter_init(rt_retargeter *r, const rt_rig *rig,
		       const rt_retarget_opts *o, rt_err *err)
{
	memset(r, 0, sizeof *r);
	r->rig = rig;
	if (o)
		r->opt = *o;
	else
		rt_retarget_opts_default(&r->opt);
	const rt_retarget_opts *q = &r->opt;
	if (q->iters < 0 || q->first_iters < 0 || !(q->budget_ms >= 0) ||
	    !(q->gtol >= 0) || !(q->contact_gain >= 0) || !(q->temporal >= 0) ||
	    !(q->bend_side >= 0) || !isfinite(q->bend_side) ||
	    !isfinite(q->budget_ms) || !isfinite(q->contact_gain) || !isfinite(q->temporal) ||
	    !(q->hold_ms >= 0) || !isfinite(q->hold_ms))
		return rt_err_set(err, RT_ERR_INVALID,
				  "invalid retarget options (negative or non-finite iterations, budget, tolerance, contact gain, temporal weight, bend-side weight or hold time)");
	r->d = calloc((size_t)rig->npairs, sizeof(double));
	r->wf = calloc((size_t)rig->npairs, sizeof(double));
	r->x = calloc((size_t)rig->np, sizeof(double[3]));
	r->p = calloc((size_t)rig->np, sizeof(double[3]));
	r->p_prev = calloc((size_t)rig->np, sizeof(double[3]));
	r->x_keep = calloc((size_t)rig->np, sizeof(double[3]));
	r->x_pred = calloc((size_t)rig->np, sizeof(double[3]));
	r->pos = calloc(RT_MAX_JOINTS, sizeof(double[3]));
	r->end = calloc(RT_MAX_JOINTS, sizeof(double[3]));
	if (!r->d || !r->wf || !r->x || !r->p || !r->p_prev || !r->x_keep || !r->x_pred || !r->pos ||
	    !r->end) {
		rt_retargeter_free(r);
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for a retargeter");
	}
	memcpy(r->wf, rig->w, sizeof(double) * (size_t)rig->npairs);
	int rc = rt_solver_init(&r->solver, rig->np, r->wf, err);
	if (!rc && q->precondition) {
		rc = rt_solver_precondition(&r->solver, 1, q->temporal, err);
		r->solver.pre_tol = RT_PRECOND_TOL;
	}
	if (!rc)
		rc = rt_dist_state_init(r, err);
	if (rc)
		rt_retargeter_free(r);
	return rc;
}

void rt_retargeter_free(rt_retargeter *r)
{
	rt_solver_free(&r->solver);
	rt_dist_state_free(r);
	free(r->d);
	free(r->wf);
	free(r->x);
	free(r->p);
	free(r->p_prev);
	free(r->x_keep);
	free(r->x_pred);
	free(r->pos);
	free(r->end);
	memset(r, 0, sizeof *r);
}

void rt_retargeter_reset(rt_retargeter *r)
{
	r->frames = 0;
	rt_dist_state_reset(r);
}
