#include "rt_retarget.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "rt_math.h"
#include "rt_pose.h"

void rt_retarget_opts_default(rt_retarget_opts *o)
{
	o->method = RT_METHOD_EDM;
	o->iters = 50;
	o->first_iters = 1000;
	o->budget_ms = 5.0;
	o->gtol = 1e-6;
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
	if (r->opt.iters < 0 || r->opt.first_iters < 0 ||
	    !(r->opt.budget_ms >= 0) || !(r->opt.gtol >= 0))
		return rt_err_set(err, RT_ERR_INVALID,
				  "invalid retarget options (negative iterations, budget or tolerance)");
	r->wf = calloc((size_t)rig->npairs, sizeof(double));
	if (!r->wf)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory");
	memcpy(r->wf, rig->w, sizeof(double) * (size_t)rig->npairs);
	int rc = rt_solver_init(&r->solver, rig->np, r->wf, err);
	if (rc)
		return rc;
	r->d = calloc((size_t)rig->npairs, sizeof(double));
	r->x = calloc((size_t)rig->np, sizeof(double[3]));
	r->p = calloc((size_t)rig->np, sizeof(double[3]));
	r->p_prev = calloc((size_t)rig->np, sizeof(double[3]));
	r->pos = calloc(RT_MAX_JOINTS, sizeof(double[3]));
	r->end = calloc(RT_MAX_JOINTS, sizeof(double[3]));
	r->scratch_frame = calloc((size_t)rig->tgt.nchannels + 1, sizeof(double));
	if (!r->d || !r->x || !r->p || !r->p_prev || !r->pos || !r->end || !r->scratch_frame) {
		rt_retargeter_free(r);
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for a retargeter");
	}
	return 0;
}

void rt_retargeter_free(rt_retargeter *r)
{
	rt_solver_free(&r->solver);
	free(r->d);
	free(r->wf);
	free(r->x);
	free(r->p);
	free(r->p_prev);
	free(r->pos);
	free(r->end);
	free(r->scratch_frame);
	memset(r, 0, sizeof *r);
}

void rt_retargeter_reset(rt_retargeter *r) { r->frames = 0; }

static int64_t deadline_after(int64_t t0, double ms)
{
	if (ms <= 0)
		return 0;
	return t0 + (int64_t)(ms * 1e6);
}

int rt_retarget_frame(rt_retargeter *r, const double *src_frame,
		      double *tgt_frame, rt_frame_stats *st)
{
	const rt_rig *rig = r->rig;
	int64_t t0 = rt_now_ns();
	rt_frame_stats s;
	memset(&s, 0, sizeof s);
	for (int c = 0; c < rig->src.nchannels; c++)
		if (!isfinite(src_frame[c]))
			return RT_ERR_INVALID;

	if (r->opt.method == RT_METHOD_ROTATIONS) {
		rt_pose_transfer(rig, src_frame, tgt_frame);
		s.converged = 1;
		s.frame_us = (double)(rt_now_ns() - t0) / 1e3;
		if (st)
			*st = s;
		r->frames++;
		return 0;
	}

	memcpy(r->p_prev, r->p, sizeof(double[3]) * (size_t)rig->np);
	rt_skel_fk(&rig->src, src_frame, r->pos, NULL, r->end);
	rt_rig_src_points(rig, (const double(*)[3])r->pos,
			  (const double(*)[3])r->end, r->p);
	rt_rig_target_distances(rig, (const double(*)[3])r->p, r->d);
	{
		static double C = -1, S = 0.1;
		if (C < 0) { const char *e = getenv("RT_CW"); C = e ? atof(e) : 0; e = getenv("RT_CS"); S = e ? atof(e) : 0.1; }
		for (int k = 0; k < rig->npairs; k++) {
			double nd = rig->tau_tgt[k] > 0 ? r->d[k] / rig->tau_tgt[k] : 1;
			double fct = rig->path_pts[k] >= 3 ? 1 + C * exp(-(nd / S) * (nd / S)) : 1;
			r->wf[k] = rig->w[k] * fct;
		}
	}

	int iters = r->opt.iters;
	if (r->frames > 0) {
		/* Warm start: the previous solution (kept aligned to the
		 * previous source pose, so in the same world frame) moved by
		 * the source's own motion since then. Exact when the two
		 * skeletons agree, and first-order right when they do not:
		 * it leaves the solver only the change of proportions to
		 * correct, not the whole inter-frame motion. */
		for (int q = 0; q < rig->np; q++)
			for (int i = 0; i < 3; i++)
				r->x[q][i] += rig->leg_ratio * (r->p[q][i] - r->p_prev[q][i]);
	} else {
		/* First frame: start from the rotation-transfer pose. It has
		 * the target's bone lengths and the source's posture, so it is
		 * in the right basin (never a mirror image). */
		rt_pose_transfer(rig, src_frame, r->scratch_frame);
		rt_skel_fk(&rig->tgt, r->scratch_frame, r->pos, NULL, r->end);
		rt_rig_tgt_points(rig, (const double(*)[3])r->pos,
				  (const double(*)[3])r->end, r->x);
		iters = r->opt.first_iters;
	}
	int64_t deadline = deadline_after(t0, r->opt.budget_ms);

	rt_solve_info info;
	int64_t ts = rt_now_ns();
	int rc = rt_solver_solve(&r->solver, r->d, r->x, iters, r->opt.gtol,
				 deadline, &info);
	if (rc)
		return rc;
	s.iterations = info.iterations;
	s.deadline_hit = info.deadline_hit;
	s.flips_repaired = rt_pose_align(rig, (const double(*)[3])r->p, r->x);
	int limbs = rt_pose_repair_limbs(rig, (const double(*)[3])r->p, r->x);
	s.flips_repaired += limbs;
	if (limbs && !info.deadline_hit) {
		/* settle the repaired limbs, then place the pose again */
		rc = rt_solver_solve(&r->solver, r->d, r->x, r->opt.iters,
				     r->opt.gtol, deadline, &info);
		if (rc)
			return rc;
		s.iterations += info.iterations;
		s.deadline_hit |= info.deadline_hit;
		rt_pose_align(rig, (const double(*)[3])r->p, r->x);
	}
	s.solve_us = (double)(rt_now_ns() - ts) / 1e3;
	s.stress = info.stress;
	s.converged = info.converged;

	rt_pose_rotations(rig, src_frame, (const double(*)[3])r->x, tgt_frame);
	r->frames++;
	s.frame_us = (double)(rt_now_ns() - t0) / 1e3;
	if (st)
		*st = s;
	return 0;
}
