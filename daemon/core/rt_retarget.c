#include "rt_retarget.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "rt_math.h"
#include "rt_pose.h"

/* Contact weighting. The paper's weights (eq. 6) depend on the chain only,
 * so a pair of hands 3 cm apart weighs no more than the same hands a metre
 * apart, and when the proportions change the hands lose the contact to the
 * many other pairs that pull on them (measured: with forearms 35% longer
 * the close-pair error of the paper's weights is 0.035 on the sword slash,
 * barely better than rotation transfer's 0.039). A pair at least two bones
 * apart whose normalised distance nd = d/tau is small gets its weight
 * multiplied by 1 + C exp(-(nd / RT_CONTACT_WIDTH)^2): contacts and near
 * contacts dominate, pairs far apart keep the paper's weight. The factor
 * is smooth in nd, so weights never jump from frame to frame. */
#define RT_CONTACT_WIDTH 0.1

/* A frame whose stress comes out more than RT_JUMP times the previous
 * frame's is solved again as a first frame (from the rotation-transfer
 * pose, no anchor, the first-frame iteration cap) and the better of the two
 * solutions is kept. This is what a cut in the take (CMU's T-pose
 * reference frame, a jump, a restarted sender) needs: the warm start is in
 * the wrong basin, or the temporal term would drag the pose over many
 * frames. Measured: no displacement threshold separates CMU 13_29's T-pose
 * jump (0.20 of the longest chain) from a 30 Hz Bandai kick (0.19). */
#define RT_JUMP 3.0

/* Cold solves (first frames, cuts) stop at gtol times this. Every later
 * frame starts from where the cold solve ended, and at gtol itself it ends
 * anywhere in a flat valley of the first frame's stress: measured on CMU
 * 13_29, the AVX-512 and the portable kernels ended 4 degrees apart on a
 * wrist with stresses 2.5e-5 apart. At 1e-3 x gtol they agree to 0.002
 * degrees (every frame) for 70% more iterations on cold frames only. Our
 * solver only: the paper's method is double precision on every
 * instruction set, and its first frame is the paper's (1000 iterations at
 * most, the same stop test as every frame). */
#define RT_COLD_GTOL 1e-3

/* Bend sides (README "Beyond the paper"). Distances hardly tell a knee
 * bent forwards from one bent backwards, and once the proportions change
 * the denormalised EDM is not Euclidean and its best fit can be the fold.
 * Each elbow and knee (rig->limb) gets the one-sided term
 * k max(0, margin - e . (x_b - foot))^2 (rt_solver_set_sides): e the
 * source's bend direction (the middle point's offset from the line through
 * its neighbours), foot the point of the target's a-c line at the source's
 * projection, margin RT_SIDE_MARGIN x the source's bend relative to its
 * upper bone x the target's upper bone. It acts only while the solution
 * bends less than that towards the source's side, so a limb bent as the
 * source bends it feels nothing; its weight fades in with the source's
 * bend, from RT_SIDE_FROM to RT_SIDE_FULL of the upper bone (a nearly
 * straight limb has no side to keep, and its direction is noise). The
 * weight k is the option bend_side (default RT_SIDE_WEIGHT, rt_retargeter.c). */
#define RT_SIDE_MARGIN 0.5
#define RT_SIDE_FROM 0.03
#define RT_SIDE_FULL 0.10
#define RT_COLD_PIN 0.1

static double smooth01(double x)
{
	if (x <= 0)
		return 0;
	if (x >= 1)
		return 1;
	return x * x * (3 - 2 * x);
}

/* This frame's bend-side terms from the source points r->p. */
static void frame_sides(rt_retargeter *r)
{
	const rt_rig *rig = r->rig;
	rt_side sd[RT_SOLVER_MAX_SIDES];
	int n = 0;
	if (r->opt.bend_side > 0)
		for (int i = 0; i < rig->nlimbs && n < RT_SOLVER_MAX_SIDES; i++) {
			const int *h = rig->hinge[rig->limb[i]];
			const double *a = r->p[h[0]], *b = r->p[h[1]], *c = r->p[h[2]];
			double ac[3], ab[3], e[3];
			rt_v3sub(ac, c, a);
			rt_v3sub(ab, b, a);
			double l2 = rt_v3dot(ac, ac), up = rt_v3norm(ab);
			if (!(l2 > 0) || !(up > 0))
				continue;
			double t = rt_v3dot(ab, ac) / l2;
			rt_v3axpy(e, ab, -t, ac);
			double bend = rt_v3normalize(e) / up;
			double wgt = smooth01((bend - RT_SIDE_FROM) / (RT_SIDE_FULL - RT_SIDE_FROM));
			if (!(wgt > 0))
				continue;
			rt_side *s = &sd[n++];
			s->a = h[0];
			s->b = h[1];
			s->c = h[2];
			s->lam = t;
			rt_v3copy(s->e, e);
			s->margin = RT_SIDE_MARGIN * bend * rig->pt_len_tgt[h[1]];
			s->k = r->opt.bend_side * wgt;
		}
	rt_solver_set_sides(&r->solver, sd, n);
}

static int64_t deadline_after(int64_t t0, double ms)
{
	if (ms <= 0)
		return 0;
	return t0 + (int64_t)(ms * 1e6);
}

/* This frame's weights: the rig's, times the contact factor. */
static void frame_weights(rt_retargeter *r)
{
	const rt_rig *rig = r->rig;
	const double c = r->opt.contact_gain;
	if (c <= 0)
		return; /* wf stays the rig's weights */
	const double inv = 1.0 / RT_CONTACT_WIDTH;
	for (int k = 0; k < rig->npairs; k++) {
		double w = rig->w[k];
		if (rig->path_pts[k] >= 3 && rig->tau_tgt[k] > 0) {
			double nd = r->d[k] / rig->tau_tgt[k] * inv;
			/* past 6 widths the factor is 1 to 1e-13: skip exp */
			if (nd < 6)
				w *= 1 + c * exp(-nd * nd);
		}
		r->wf[k] = w;
	}
	rt_solver_set_weights(&r->solver, r->wf);
}

/* One solve from r->x with the anchor and bend sides as set, then
 * alignment and root placement. Accumulates into s. Limbs are not
 * repaired after the solve: the bend-side terms keep elbows and knees on
 * the source's side inside it (turning a limb half a turn after the solve,
 * as this did before, made pops: README "Bend sides"). */
static int solve_step(rt_retargeter *r, int iters, double gtol, int64_t deadline,
		      const double (*ref)[3], rt_frame_stats *s)
{
	const rt_rig *rig = r->rig;
	rt_solve_info info;
	int rc = rt_solver_solve(&r->solver, r->d, r->x, iters, gtol,
				 deadline, &info);
	if (rc)
		return rc;
	s->iterations += info.iterations;
	s->deadline_hit |= info.deadline_hit;
	s->flips_repaired += rt_pose_align(rig, (const double(*)[3])r->p, ref, r->x);
	s->stress = info.stress;
	s->converged = info.converged;
	return 0;
}

/* A first frame (or a cut): start from the source's posture on the
 * target's bones, every target bone laid along its source bone's direction
 * (points come in tree order, parents first), the root on the source root
 * times the leg ratio. It is in the right basin (never a mirror image). It
 * needs the source's points only, so a BVH frame and a live stream's
 * positions start the same way and end at the same solution (a start from
 * the rotation-transfer pose instead, which a stream without rotations
 * cannot have, ended a few percent of the body height away on a target
 * with other rest offsets and took the temporal term half a second to
 * forget). No anchor; the first-frame cap. */
static int solve_cold(rt_retargeter *r, int64_t deadline, rt_frame_stats *s)
{
	const rt_rig *rig = r->rig;
	rt_v3scale(r->x[0], r->p[0], rig->leg_ratio);
	for (int q = 1; q < rig->np; q++) {
		int a = rig->pt_parent[q];
		double dir[3];
		rt_v3sub(dir, r->p[q], r->p[a]);
		if (rt_v3normalize(dir) <= 0)
			rt_v3set(dir, 0, 1, 0);
		rt_v3axpy(r->x[q], r->x[a], rig->pt_len_tgt[q], dir);
	}
	/* The bend-side terms are in the source's axes, and a cold solve has
	 * no temporal anchor: left free, it turned the whole body until a
	 * folded knee satisfied them (CMU 13_29 legs x1.3 cut at frame 2263).
	 * A weak pull towards the start (RT_COLD_PIN, 1% of the temporal
	 * weight) pins the rotation. */
	if (r->opt.bend_side > 0)
		rt_solver_set_anchor(&r->solver, (const double(*)[3])r->x, RT_COLD_PIN);
	else
		rt_solver_set_anchor(&r->solver, NULL, 0);
	return solve_step(r, r->opt.first_iters,
			  r->opt.gtol * (r->opt.precondition ? RT_COLD_GTOL : 1), deadline, NULL, s);
}

int rt_retarget_frame(rt_retargeter *r, const double *src_frame,
		      double *tgt_frame, rt_frame_stats *st)
{
	const rt_rig *rig = r->rig;
	for (int c = 0; c < rig->src.nchannels; c++)
		if (!isfinite(src_frame[c]))
			return RT_ERR_INVALID;
	if (r->opt.method == RT_METHOD_ROTATIONS) {
		int64_t t0 = rt_now_ns();
		rt_frame_stats s;
		memset(&s, 0, sizeof s);
		rt_pose_transfer(rig, src_frame, tgt_frame);
		s.converged = 1;
		s.frame_us = (double)(rt_now_ns() - t0) / 1e3;
		if (st)
			*st = s;
		r->frames++;
		return 0;
	}
	rt_skel_fk(&rig->src, src_frame, r->pos, NULL, r->end);
	return rt_retarget_pose(r, (const double(*)[3])r->pos,
				(const double(*)[3])r->end, src_frame, tgt_frame, st);
}

int rt_retarget_pose(rt_retargeter *r, const double (*pos)[3],
		     const double (*end)[3], const double *src_frame,
		     double *tgt_frame, rt_frame_stats *st)
{
	const rt_rig *rig = r->rig;
	int64_t t0 = rt_now_ns();
	rt_frame_stats s;
	memset(&s, 0, sizeof s);
	if (r->opt.method != RT_METHOD_EDM)
		return RT_ERR_INVALID; /* rotation transfer needs rotations */
	for (int j = 0; j < rig->src.njoints; j++)
		for (int i = 0; i < 3; i++)
			if (!isfinite(pos[j][i]) || (end && !isfinite(end[j][i])))
				return RT_ERR_INVALID;

	memcpy(r->p_prev, r->p, sizeof(double[3]) * (size_t)rig->np);
	rt_rig_src_points(rig, pos, end ? end : pos, r->p);
	int64_t ts = rt_now_ns(); /* the solve: weights, preconditioner, solver */
	rt_rig_target_distances(rig, (const double(*)[3])r->p, r->d);
	frame_weights(r);
	int rc = rt_retarget_solve_points(r, t0, ts, r->opt.temporal, &s);
	if (rc)
		return rc;
	rt_pose_rotations(rig, src_frame, (const double(*)[3])r->x, tgt_frame);
	r->frames++;
	s.frame_us = (double)(rt_now_ns() - t0) / 1e3;
	if (st)
		*st = s;
	return 0;
}

int rt_retarget_solve_points(rt_retargeter *r, int64_t t0,
			     int64_t ts, double mu, rt_frame_stats *st)
{
	const rt_rig *rig = r->rig;
	rt_frame_stats s = *st;
	int64_t deadline = deadline_after(t0, r->opt.budget_ms);
	int rc;
	frame_sides(r);
	if (r->frames == 0) {
		rc = solve_cold(r, deadline, &s);
	} else {
		/* Warm start: the previous solution (kept aligned to the
		 * previous source pose, so in the same world frame) moved by
		 * the source's own motion since then. Exact when the two
		 * skeletons agree, first-order right when they do not: the
		 * solver is left the change of proportions to correct, not
		 * the whole inter-frame motion. The same prediction anchors
		 * the temporal term, which keeps body parts the proportions
		 * did not change from picking up motion the source does not
		 * have (jitter). */
		if (r->opt.predict)
			for (int q = 0; q < rig->np; q++)
				for (int i = 0; i < 3; i++)
					r->x[q][i] += rig->leg_ratio *
						      (r->p[q][i] - r->p_prev[q][i]);
		rt_solver_set_anchor(&r->solver, (const double(*)[3])r->x, mu);
		memcpy(r->x_pred, r->x, sizeof(double[3]) * (size_t)rig->np);
		rc = solve_step(r, r->opt.iters, r->opt.gtol, deadline,
				(const double(*)[3])r->x_pred, &s);
		/* a jump, relative to the previous frame and to the scale of
		 * this one (stress / sum w d^2 below 1e-9 is converged in any
		 * case) */
		double scale = 0;
		for (int k = 0; k < rig->npairs; k++)
			scale += r->wf[k] * r->d[k] * r->d[k];
		if (!rc && s.stress > RT_JUMP * r->prev_stress + 1e-9 * scale &&
		    !s.deadline_hit) {
			/* keep the warm result while the cold one is tried */
			memcpy(r->x_keep, r->x, sizeof(double[3]) * (size_t)rig->np);
			rt_frame_stats cold;
			memset(&cold, 0, sizeof cold);
			rc = solve_cold(r, deadline, &cold);
			cold.iterations += s.iterations;
			cold.flips_repaired += s.flips_repaired;
			cold.deadline_hit |= s.deadline_hit;
			if (!rc && s.stress <= cold.stress) {
				memcpy(r->x, r->x_keep, sizeof(double[3]) * (size_t)rig->np);
				cold.stress = s.stress;
				cold.converged = s.converged;
			}
			s = cold;
		}
	}
	if (rc)
		return rc;
	r->prev_stress = s.stress;
	s.solve_us = (double)(rt_now_ns() - ts) / 1e3;
	*st = s;
	return 0;
}
