#include "rt_suit_eval.h"

#include "rt_math.h"
#include "rt_metrics.h"
#include "rt_pose.h"
#include "rt_sensor_model.h"

#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <time.h>

/* ------------------------------------------------------------ evaluation */

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return (x > y) - (x < y);
}

/* mean distance between a and b (n points) after the best rigid fit of a
 * onto b (rotation without reflection, translation) */
static double aligned_error(int n, const double (*a)[3], const double (*b)[3], double *acc)
{
	double ca[3] = {0, 0, 0}, cb[3] = {0, 0, 0};
	for (int i = 0; i < n; i++) {
		for (int k = 0; k < 3; k++) {
			ca[k] += a[i][k] / n;
			cb[k] += b[i][k] / n;
		}
	}
	double ac[RT_MAX_JOINTS][3], bc[RT_MAX_JOINTS][3], q[4];
	for (int i = 0; i < n; i++)
		for (int k = 0; k < 3; k++) {
			ac[i][k] = a[i][k] - ca[k];
			bc[i][k] = b[i][k] - cb[k];
		}
	rt_best_rotation(n, (const double(*)[3])ac, (const double(*)[3])bc, NULL, q);
	double e = 0;
	for (int i = 0; i < n; i++) {
		double v[3];
		rt_qrot(v, q, ac[i]);
		double d = rt_v3dist(v, bc[i]);
		e += d;
		if (acc)
			acc[i] += d;
	}
	return e / n;
}

int rt_suit_evaluate(const rt_rig *rig, const rt_retarget_opts *o, const rt_suit *suit,
		     const double *motion, int nframes, double frame_time, double sigma,
		     double dropout, uint64_t seed, double metres_per_unit,
		     rt_suit_eval *out, rt_err *err)
{
	rt_noise_spec ns = {RT_NOISE_GAUSS, sigma, dropout, 1 / metres_per_unit, frame_time, seed};
	return rt_suit_evaluate_model(rig, o, suit, motion, nframes, frame_time, &ns,
				      metres_per_unit, out, err);
}

/* this thread's CPU time: a frame's cost without the time other work
 * on a loaded machine took the CPU away */
static int64_t cpu_ns(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
	return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

/* rigid fit of a onto b (n points, centroids, no reflection) into o */
static void fit_onto(int n, const double (*a)[3], const double (*b)[3], double (*o)[3])
{
	double ca[3] = {0, 0, 0}, cb[3] = {0, 0, 0};
	for (int i = 0; i < n; i++)
		for (int k = 0; k < 3; k++) {
			ca[k] += a[i][k] / n;
			cb[k] += b[i][k] / n;
		}
	double ac[RT_MAX_POINTS][3], bc[RT_MAX_POINTS][3], q[4];
	for (int i = 0; i < n; i++)
		for (int k = 0; k < 3; k++) {
			ac[i][k] = a[i][k] - ca[k];
			bc[i][k] = b[i][k] - cb[k];
		}
	rt_best_rotation(n, (const double(*)[3])ac, (const double(*)[3])bc, NULL, q);
	for (int i = 0; i < n; i++) {
		rt_qrot(o[i], q, ac[i]);
		rt_v3add(o[i], o[i], cb);
	}
}

int rt_suit_evaluate_model(const rt_rig *rig, const rt_retarget_opts *o, const rt_suit *suit,
			   const double *motion, int nframes, double frame_time,
			   const rt_noise_spec *nspec, double metres_per_unit,
			   rt_suit_eval *out, rt_err *err)
{
	memset(out, 0, sizeof *out);
	if (nframes <= 0)
		return rt_err_set(err, RT_ERR_INVALID, "no frames to evaluate");
	static rt_sensor sensor; /* large; not reentrant (a tool's) */
	int rc = rt_sensor_init(&sensor, suit, &rig->src, nspec, err);
	if (rc)
		return rc;
	rt_retargeter rp, rd;
	rc = rt_retargeter_init(&rp, rig, o, err);
	if (rc)
		return rc;
	rc = rt_retargeter_init(&rd, rig, o, err);
	if (rc) {
		rt_retargeter_free(&rp);
		return rc;
	}
	rc = rt_retargeter_set_anchors(&rd, suit->nanchors, (const double(*)[3])suit->anchor, err);
	if (!rc)
		rc = rt_retargeter_set_frame_time(&rd, frame_time > 0 ? frame_time : 0, err);
	const int nt = rig->tgt.nchannels, ns = rig->src.nchannels, np = rig->np;
	const int j0 = rig->dummy_root ? 1 : 0, nj = rig->tgt.njoints - j0;
	double *fp = calloc((size_t)nt, sizeof(double)), *fd = calloc((size_t)nt, sizeof(double));
	double *al = calloc((size_t)nframes, sizeof(double)), *un = calloc((size_t)nframes, sizeof(double));
	rt_dist_meas *m = calloc(RT_SUIT_MAX_MEAS, sizeof *m);
	double(*pos)[3] = calloc(RT_MAX_JOINTS, sizeof *pos);
	double(*jp)[3] = calloc(RT_MAX_JOINTS, sizeof *jp);
	double(*jd)[3] = calloc(RT_MAX_JOINTS, sizeof *jd);
	double(*te)[3] = calloc(RT_MAX_JOINTS, sizeof *te);
	double(*pp)[3] = calloc((size_t)np, sizeof *pp);
	double(*pd)[3] = calloc((size_t)np, sizeof *pd);
	double(*pa)[3] = calloc((size_t)np, sizeof *pa);
	/* every frame's joints of both, for the jitter and the lag */
	double(*hp)[3] = calloc((size_t)nframes * (size_t)nj, sizeof *hp);
	double(*hd)[3] = calloc((size_t)nframes * (size_t)nj, sizeof *hd);
	double *tp = calloc((size_t)nframes, sizeof(double));
	double *td = calloc((size_t)nframes, sizeof(double));
	if (!rc && (!fp || !fd || !al || !un || !m || !pos || !jp || !jd || !te || !pp || !pd ||
		    !pa || !hp || !hd || !tp || !td))
		rc = rt_err_set(err, RT_ERR_NOMEM, "out of memory for the evaluation");
	long links = 0;
	for (int f = 0; f < nframes && !rc; f++) {
		const double *sf = motion + (size_t)f * ns;
		int64_t t = (int64_t)((double)f * frame_time * 1e9);
		int64_t c0 = cpu_ns();
		rc = rt_retarget_frame(&rp, sf, fp, NULL);
		tp[f] = (double)(cpu_ns() - c0) * 1e-3;
		if (rc) {
			rt_err_set(err, rc, "frame %d: the position retargeter refused it", f);
			break;
		}
		rt_skel_fk(&rig->src, sf, pos, NULL, NULL);
		int n = rt_sensor_measure(&sensor, suit, (const double(*)[3])pos, m, RT_SUIT_MAX_MEAS);
		links += suit->npairs + suit->nnodes * suit->nanchors;
		rt_frame_stats st;
		c0 = cpu_ns();
		rc = rt_retarget_distances(&rd, m, n, t, fd, &st, err);
		td[f] = (double)(cpu_ns() - c0) * 1e-3;
		if (rc)
			break;
		out->solve_us_mean += st.solve_us;
		out->pairs_mean += st.pairs_measured;
		out->flips += st.flips_repaired;
		out->anchored_frames += st.anchored;
		rt_skel_fk(&rig->tgt, fp, jp, NULL, te);
		rt_rig_tgt_points(rig, (const double(*)[3])jp, (const double(*)[3])te, pp);
		rt_skel_fk(&rig->tgt, fd, jd, NULL, te);
		rt_rig_tgt_points(rig, (const double(*)[3])jd, (const double(*)[3])te, pd);
		fit_onto(np, (const double(*)[3])pd, (const double(*)[3])pp, pa);
		if (rt_metrics_any_mirrored(rig, (const double(*)[3])pp, (const double(*)[3])pa))
			out->mirrored_frames++;
		memcpy(hp + (size_t)f * nj, jp + j0, sizeof(double[3]) * (size_t)nj);
		memcpy(hd + (size_t)f * nj, jd + j0, sizeof(double[3]) * (size_t)nj);
		double e = 0;
		for (int j = j0; j < rig->tgt.njoints; j++)
			e += rt_v3dist(jp[j], jd[j]);
		un[f] = e / nj * metres_per_unit;
		al[f] = aligned_error(nj, (const double(*)[3])(jd + j0), (const double(*)[3])(jp + j0), out->joint_err + j0) *
			metres_per_unit;
	}
	if (!rc) {
		out->frames = nframes;
		out->blocked = links ? (double)sensor.blocked / (double)links : 0;
		for (int f = 0; f < nframes; f++) {
			out->aligned_mean += al[f] / nframes;
			out->unaligned_mean += un[f] / nframes;
		}
		out->solve_us_mean /= nframes;
		for (int j = 0; j < rig->tgt.njoints; j++)
			out->joint_err[j] *= metres_per_unit / nframes;
		out->pairs_mean /= nframes;
		qsort(al, (size_t)nframes, sizeof(double), cmp_double);
		qsort(un, (size_t)nframes, sizeof(double), cmp_double);
		int i95 = (int)(0.95 * (nframes - 1));
		out->aligned_p95 = al[i95];
		out->unaligned_p95 = un[i95];
		double *tt[2] = {tp, td}, *o2[2] = {out->pos_us, out->dist_us};
		for (int w = 0; w < 2; w++) {
			o2[w][2] = tt[w][0];
			if (nframes > 1) {
				qsort(tt[w] + 1, (size_t)nframes - 1, sizeof(double), cmp_double);
				o2[w][0] = tt[w][1 + (int)(0.5 * (nframes - 2))];
				o2[w][1] = tt[w][1 + (int)(0.99 * (nframes - 2))];
			}
		}
		/* jitter: mean second difference of the joints, ours / theirs */
		double ap = 0, ad = 0;
		for (int f = 2; f < nframes; f++)
			for (int j = 0; j < nj; j++) {
				const double *a0 = hp[(size_t)f * nj + j], *a1 = hp[(size_t)(f - 1) * nj + j],
					     *a2 = hp[(size_t)(f - 2) * nj + j];
				const double *b0 = hd[(size_t)f * nj + j], *b1 = hd[(size_t)(f - 1) * nj + j],
					     *b2 = hd[(size_t)(f - 2) * nj + j];
				double va[3], vb[3];
				for (int i = 0; i < 3; i++) {
					va[i] = a0[i] - 2 * a1[i] + a2[i];
					vb[i] = b0[i] - 2 * b1[i] + b2[i];
				}
				ap += rt_v3norm(va);
				ad += rt_v3norm(vb);
			}
		out->jitter_ratio = ap > 0 ? ad / ap : 1;
		/* the lag: ours at f against theirs at f - L, L in quarter
		 * frames (linear interpolation), after a rigid fit */
		double best = INFINITY;
		for (int l4 = 0; l4 <= 16; l4++) {
			double L = l4 / 4.0, e = 0;
			int cnt = 0;
			for (int f = 8; f < nframes; f += 1 + nframes / 2000) {
				double (*x)[3] = (double(*)[3])jp; /* scratch */
				int f0 = f - (int)ceil(L);
				double a = ceil(L) - L; /* weight of frame f0 + 1 */
				for (int j = 0; j < nj; j++)
					for (int i = 0; i < 3; i++)
						x[j][i] = (1 - a) * hp[(size_t)f0 * nj + j][i] +
							  a * hp[(size_t)(f0 + 1 < nframes ? f0 + 1 : f0) * nj + j][i];
				e += aligned_error(nj, (const double(*)[3])(hd + (size_t)f * nj),
						   (const double(*)[3])x, NULL);
				cnt++;
			}
			e = cnt ? e / cnt : 0;
			if (e < best - 1e-12) {
				best = e;
				out->latency_frames = L;
			}
		}
	}
	free(fp);
	free(fd);
	free(al);
	free(un);
	free(m);
	free(pos);
	free(jp);
	free(jd);
	free(te);
	free(pp);
	free(pd);
	free(pa);
	free(hp);
	free(hd);
	free(tp);
	free(td);
	rt_retargeter_free(&rp);
	rt_retargeter_free(&rd);
	return rc;
}
