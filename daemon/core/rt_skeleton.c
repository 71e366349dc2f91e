/* retargetd core: skeleton queries, local transforms, forward kinematics and
 * quaternion -> Euler encoding for BVH channel layouts.
 *
 * Conventions (shared with rt_bvh.c and everything downstream):
 *  - Angles in a frame are degrees; quaternions are (w, x, y, z).
 *  - Rotation channels compose in file order, intrinsic: the layout
 *    "Zrotation Xrotation Yrotation" means R = Rz * Rx * Ry, i.e. the
 *    rightmost channel is applied to the vector first.
 *  - Position channels replace the OFFSET axis by axis. A joint whose
 *    layout has only Xposition keeps the Y and Z of its OFFSET. This holds
 *    for the root too: a root with position channels ignores its OFFSET on
 *    those axes (CMU roots have OFFSET 0 0 0; Bandai's Hips carries the
 *    world translation in its channels, not on top of its OFFSET).
 */
#include "rt_skeleton.h"

#include <math.h>
#include <string.h>

#include "rt_math.h"

#define DEG2RAD (M_PI / 180.0)
#define RAD2DEG (180.0 / M_PI)

int rt_skel_find(const rt_skeleton *s, const char *name)
{
	int i;

	for (i = 0; i < s->njoints; i++)
		if (strcmp(s->joints[i].name, name) == 0)
			return i;
	return -1;
}

int rt_joint_has_pos(const rt_joint *j)
{
	int k;

	for (k = 0; k < j->nchan; k++)
		if (j->chan[k] <= RT_CH_ZPOS)
			return 1;
	return 0;
}

/* Unit quaternion of angle rad about basis axis ax (0 = X, 1 = Y, 2 = Z). */
static void axis_quat(double q[4], int ax, double rad)
{
	q[0] = cos(0.5 * rad);
	q[1] = q[2] = q[3] = 0;
	q[1 + ax] = sin(0.5 * rad);
}

/* frame == NULL gives the rest pose: the OFFSET and no rotation. */
void rt_joint_local(const rt_joint *j, const double *frame, double t[3],
		    double q[4])
{
	int k;

	rt_v3copy(t, j->offset);
	rt_qident(q);
	if (!frame)
		return;
	for (k = 0; k < j->nchan; k++) {
		double v = frame[j->chan_base + k];
		int c = j->chan[k];
		if (c <= RT_CH_ZPOS) {
			t[c] = v;
		} else if (c <= RT_CH_ZROT) {
			double r[4];
			axis_quat(r, c - RT_CH_XROT, v * DEG2RAD);
			rt_qmul(q, q, r); /* intrinsic: new axis on the right */
		}
	}
}

void rt_skel_fk(const rt_skeleton *s, const double *frame, double (*pos)[3],
		double (*rot)[4], double (*end)[3])
{
	/* Globals of every joint are needed for the children even when the
	 * caller asks for none of them; the stack keeps FK allocation-free. */
	double gp[RT_MAX_JOINTS][3], gq[RT_MAX_JOINTS][4];
	int n = s->njoints < RT_MAX_JOINTS ? s->njoints : RT_MAX_JOINTS;
	int i;

	for (i = 0; i < n; i++) {
		const rt_joint *j = &s->joints[i];
		double t[3], q[4];
		int p = j->parent;

		rt_joint_local(j, frame, t, q);
		if (p < 0 || p >= i) { /* root (or a broken link: treat so) */
			rt_v3copy(gp[i], t);
			rt_qcopy(gq[i], q);
		} else {
			double d[3];
			rt_qrot(d, gq[p], t);
			rt_v3add(gp[i], gp[p], d);
			rt_qmul(gq[i], gq[p], q);
			/* Keep long chains from drifting off unit length. */
			rt_qnormalize(gq[i]);
		}
		if (pos)
			rt_v3copy(pos[i], gp[i]);
		if (rot)
			rt_qcopy(rot[i], gq[i]);
		if (end) {
			if (j->has_end) {
				double d[3];
				rt_qrot(d, gq[i], j->end_offset);
				rt_v3add(end[i], gp[i], d);
			} else {
				rt_v3copy(end[i], gp[i]);
			}
		}
	}
}

/* Wrap radians to degrees in [-180, 180]. */
static double wrap_deg(double rad)
{
	double d = remainder(rad * RAD2DEG, 360.0);

	return d == 0 ? 0.0 : d; /* no "-0.000000" in written files */
}

/* R = R_i(a) R_j(b) R_k(c) for distinct axes (i, j, k): exact
 * decomposition, b in [-90, 90]. s is +1 for the cyclic orders XYZ, YZX,
 * ZXY and -1 for the others.
 *
 * b comes from atan2 rather than asin, so no argument can leave [-1, 1].
 * Near gimbal lock (cos b -> 0) a is ill-determined, so c is not computed
 * independently but from N = R_i(-a) R = R_j(b) R_k(c): whatever a turns
 * out to be, c absorbs the difference and the triple reproduces R to
 * rounding error, at b = +-90 exactly as well. (Approach of M. Day,
 * "Extracting Euler angles from a rotation matrix", generalised to all six
 * orders.) */
static void tait_bryan(const double m[9], int i, int j, int k, double ang[3])
{
	int s = ((j - i + 3) % 3 == 1) ? 1 : -1;
#define M(r, c) m[3 * (r) + (c)]
	double a = atan2(-s * M(j, k), M(k, k));
	double cb = hypot(M(i, i), M(i, j));
	double b = atan2(s * M(i, k), cb);
	double ca = cos(a), sa = sin(a);
	double c = atan2(s * ca * M(j, i) + sa * M(k, i),
			 ca * M(j, j) + s * sa * M(k, j));
#undef M
	ang[0] = a;
	ang[1] = b;
	ang[2] = c;
}

/* R = R_i(a) R_j(b) R_i(c), i != j (proper Euler, e.g. ZXZ): exact, b in
 * [0, 180], with k the third axis and s the parity of (i, j, k). Same
 * construction as tait_bryan: c is derived from a, so the gimbal cases
 * b = 0 and b = 180 reproduce R too. */
static void proper_euler(const double m[9], int i, int j, double ang[3])
{
	int k = 3 - i - j;
	int s = ((j - i + 3) % 3 == 1) ? 1 : -1;
#define M(r, c) m[3 * (r) + (c)]
	double b = atan2(hypot(M(i, j), M(i, k)), M(i, i));
	double a = atan2(M(j, i), -s * M(k, i));
	double ca = cos(a), sa = sin(a);
	double c = atan2(-s * (ca * M(j, k) + s * sa * M(k, k)),
			 ca * M(j, j) + s * sa * M(k, j));
#undef M
	ang[0] = a;
	ang[1] = b;
	ang[2] = c;
}

/* Closest R_a1(alpha) R_a2(beta) to q for distinct axes a1, a2: maximise
 * |<q, qa(alpha) qb(beta)>|. Writing qa = (ca, sa A), qb = (cb, sb B) with
 * half angles, the product is ca cb + sa cb A + ca sb B + sa sb (A x B), so
 * the inner product is u^T M v with u = (ca, sa), v = (cb, sb) and
 * M = [q_w q_B; q_A e q_C] (e = sign of A x B along the third axis C). The
 * optimum is M's top singular pair. */
static void two_axis(const double q[4], int a1, int a2, double ang[2])
{
	int c = 3 - a1 - a2;
	double e = ((a2 - a1 + 3) % 3 == 1) ? 1.0 : -1.0;
	double m00 = q[0], m01 = q[1 + a2], m10 = q[1 + a1], m11 = e * q[1 + c];
	/* Top eigenvector of M^T M = [p r; r t] is at angle psi. */
	double p = m00 * m00 + m10 * m10, t = m01 * m01 + m11 * m11;
	double r = m00 * m01 + m10 * m11;
	double psi = 0.5 * atan2(2 * r, p - t);
	double v0 = cos(psi), v1 = sin(psi);
	double u0 = m00 * v0 + m01 * v1, u1 = m10 * v0 + m11 * v1;

	ang[0] = 2 * atan2(u1, u0);
	ang[1] = 2 * atan2(v1, v0);
}

/* Rotation channels are grouped into runs of the same axis ("Zrotation
 * Zrotation Xrotation" is two groups, Z and X); a run's angle goes to its
 * first channel and the rest get 0. Then:
 *   1 group   the twist about that axis (the closest such rotation),
 *   2 groups  the closest two-axis rotation (two_axis),
 *   3+ groups the first three groups decompose exactly (Tait-Bryan if the
 *             first and third axes differ, proper Euler otherwise); any
 *             further groups get 0.
 * So every layout that can represent q reproduces it, and the others get
 * the projection, which is the "best effort" for joints with fewer than
 * three rotation channels. */
void rt_joint_set_rotation(const rt_joint *j, const double q[4], double *frame)
{
	int slot[6], ax[6], gfirst[6], gax[6], n = 0, ng = 0, k;
	double u[4], ang[3] = { 0, 0, 0 };

	for (k = 0; k < j->nchan && k < 6; k++) {
		if (j->chan[k] >= RT_CH_XROT && j->chan[k] <= RT_CH_ZROT) {
			slot[n] = j->chan_base + k;
			ax[n] = j->chan[k] - RT_CH_XROT;
			if (ng == 0 || gax[ng - 1] != ax[n]) {
				gfirst[ng] = n;
				gax[ng] = ax[n];
				ng++;
			}
			n++;
		}
	}
	if (n == 0)
		return;

	/* Never write NaN: a non-finite or zero quaternion encodes as the
	 * identity. */
	rt_qcopy(u, q);
	if (!isfinite(u[0]) || !isfinite(u[1]) || !isfinite(u[2]) || !isfinite(u[3]))
		rt_qident(u);
	rt_qnormalize(u);

	if (ng == 1) {
		ang[0] = 2 * atan2(u[1 + gax[0]], u[0]);
	} else if (ng == 2) {
		two_axis(u, gax[0], gax[1], ang);
	} else {
		double m[9];
		rt_qto_mat(m, u);
		if (gax[0] != gax[2])
			tait_bryan(m, gax[0], gax[1], gax[2], ang);
		else
			proper_euler(m, gax[0], gax[1], ang);
	}
	for (k = 0; k < n; k++)
		frame[slot[k]] = 0;
	for (k = 0; k < ng && k < 3; k++)
		frame[slot[gfirst[k]]] = wrap_deg(ang[k]);
}
