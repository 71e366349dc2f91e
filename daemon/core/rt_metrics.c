#include "rt_metrics.h"

#include <stdlib.h>
#include <string.h>

#include "rt_math.h"
#include "rt_pose.h"
#include "rt_solver.h"

/* A contact: a pair at least two bones apart (three points on its path)
 * whose source normalised distance is below this. */
#define RT_CLOSE_ND 0.1

int rt_metrics_init(rt_metrics *m, const rt_rig *rig, rt_err *err)
{
	memset(m, 0, sizeof *m);
	m->rig = rig;
	m->hist = calloc(RT_METRICS_BINS, sizeof *m->hist);
	m->prev = calloc((size_t)rig->np, sizeof *m->prev);
	if (!m->hist || !m->prev) {
		rt_metrics_free(m);
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for metrics");
	}
	return 0;
}

void rt_metrics_free(rt_metrics *m)
{
	free(m->hist);
	free(m->prev);
	m->hist = NULL;
	m->prev = NULL;
}

static int bin_of(double e)
{
	int b = (int)(e / RT_METRICS_BIN);
	if (b < 0)
		b = 0;
	if (b >= RT_METRICS_BINS)
		b = RT_METRICS_BINS - 1;
	return b;
}

/* Offset of b from the line through a and c (0 when a = c). */
static void line_offset(const double a[3], const double b[3], const double c[3], double e[3])
{
	double ac[3], ab[3];
	rt_v3sub(ac, c, a);
	rt_v3sub(ab, b, a);
	double l2 = rt_v3dot(ac, ac);
	if (!(l2 > 0)) {
		rt_v3copy(e, ab);
		return;
	}
	rt_v3axpy(e, ab, -rt_v3dot(ab, ac) / l2, ac);
}

int rt_metrics_wrong_way(const rt_rig *rig, int h, const double (*src)[3],
			 const double (*out)[3])
{
	const int *k = rig->hinge[h];
	double es[3], eo[3];
	line_offset(src[k[0]], src[k[1]], src[k[2]], es);
	line_offset(out[k[0]], out[k[1]], out[k[2]], eo);
	double ls = rt_v3dist(src[k[0]], src[k[1]]), lo = rt_v3dist(out[k[0]], out[k[1]]);
	double ns = rt_v3norm(es), no = rt_v3norm(eo);
	if (!(ns > RT_WRONG_BEND * ls) || !(no > RT_WRONG_BEND * lo))
		return 0;
	return rt_v3dot(es, eo) < RT_WRONG_COS * ns * no;
}

int rt_metrics_any_mirrored(const rt_rig *rig, const double (*src)[3],
			    const double (*out)[3])
{
	for (int i = 0; i < rig->nlimbs; i++)
		if (rt_metrics_wrong_way(rig, rig->limb[i], src, out))
			return 1;
	return 0;
}

void rt_metrics_add(rt_metrics *m, const double (*src)[3],
		    const double (*out)[3])
{
	const rt_rig *rig = m->rig;
	const int n = rig->np;
	for (int u = 0, k = 0; u < n; u++)
		for (int v = u + 1; v < n; v++, k++) {
			double ts = rig->tau_src[k], tt = rig->tau_tgt[k];
			if (ts <= 0 || tt <= 0)
				continue;
			double ns = rt_v3dist(src[u], src[v]) / ts;
			double no = rt_v3dist(out[u], out[v]) / tt;
			double e = fabs(no - ns);
			double w = rig->omega[k];
			m->all_sum += w * e;
			m->all_wsum += w;
			m->hist[bin_of(e)][1] += w;
			if (rig->path_pts[k] >= 3 && ns < RT_CLOSE_ND) {
				m->close_sum += e;
				m->close_n++;
				m->hist[bin_of(e)][0] += 1;
			}
		}
	for (int p = 0; p < n; p++) {
		int q = rig->pt_parent[p];
		if (q < 0 || rig->pt_len_tgt[p] <= 0)
			continue;
		double l = rt_v3dist(out[p], out[q]);
		double e = fabs(l - rig->pt_len_tgt[p]) / rig->pt_len_tgt[p];
		if (e > m->bone_err_max)
			m->bone_err_max = e;
	}
	if (m->frames >= 2) {
		double fs = 0, fo = 0;
		for (int p = 0; p < n; p++) {
			double a[3];
			for (int i = 0; i < 3; i++)
				a[i] = src[p][i] - 2 * m->prev[p][0][i] +
				       m->prev[p][1][i];
			fs += rt_v3norm(a);
			for (int i = 0; i < 3; i++)
				a[i] = out[p][i] - 2 * m->prev[p][2][i] +
				       m->prev[p][3][i];
			fo += rt_v3norm(a);
		}
		m->acc_src += fs;
		m->acc_out += fo;
		m->acc_n++;
		if (fo > RT_POP_RATIO * fs)
			m->pops++;
		if (fs > 0 && fo / fs > m->pop_max)
			m->pop_max = fo / fs;
	}
	for (int p = 0; p < n; p++) {
		rt_v3copy(m->prev[p][1], m->prev[p][0]);
		rt_v3copy(m->prev[p][0], src[p]);
		rt_v3copy(m->prev[p][3], m->prev[p][2]);
		rt_v3copy(m->prev[p][2], out[p]);
	}
	if (rt_metrics_any_mirrored(rig, src, out))
		m->mirrored++;
	m->frames++;
}

static double quantile(const double (*hist)[2], int col, double total,
		       double q)
{
	if (total <= 0)
		return 0;
	double acc = 0;
	for (int b = 0; b < RT_METRICS_BINS; b++) {
		acc += hist[b][col];
		if (acc >= q * total)
			return (b + 0.5) * RT_METRICS_BIN;
	}
	return RT_METRICS_BINS * RT_METRICS_BIN;
}

void rt_metrics_result(const rt_metrics *m, rt_quality *q)
{
	memset(q, 0, sizeof *q);
	q->frames = m->frames;
	q->close_samples = m->close_n;
	if (m->close_n) {
		q->close_mean = m->close_sum / (double)m->close_n;
		q->close_p95 = quantile((const double(*)[2])m->hist, 0,
					(double)m->close_n, 0.95);
	}
	if (m->all_wsum > 0) {
		q->all_mean = m->all_sum / m->all_wsum;
		q->all_p95 = quantile((const double(*)[2])m->hist, 1,
				      m->all_wsum, 0.95);
	}
	q->bone_err_max = m->bone_err_max;
	q->jitter_ratio = m->acc_src > 0 ? m->acc_out / m->acc_src : 1.0;
	q->mirrored_frames = m->mirrored;
	q->pop_frames = m->pops;
	q->pop_max = m->pop_max;
}
