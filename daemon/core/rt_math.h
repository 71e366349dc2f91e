/* retargetd core: small vector / quaternion helpers (double precision).
 *
 * Quaternions are (w, x, y, z), unit length, and rotate vectors actively:
 * v' = q v q*. Composition rt_qmul(a, b) applies b first, then a, so a
 * global rotation is G_child = G_parent * L_child.
 */
#ifndef RT_MATH_H
#define RT_MATH_H

#include <math.h>

static inline void rt_v3set(double o[3], double x, double y, double z)
{
	o[0] = x;
	o[1] = y;
	o[2] = z;
}
static inline void rt_v3copy(double o[3], const double a[3])
{
	o[0] = a[0];
	o[1] = a[1];
	o[2] = a[2];
}
static inline void rt_v3add(double o[3], const double a[3], const double b[3])
{
	o[0] = a[0] + b[0];
	o[1] = a[1] + b[1];
	o[2] = a[2] + b[2];
}
static inline void rt_v3sub(double o[3], const double a[3], const double b[3])
{
	o[0] = a[0] - b[0];
	o[1] = a[1] - b[1];
	o[2] = a[2] - b[2];
}
static inline void rt_v3scale(double o[3], const double a[3], double s)
{
	o[0] = a[0] * s;
	o[1] = a[1] * s;
	o[2] = a[2] * s;
}
/* o = a + s * b */
static inline void rt_v3axpy(double o[3], const double a[3], double s,
			     const double b[3])
{
	o[0] = a[0] + s * b[0];
	o[1] = a[1] + s * b[1];
	o[2] = a[2] + s * b[2];
}
static inline double rt_v3dot(const double a[3], const double b[3])
{
	return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}
static inline void rt_v3cross(double o[3], const double a[3], const double b[3])
{
	double x = a[1] * b[2] - a[2] * b[1];
	double y = a[2] * b[0] - a[0] * b[2];
	double z = a[0] * b[1] - a[1] * b[0];
	o[0] = x;
	o[1] = y;
	o[2] = z;
}
static inline double rt_v3norm(const double a[3]) { return sqrt(rt_v3dot(a, a)); }
static inline double rt_v3dist(const double a[3], const double b[3])
{
	double d[3];
	rt_v3sub(d, a, b);
	return rt_v3norm(d);
}
/* Normalise in place; returns the old length (0 leaves a unchanged). */
static inline double rt_v3normalize(double a[3])
{
	double l = rt_v3norm(a);
	if (l > 0) {
		a[0] /= l;
		a[1] /= l;
		a[2] /= l;
	}
	return l;
}

static inline void rt_qident(double q[4])
{
	q[0] = 1;
	q[1] = q[2] = q[3] = 0;
}
static inline void rt_qcopy(double o[4], const double a[4])
{
	o[0] = a[0];
	o[1] = a[1];
	o[2] = a[2];
	o[3] = a[3];
}
/* o = a * b (b applied first). o may alias a or b. */
static inline void rt_qmul(double o[4], const double a[4], const double b[4])
{
	double w = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3];
	double x = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2];
	double y = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1];
	double z = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0];
	o[0] = w;
	o[1] = x;
	o[2] = y;
	o[3] = z;
}
static inline void rt_qconj(double o[4], const double a[4])
{
	o[0] = a[0];
	o[1] = -a[1];
	o[2] = -a[2];
	o[3] = -a[3];
}
static inline void rt_qnormalize(double q[4])
{
	double l = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
	if (l > 0) {
		q[0] /= l;
		q[1] /= l;
		q[2] /= l;
		q[3] /= l;
	} else {
		rt_qident(q);
	}
}
/* Rotation of angle (radians) about unit axis. */
static inline void rt_qaxis(double q[4], const double axis[3], double angle)
{
	double s = sin(0.5 * angle);
	q[0] = cos(0.5 * angle);
	q[1] = axis[0] * s;
	q[2] = axis[1] * s;
	q[3] = axis[2] * s;
}
/* o = q v q* . o may alias v. */
static inline void rt_qrot(double o[3], const double q[4], const double v[3])
{
	/* t = 2 (q.xyz x v); o = v + w t + q.xyz x t */
	double t[3], c[3];
	const double *u = q + 1;
	rt_v3cross(t, u, v);
	rt_v3scale(t, t, 2.0);
	rt_v3cross(c, u, t);
	o[0] = v[0] + q[0] * t[0] + c[0];
	o[1] = v[1] + q[0] * t[1] + c[1];
	o[2] = v[2] + q[0] * t[2] + c[2];
}

/* Shortest-arc rotation taking direction a to direction b (need not be
 * unit). Antiparallel vectors rotate by pi about an axis orthogonal to a. */
void rt_qfrom_to(double q[4], const double a[3], const double b[3]);

/* Spherical interpolation from a (t=0) to b (t=1), shortest path. */
void rt_qslerp(double o[4], const double a[4], const double b[4], double t);

/* Row-major 3x3 rotation matrix from a unit quaternion, and back. */
void rt_qto_mat(double m[9], const double q[4]);
void rt_mat_to_q(double q[4], const double m[9]);

/* Best rotation R (no reflection) minimising sum_i w_i |R a_i - b_i|^2 for
 * vectors a_i, b_i (already centred if that is wanted). Returns the
 * determinant sign of the unconstrained optimum (+1, or -1 when a
 * reflection would fit better). w may be NULL (all ones). */
int rt_best_rotation(int n, const double (*a)[3], const double (*b)[3],
		     const double *w, double q[4]);

#endif
