#include "rt_pose.h"

#include <string.h>

#include "rt_math.h"

/* ------------------------------------------------------------- alignment */

static double fit(int n, const double (*a)[3], const double (*b)[3],
		  double q[4])
{
	rt_best_rotation(n, a, b, NULL, q);
	double r = 0;
	for (int i = 0; i < n; i++) {
		double v[3];
		rt_qrot(v, q, a[i]);
		rt_v3sub(v, v, b[i]);
		r += rt_v3dot(v, v);
	}
	return r;
}

static int limbs_wrong(const rt_rig *rig, const double (*a)[3], const double q[4],
		       const double (*b)[3]);

/* Where a (centred) lands once rotated by q and its root put on root. */
static void place(int n, const double (*a)[3], const double q[4], const double root[3],
		  double (*y)[3])
{
	double r0[3], shift[3];
	rt_qrot(r0, q, a[0]);
	rt_v3sub(shift, root, r0);
	for (int i = 0; i < n; i++) {
		rt_qrot(y[i], q, a[i]);
		rt_v3add(y[i], y[i], shift);
	}
}

static double dist2(int n, const double (*a)[3], const double (*b)[3])
{
	double s = 0;
	for (int i = 0; i < n; i++) {
		double v[3];
		rt_v3sub(v, a[i], b[i]);
		s += rt_v3dot(v, v);
	}
	return s;
}

int rt_pose_align(const rt_rig *rig, const double (*p)[3], const double (*ref)[3],
		  double (*x)[3])
{
	const int n = rig->np;
	/* Uniform weights: weighting the points near the root more
	 * (omega(root, p)^k, k = 2..16) changed neither the jitter nor the
	 * contacts measurably. */
	double cx[3] = {0, 0, 0}, cp[3] = {0, 0, 0};
	for (int i = 0; i < n; i++) {
		rt_v3add(cx, cx, x[i]);
		rt_v3add(cp, cp, p[i]);
	}
	rt_v3scale(cx, cx, 1.0 / n);
	rt_v3scale(cp, cp, 1.0 / n);
	double a[RT_MAX_POINTS][3], m[RT_MAX_POINTS][3], b[RT_MAX_POINTS][3];
	for (int i = 0; i < n; i++) {
		rt_v3sub(a[i], x[i], cx);
		rt_v3sub(b[i], p[i], cp);
		rt_v3set(m[i], -a[i][0], a[i][1], a[i][2]);
	}
	double q[4], qm[4];
	double r = fit(n, (const double(*)[3])a, (const double(*)[3])b, q);
	int flipped = 0;
	/* The EDM cannot tell a pose from its mirror image; a proper rotation
	 * can never undo a reflection, so compare the two fits. The factor
	 * keeps noise on a near-symmetric pose from toggling it. */
	double spread = 0;
	for (int i = 0; i < n; i++)
		spread += rt_v3dot(b[i], b[i]);
	/* When the pose already fits within 5% rms, its mirror image cannot
	 * be a meaningfully better fit: skip the second fit (the common case) */
	double rm = r < 0.0025 * spread ? r
					: fit(n, (const double(*)[3])m, (const double(*)[3])b, qm);
	/* ... and never when the mirror image bends more elbows and knees
	 * the wrong way than the pose does (the solve keeps them on the
	 * source's side: README "Bend sides") */
	if (rm < 0.5 * r && limbs_wrong(rig, (const double(*)[3])m, qm, (const double(*)[3])b) <=
				    limbs_wrong(rig, (const double(*)[3])a, q, (const double(*)[3])b))
		flipped = 1;
	double root[3];
	rt_v3scale(root, p[0], rig->leg_ratio);
	if (flipped && ref) {
		/* ... nor when the pose the solve started from (the previous
		 * frame's, moved by the source's motion) is nearer the pose
		 * than its mirror image. A warm solve moves continuously from
		 * that start, and a reflection is no continuous motion; with
		 * other proportions than the source's (long arms in a bow) no
		 * pose fits the source well, and the mirror image fitting it
		 * better is chance: taking it was a pop (README "Bend sides"). */
		double ya[RT_MAX_POINTS][3], ym[RT_MAX_POINTS][3];
		place(n, (const double(*)[3])a, q, root, ya);
		place(n, (const double(*)[3])m, qm, root, ym);
		if (!(dist2(n, (const double(*)[3])ym, ref) < dist2(n, (const double(*)[3])ya, ref)))
			flipped = 0;
	}
	if (flipped) {
		memcpy(a, m, sizeof(double[3]) * (size_t)n);
		rt_qcopy(q, qm);
	}
	place(n, (const double(*)[3])a, q, root, x);
	return flipped;
}

/* ----------------------------------------------------------------- limbs */

/* Perpendicular offset of b from the line a-c; returns its length relative
 * to the shorter bone, or 0 when the limb is folded onto itself. */
static double bend(const double a[3], const double b[3], const double c[3],
		   double e[3])
{
	double ac[3], ab[3], bc[3];
	rt_v3sub(ac, c, a);
	rt_v3sub(ab, b, a);
	rt_v3sub(bc, c, b);
	double l = rt_v3norm(ac);
	double s = fmin(rt_v3norm(ab), rt_v3norm(bc));
	if (l <= 1e-9 * s || s <= 0) {
		rt_v3set(e, 0, 0, 0);
		return 0;
	}
	rt_v3scale(ac, ac, 1.0 / l);
	rt_v3axpy(e, ab, -rt_v3dot(ab, ac), ac);
	return rt_v3norm(e) / s;
}

/* A bend counts once the middle point sits this far off the line through
 * its neighbours (relative to the shorter bone; 0.25 is about 15 degrees
 * of flexion for equal bones). */
#define RT_BEND_MIN 0.25
/* and is mirrored when the two bend directions are more than 120 degrees
 * apart. */
#define RT_MIRROR_COS (-0.5)

int rt_hinge_mirrored(const rt_rig *rig, int h, const double (*p)[3],
		      const double (*x)[3])
{
	const int *k = rig->hinge[h];
	double ep[3], ex[3];
	double sp = bend(p[k[0]], p[k[1]], p[k[2]], ep);
	double sx = bend(x[k[0]], x[k[1]], x[k[2]], ex);
	if (sp < RT_BEND_MIN || sx < RT_BEND_MIN)
		return 0;
	return rt_v3dot(ep, ex) < RT_MIRROR_COS * rt_v3norm(ep) * rt_v3norm(ex);
}

/* Elbows and knees of a (rotated by q) bent the other way from b's. */
static int limbs_wrong(const rt_rig *rig, const double (*a)[3], const double q[4],
		       const double (*b)[3])
{
	double y[RT_MAX_POINTS][3];
	for (int i = 0; i < rig->np; i++)
		rt_qrot(y[i], q, a[i]);
	int n = 0;
	for (int i = 0; i < rig->nlimbs; i++)
		n += rt_hinge_mirrored(rig, rig->limb[i], b, (const double(*)[3])y);
	return n;
}

int rt_pose_repair_limbs(const rt_rig *rig, const double (*p)[3],
			 double (*x)[3])
{
	int fixed = 0;
	for (int h = 0; h < rig->nhinges; h++) {
		if (!rt_hinge_mirrored(rig, h, p, (const double(*)[3])x))
			continue;
		const int *k = rig->hinge[h];
		double u[3], ab[3];
		rt_v3sub(u, x[k[2]], x[k[0]]);
		rt_v3normalize(u);
		rt_v3sub(ab, x[k[1]], x[k[0]]);
		/* b' = a + 2 (ab.u) u - ab : half a turn about the a-c axis */
		double t = 2 * rt_v3dot(ab, u);
		for (int i = 0; i < 3; i++)
			x[k[1]][i] = x[k[0]][i] + t * u[i] - ab[i];
		fixed++;
	}
	return fixed;
}

/* ------------------------------------------------------------- rotations */

/* Source forward kinematics (positions and global rotations) and local
 * rotations, indexed by source joint. */
typedef struct src_fk {
	double pos[RT_MAX_JOINTS][3];
	double rot[RT_MAX_JOINTS][4];
	double loc[RT_MAX_JOINTS][4];
	double tr[RT_MAX_JOINTS][3];
} src_fk;

static void source_fk(const rt_skeleton *s, const double *frame, src_fk *f)
{
	for (int j = 0; j < s->njoints; j++) {
		const rt_joint *J = &s->joints[j];
		if (frame) {
			rt_joint_local(J, frame, f->tr[j], f->loc[j]);
		} else {
			rt_v3copy(f->tr[j], J->offset);
			rt_qident(f->loc[j]);
		}
		if (J->parent < 0) {
			rt_v3copy(f->pos[j], f->tr[j]);
			rt_qcopy(f->rot[j], f->loc[j]);
		} else {
			double v[3];
			rt_qrot(v, f->rot[J->parent], f->tr[j]);
			rt_v3add(f->pos[j], f->pos[J->parent], v);
			rt_qmul(f->rot[j], f->rot[J->parent], f->loc[j]);
		}
	}
}

/* Write the local transform (t, q) of target joint j into frame. */
static void put_local(const rt_joint *J, const double t[3], const double q[4],
		      double *frame)
{
	for (int c = 0; c < J->nchan; c++)
		if (J->chan[c] <= RT_CH_ZPOS)
			frame[J->chan_base + c] = t[J->chan[c]];
	rt_joint_set_rotation(J, q, frame);
}

/* Rotation about unit axis u taking the component of m orthogonal to u as
 * close as possible to that of n, scaled by weight. */
static void twist_towards(const double u[3], const double m[3],
			  const double n[3], double weight, double q[4])
{
	double mp[3], np_[3], c[3];
	rt_v3axpy(mp, m, -rt_v3dot(m, u), u);
	rt_v3axpy(np_, n, -rt_v3dot(n, u), u);
	rt_v3cross(c, mp, np_);
	double ang = atan2(rt_v3dot(c, u), rt_v3dot(mp, np_));
	rt_qaxis(q, u, weight * ang);
}

static double smooth01(double x)
{
	if (x <= 0)
		return 0;
	if (x >= 1)
		return 1;
	return x * x * (3 - 2 * x);
}

void rt_pose_rotations(const rt_rig *rig, const double *src_frame,
		       const double (*x)[3], double *tgt_frame)
{
	const rt_skeleton *t = &rig->tgt;
	const rt_skeleton *s = &rig->src;
	src_fk sf;
	source_fk(s, src_frame, &sf);

	double G[RT_MAX_JOINTS][4], P[RT_MAX_JOINTS][3];
	for (int j = 0; j < t->njoints; j++) {
		const rt_joint *J = &t->joints[j];
		const int sj = rig->map[j];
		double Gp[4], Pp[3] = {0, 0, 0};
		if (J->parent >= 0) {
			rt_qcopy(Gp, G[J->parent]);
			rt_v3copy(Pp, P[J->parent]);
		} else {
			rt_qident(Gp);
		}
		double tl[3];
		if (rig->dummy_root && j == 0) {
			rt_v3copy(tl, sf.tr[sj]);
			rt_v3copy(P[j], tl);
			rt_qcopy(G[j], sf.loc[sj]);
			put_local(J, tl, sf.loc[sj], tgt_frame);
			continue;
		}
		if (j == rig->root) {
			rt_v3copy(P[j], x[0]);
			double d[3], gi[4];
			rt_v3sub(d, P[j], Pp);
			rt_qconj(gi, Gp);
			rt_qrot(tl, gi, d);
		} else {
			double v[3];
			rt_qrot(v, Gp, J->offset);
			rt_v3add(P[j], Pp, v);
			rt_v3copy(tl, J->offset);
		}

		/* base: the source's local rotation under our parent */
		double base[4];
		rt_qmul(base, Gp, sf.loc[sj]);
		rt_qnormalize(base);

		/* aims: the EDM edges leaving this joint, its own child bones
		 * and those of zero-length children that sit on it (CMU's
		 * Hips -> LHipJoint -> LeftUpLeg): a rest vector in our frame
		 * (through the merged joints' source rotations) and where the
		 * solve put its end */
		double rest[RT_MAX_POINTS][3], aim[RT_MAX_POINTS][3];
		double wt[RT_MAX_POINTS];
		int aim_pt[RT_MAX_POINTS];
		int na = 0;
		int stk[RT_MAX_JOINTS];
		double stq[RT_MAX_JOINTS][4];
		int ns = 1;
		stk[0] = j;
		rt_qident(stq[0]);
		while (ns > 0) {
			ns--;
			const int m = stk[ns];
			double qm[4];
			rt_qcopy(qm, stq[ns]);
			const rt_joint *M = &t->joints[m];
			if (M->has_end) {
				for (int q = 0; q < rig->np; q++)
					if (rig->pt_end[q] && rig->pt_joint[q] == m) {
						rt_qrot(rest[na], qm, M->end_offset);
						rt_v3sub(aim[na], x[q], P[j]);
						aim_pt[na++] = q;
					}
			}
			for (int k = m + 1; k < t->njoints; k++) {
				if (t->joints[k].parent != m)
					continue;
				int pk = rig->joint_pt[k];
				if (pk >= 0 && rig->pt_joint[pk] == k) {
					rt_qrot(rest[na], qm, t->joints[k].offset);
					rt_v3sub(aim[na], x[pk], P[j]);
					aim_pt[na++] = pk;
				} else if (pk >= 0 && ns < RT_MAX_JOINTS) {
					/* merged: look through it */
					stk[ns] = k;
					rt_qmul(stq[ns], qm, sf.loc[rig->map[k]]);
					ns++;
				}
			}
		}

		double g[4];
		rt_qcopy(g, base);
		if (na == 1) {
			/* swing: shortest arc from where the source rotation
			 * would put the bone to where the solve put it */
			double v[3], sw[4];
			rt_qrot(v, base, rest[0]);
			rt_qfrom_to(sw, v, aim[0]);
			rt_qmul(g, sw, base);
			/* twist from the limb plane, when the child continues
			 * the chain to exactly one further point */
			int pc = aim_pt[0];
			int pg = -1;
			if (!rig->pt_end[pc] && rig->pt_nchild[pc] == 1)
				for (int q = pc + 1; q < rig->np; q++)
					if (rig->pt_parent[q] == pc) {
						pg = q;
						break;
					}
			if (pg >= 0) {
				/* solved bend normal */
				double b1[3], b2[3], ns[3];
				rt_v3copy(b1, aim[0]);
				rt_v3sub(b2, x[pg], x[pc]);
				rt_v3cross(ns, b1, b2);
				double l1 = rt_v3norm(b1), l2 = rt_v3norm(b2);
				double sin_s = l1 > 0 && l2 > 0 ? rt_v3norm(ns) / (l1 * l2) : 0;
				/* source bend normal, in the source joint frame */
				int sc = rig->map[rig->pt_joint[pc]];
				int sg = rig->pt_end[pg] ? -1 : rig->map[rig->pt_joint[pg]];
				double s1[3], s2[3], nsrc[3];
				rt_v3sub(s1, sf.pos[sc], sf.pos[sj]);
				if (sg >= 0) {
					rt_v3sub(s2, sf.pos[sg], sf.pos[sc]);
				} else {
					double e[3];
					rt_qrot(e, sf.rot[sc], s->joints[sc].end_offset);
					rt_v3copy(s2, e);
				}
				rt_v3cross(nsrc, s1, s2);
				double m1 = rt_v3norm(s1), m2 = rt_v3norm(s2);
				double sin_src = m1 > 0 && m2 > 0 ? rt_v3norm(nsrc) / (m1 * m2) : 0;
				double wgt = smooth01((fmin(sin_s, sin_src) - 0.05) / 0.15);
				if (wgt > 0) {
					double gsi[4], nloc[3], m[3], u[3], tw[4];
					rt_qconj(gsi, sf.rot[sj]);
					rt_qrot(nloc, gsi, nsrc);
					rt_qrot(m, g, nloc);
					rt_v3copy(u, aim[0]);
					rt_v3normalize(u);
					twist_towards(u, m, ns, wgt, tw);
					rt_qmul(g, tw, g);
				}
			}
		} else if (na >= 2) {
			/* several bones: best rotation of the rest directions
			 * (as the source rotation places them) onto the aims */
			for (int i = 0; i < na; i++) {
				wt[i] = rt_v3norm(rest[i]);
				rt_qrot(rest[i], base, rest[i]);
				rt_v3normalize(rest[i]);
				rt_v3normalize(aim[i]);
			}
			double d[4];
			rt_best_rotation(na, (const double(*)[3])rest,
					 (const double(*)[3])aim, wt, d);
			rt_qmul(g, d, base);
		}
		rt_qnormalize(g);
		rt_qcopy(G[j], g);
		double gi[4], loc[4];
		rt_qconj(gi, Gp);
		rt_qmul(loc, gi, g);
		rt_qnormalize(loc);
		put_local(J, tl, loc, tgt_frame);
	}
}

void rt_pose_transfer(const rt_rig *rig, const double *src_frame,
		      double *tgt_frame)
{
	const rt_skeleton *t = &rig->tgt;
	src_fk sf;
	source_fk(&rig->src, src_frame, &sf);
	double G[RT_MAX_JOINTS][4], P[RT_MAX_JOINTS][3];
	for (int j = 0; j < t->njoints; j++) {
		const rt_joint *J = &t->joints[j];
		const int sj = rig->map[j];
		double tl[3];
		if (j == rig->root) {
			double root[3], d[3], gi[4];
			rt_v3scale(root, sf.pos[sj], rig->leg_ratio);
			if (J->parent >= 0) {
				rt_v3sub(d, root, P[J->parent]);
				rt_qconj(gi, G[J->parent]);
				rt_qrot(tl, gi, d);
			} else {
				rt_v3copy(tl, root);
			}
		} else if (rig->dummy_root && j == 0) {
			rt_v3copy(tl, sf.tr[sj]);
		} else {
			rt_v3copy(tl, J->offset);
		}
		if (J->parent >= 0) {
			double v[3];
			rt_qrot(v, G[J->parent], tl);
			rt_v3add(P[j], P[J->parent], v);
			rt_qmul(G[j], G[J->parent], sf.loc[sj]);
		} else {
			rt_v3copy(P[j], tl);
			rt_qcopy(G[j], sf.loc[sj]);
		}
		put_local(J, tl, sf.loc[sj], tgt_frame);
	}
}
