#include "rt_sensor_model.h"

#include <math.h>
#include <string.h>
#include <strings.h>

#include "rt_math.h"

/* capsule radii (metres) and the UWB figures (see the header) */
#define UWB_R_TORSO 0.10
/* the path around a cylinder instead of through it: a diameter 2r becomes
 * half the circumference, pi r: (pi - 2) / 2 of the chord longer */
#define UWB_AROUND 0.5708
#define UWB_R_HEAD 0.09
#define UWB_R_LIMB 0.05
#define UWB_MIN_BONE 0.04 /* shorter bones (fingers, toes) are no capsule */
#define UWB_SIGMA_LO 0.01
#define UWB_SIGMA_HI 0.03
#define UWB_NLOS_NOISE 2.0
#define UWB_BURST_S 0.25
#define UWB_BAD_FRACTION 0.05
#define UWB_BAD_LOSS 1.0
#define UWB_BLOCKED_LOSS 0.2

int rt_noise_kind_parse(const char *s, rt_noise_kind *k, rt_err *err)
{
	if (s && strcmp(s, "gauss") == 0) {
		*k = RT_NOISE_GAUSS;
		return 0;
	}
	if (s && strcmp(s, "uwb") == 0) {
		*k = RT_NOISE_UWB;
		return 0;
	}
	return rt_err_set(err, RT_ERR_PARSE, "noise model '%s' is not gauss or uwb", s ? s : "");
}

const char *rt_noise_kind_name(rt_noise_kind k) { return k == RT_NOISE_UWB ? "uwb" : "gauss"; }

/* leaves below joint j (End Sites and childless joints) */
static int leaves(const rt_skeleton *s, int j)
{
	int n = 0, kids = 0;
	for (int c = j + 1; c < s->njoints; c++)
		if (s->joints[c].parent == j) {
			kids++;
			n += leaves(s, c);
		}
	return kids ? n : 1;
}

int rt_sensor_init(rt_sensor *m, const rt_suit *suit, const rt_skeleton *w,
		   const rt_noise_spec *spec, rt_err *err)
{
	memset(m, 0, sizeof *m);
	if (!(spec->sigma >= 0) || !isfinite(spec->sigma) || !(spec->dropout >= 0) ||
	    !(spec->dropout <= 1))
		return rt_err_set(err, RT_ERR_INVALID, "noise model: invalid noise or dropout");
	if (spec->kind == RT_NOISE_UWB &&
	    (!(spec->units_per_m > 0) || !isfinite(spec->units_per_m) || !(spec->frame_time > 0)))
		return rt_err_set(err, RT_ERR_INVALID,
				  "noise model uwb: needs the skeleton's units and the frame time");
	m->spec = *spec;
	rt_suit_rng_seed(&m->g, spec->seed);
	if (spec->kind != RT_NOISE_UWB)
		return 0;
	const double u = spec->units_per_m;
	/* the links' own noise, drawn from a stream of its own so that the
	 * frames' draws are the same whatever the layout's size */
	rt_suit_rng lg;
	rt_suit_rng_seed(&lg, spec->seed ^ 0x5eed5eed5eedull);
	for (int k = 0; k < RT_SENSOR_MAX_LINKS; k++)
		m->link_sigma[k] =
			u * (UWB_SIGMA_LO + (UWB_SIGMA_HI - UWB_SIGMA_LO) * rt_suit_rng_uniform(&lg));
	/* capsules: every bone of some length; the torso carries several
	 * limbs (3 leaves or more below it), the head is a leaf bone above
	 * the torso */
	for (int j = 0; j < w->njoints; j++) {
		const rt_joint *J = &w->joints[j];
		if (J->parent < 0)
			continue;
		double len = rt_v3norm(J->offset) / u;
		if (len < UWB_MIN_BONE)
			continue;
		double r = leaves(w, j) >= 3 ? UWB_R_TORSO : UWB_R_LIMB;
		if (r == UWB_R_LIMB && (strcasestr(J->name, "head") || strcasestr(J->name, "neck")))
			r = UWB_R_HEAD;
		m->cap[m->ncaps][0] = J->parent;
		m->cap[m->ncaps][1] = j;
		m->cap_r[m->ncaps] = r * u;
		m->ncaps++;
	}
	m->p_bg = spec->frame_time / UWB_BURST_S;
	if (m->p_bg > 1)
		m->p_bg = 1;
	m->p_gb = m->p_bg * UWB_BAD_FRACTION / (1 - UWB_BAD_FRACTION);
	(void)suit;
	return 0;
}

/* squared distance between segments p1-q1 and p2-q2 (Ericson, Real-Time
 * Collision Detection, 5.1.9) */
static double seg_seg2(const double *p1, const double *q1, const double *p2, const double *q2)
{
	double d1[3], d2[3], r[3];
	rt_v3sub(d1, q1, p1);
	rt_v3sub(d2, q2, p2);
	rt_v3sub(r, p1, p2);
	double a = rt_v3dot(d1, d1), e = rt_v3dot(d2, d2), f = rt_v3dot(d2, r);
	double s, t;
	if (a <= 1e-18 && e <= 1e-18) {
		return rt_v3dot(r, r);
	} else if (a <= 1e-18) {
		s = 0;
		t = fmin(fmax(f / e, 0), 1);
	} else {
		double c = rt_v3dot(d1, r);
		if (e <= 1e-18) {
			t = 0;
			s = fmin(fmax(-c / a, 0), 1);
		} else {
			double b = rt_v3dot(d1, d2), den = a * e - b * b;
			s = den > 0 ? fmin(fmax((b * f - c * e) / den, 0), 1) : 0;
			t = (b * s + f) / e;
			if (t < 0) {
				t = 0;
				s = fmin(fmax(-c / a, 0), 1);
			} else if (t > 1) {
				t = 1;
				s = fmin(fmax((b - c) / a, 0), 1);
			}
		}
	}
	double c1[3], c2[3];
	rt_v3axpy(c1, p1, s, d1);
	rt_v3axpy(c2, p2, t, d2);
	return rt_v3dist(c1, c2) * rt_v3dist(c1, c2);
}

/* The excess path of a link from A (joint ja, -1 for an anchor) to B
 * (joint jb): the chords it cuts through the capsules of the true pose,
 * the bones the link's ends sit on left out. 0: line of sight. */
static double blocked_by(const rt_sensor *m, const double (*pos)[3], const double *A, int ja,
			 const double *B, int jb)
{
	double extra = 0;
	for (int c = 0; c < m->ncaps; c++) {
		int j0 = m->cap[c][0], j1 = m->cap[c][1];
		if (j0 == ja || j1 == ja || j0 == jb || j1 == jb)
			continue;
		double r = m->cap_r[c];
		/* a node inside a capsule is worn on it, not behind it */
		if (seg_seg2(A, A, pos[j0], pos[j1]) < r * r || seg_seg2(B, B, pos[j0], pos[j1]) < r * r)
			continue;
		double d2 = seg_seg2(A, B, pos[j0], pos[j1]);
		if (d2 < r * r)
			extra += UWB_AROUND * 2 * sqrt(r * r - d2);
	}
	return extra;
}

static int uwb_one(rt_sensor *m, double truth, double extra, double sig, int bad, int a, int b,
		   rt_dist_meas *out)
{
	double u1 = rt_suit_rng_uniform(&m->g), u2 = rt_suit_rng_uniform(&m->g);
	double n = rt_suit_rng_gauss(&m->g);
	if (extra > 0)
		m->blocked++;
	int lost = u1 < m->spec.dropout || (bad && u2 < UWB_BAD_LOSS) ||
		   (!bad && extra > 0 && u2 < UWB_BLOCKED_LOSS);
	if (bad && lost)
		m->lost_burst++;
	if (lost)
		return 0;
	double d = truth + extra + (extra > 0 ? UWB_NLOS_NOISE : 1) * sig * n;
	out->a = a;
	out->b = b;
	out->d = d > 0 ? d : 0;
	out->conf = 1;
	return 1;
}

int rt_sensor_measure(rt_sensor *m, const rt_suit *s, const double (*pos)[3], rt_dist_meas *out,
		      int cap)
{
	if (m->spec.kind != RT_NOISE_UWB)
		return rt_suit_measure(s, pos, m->spec.sigma, m->spec.dropout, &m->g, out, cap);
	/* the nodes' burst states */
	for (int i = 0; i < s->nnodes; i++) {
		double u = rt_suit_rng_uniform(&m->g);
		if (m->node_bad[i])
			m->node_bad[i] = !(u < m->p_bg);
		else
			m->node_bad[i] = u < m->p_gb;
	}
	int n = 0, link = 0;
	for (int k = 0; k < s->npairs; k++, link++) {
		int na = s->pair[k][0], nb = s->pair[k][1];
		int ja = s->node_joint[na], jb = s->node_joint[nb];
		double t = rt_v3dist(pos[ja], pos[jb]);
		double extra = blocked_by(m, pos, pos[ja], ja, pos[jb], jb);
		if (n < cap)
			n += uwb_one(m, t, extra, m->link_sigma[link], m->node_bad[na] || m->node_bad[nb],
				     ja, jb, &out[n]);
	}
	for (int k = 0; k < s->nanchors; k++)
		for (int i = 0; i < s->nnodes; i++, link++) {
			int j = s->node_joint[i];
			double t = rt_v3dist(pos[j], s->anchor[k]);
			double extra = blocked_by(m, pos, s->anchor[k], -1, pos[j], j);
			if (n < cap)
				n += uwb_one(m, t, extra, m->link_sigma[link], m->node_bad[i], j,
					     RT_ANCHOR_NODE(k), &out[n]);
		}
	return n;
}
