/* retargetd core: the non-inline quaternion / rotation helpers. */
#include "rt_math.h"

#include <float.h>

void rt_qfrom_to(double q[4], const double a[3], const double b[3])
{
	double na = rt_v3norm(a), nb = rt_v3norm(b);
	double ua[3], ub[3], n[3], d, nc, th, s;
	int antiparallel = 0;

	if (!(na > 0) || !(nb > 0)) {
		rt_qident(q);
		return;
	}
	rt_v3scale(ua, a, 1 / na);
	rt_v3scale(ub, b, 1 / nb);
	d = rt_v3dot(ua, ub);
	rt_v3cross(n, ua, ub);
	nc = rt_v3norm(n);
	if (nc < 1e-300) {
		if (d > 0) {
			rt_qident(q);
			return;
		}
		/* Antiparallel: pi about an axis orthogonal to a, from the
		 * basis axis least aligned with it. */
		double e[3] = { 0, 0, 0 };
		double ax = fabs(ua[0]), ay = fabs(ua[1]), az = fabs(ua[2]);
		if (ax <= ay && ax <= az)
			e[0] = 1;
		else if (ay <= az)
			e[1] = 1;
		else
			e[2] = 1;
		rt_v3cross(n, ua, e);
		nc = rt_v3norm(n);
		antiparallel = 1;
	}
	/* Axis-angle rather than the (1 + a.b, a x b) shortcut: atan2 keeps
	 * the angle accurate up to pi, and making the axis exactly
	 * orthogonal to a (Gram-Schmidt) leaves the rounding error of the
	 * axis multiplied by sin(angle), so nearly antiparallel inputs still
	 * map a onto b to machine precision. */
	th = antiparallel ? M_PI : atan2(nc, d);
	rt_v3scale(n, n, 1 / nc);
	rt_v3axpy(n, n, -rt_v3dot(n, ua), ua);
	rt_v3normalize(n);
	s = sin(0.5 * th);
	q[0] = cos(0.5 * th);
	q[1] = s * n[0];
	q[2] = s * n[1];
	q[3] = s * n[2];
}

void rt_qslerp(double o[4], const double a[4], const double b[4], double t)
{
	double bb[4], d, sa, sb;
	int i;

	d = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3];
	/* q and -q are the same rotation: take the shorter arc. */
	for (i = 0; i < 4; i++)
		bb[i] = d < 0 ? -b[i] : b[i];
	d = fabs(d);
	if (d > 0.9995) {
		/* Nearly equal: sin(theta) ~ 0, so lerp and renormalise. */
		sa = 1 - t;
		sb = t;
	} else {
		double th = acos(d), s = sin(th);
		sa = sin((1 - t) * th) / s;
		sb = sin(t * th) / s;
	}
	for (i = 0; i < 4; i++)
		o[i] = sa * a[i] + sb * bb[i];
	rt_qnormalize(o);
}

void rt_qto_mat(double m[9], const double q[4])
{
	double w = q[0], x = q[1], y = q[2], z = q[3];
	double n = w * w + x * x + y * y + z * z;
	/* 2/|q|^2 instead of 2 keeps the result orthogonal for slightly
	 * non-unit input. */
	double s = n > 0 ? 2.0 / n : 0.0;

	m[0] = 1 - s * (y * y + z * z);
	m[1] = s * (x * y - w * z);
	m[2] = s * (x * z + w * y);
	m[3] = s * (x * y + w * z);
	m[4] = 1 - s * (x * x + z * z);
	m[5] = s * (y * z - w * x);
	m[6] = s * (x * z - w * y);
	m[7] = s * (y * z + w * x);
	m[8] = 1 - s * (x * x + y * y);
}

void rt_mat_to_q(double q[4], const double m[9])
{
	/* Shepperd's method: pivot on the largest of w, x, y, z so the
	 * square root is taken of a number >= 1/4 of the trace range. */
	double tr = m[0] + m[4] + m[8];
	double s;

	if (tr >= m[0] && tr >= m[4] && tr >= m[8]) {
		s = 2 * sqrt(fmax(1 + tr, 0));
		q[0] = 0.25 * s;
		q[1] = (m[7] - m[5]) / s;
		q[2] = (m[2] - m[6]) / s;
		q[3] = (m[3] - m[1]) / s;
	} else if (m[0] >= m[4] && m[0] >= m[8]) {
		s = 2 * sqrt(fmax(1 + m[0] - m[4] - m[8], 0));
		q[0] = (m[7] - m[5]) / s;
		q[1] = 0.25 * s;
		q[2] = (m[1] + m[3]) / s;
		q[3] = (m[2] + m[6]) / s;
	} else if (m[4] >= m[8]) {
		s = 2 * sqrt(fmax(1 + m[4] - m[0] - m[8], 0));
		q[0] = (m[2] - m[6]) / s;
		q[1] = (m[1] + m[3]) / s;
		q[2] = 0.25 * s;
		q[3] = (m[5] + m[7]) / s;
	} else {
		s = 2 * sqrt(fmax(1 + m[8] - m[0] - m[4], 0));
		q[0] = (m[3] - m[1]) / s;
		q[1] = (m[2] + m[6]) / s;
		q[2] = (m[5] + m[7]) / s;
		q[3] = 0.25 * s;
	}
	if (!(s > 0)) { /* not a rotation matrix (zero, NaN) */
		rt_qident(q);
		return;
	}
	if (q[0] < 0) {
		q[0] = -q[0];
		q[1] = -q[1];
		q[2] = -q[2];
		q[3] = -q[3];
	}
	rt_qnormalize(q);
}

/* Cyclic Jacobi eigen-decomposition of the symmetric 4x4 matrix a
 * (destroyed). On return a's diagonal holds the eigenvalues and column k of
 * v the eigenvector of a[k][k]. Jacobi is slow for big matrices but
 * unconditionally stable and exact for repeated eigenvalues, which matter
 * here: symmetric point sets give degenerate Horn matrices. */
static void jacobi4(double a[4][4], double v[4][4])
{
	int i, j, k, sweep;

	for (i = 0; i < 4; i++)
		for (j = 0; j < 4; j++)
			v[i][j] = i == j;
	for (sweep = 0; sweep < 64; sweep++) {
		double off = 0, scale = 0;
		for (i = 0; i < 4; i++) {
			scale += a[i][i] * a[i][i];
			for (j = i + 1; j < 4; j++)
				off += a[i][j] * a[i][j];
		}
		if (!(off > DBL_EPSILON * DBL_EPSILON * 1e-4 * scale) ||
		    !isfinite(off))
			break;
		for (i = 0; i < 3; i++) {
			for (j = i + 1; j < 4; j++) {
				double apq = a[i][j], th, t, c, s, tau;
				if (apq == 0)
					continue;
				th = (a[j][j] - a[i][i]) / (2 * apq);
				t = (th >= 0 ? 1.0 : -1.0) /
				    (fabs(th) + sqrt(th * th + 1));
				c = 1 / sqrt(t * t + 1);
				s = t * c;
				tau = s / (1 + c);
				a[i][i] -= t * apq;
				a[j][j] += t * apq;
				a[i][j] = a[j][i] = 0;
				for (k = 0; k < 4; k++) {
					double g, h;
					if (k != i && k != j) {
						g = a[k][i];
						h = a[k][j];
						a[k][i] = a[i][k] =
							g - s * (h + g * tau);
						a[k][j] = a[j][k] =
							h + s * (g - h * tau);
					}
					g = v[k][i];
					h = v[k][j];
					v[k][i] = g - s * (h + g * tau);
					v[k][j] = h + s * (g - h * tau);
				}
			}
		}
	}
}

int rt_best_rotation(int n, const double (*a)[3], const double (*b)[3],
		     const double *w, double q[4])
{
	double S[3][3] = { { 0 } }, N[4][4], V[4][4], det, fro2;
	int i, r, c, best;

	/* S[r][c] = sum w a_r b_c (cross-covariance). */
	for (i = 0; i < n; i++) {
		double wi = w ? w[i] : 1.0;
		for (r = 0; r < 3; r++)
			for (c = 0; c < 3; c++)
				S[r][c] += wi * a[i][r] * b[i][c];
	}

	/* Horn (1987): the unit quaternion maximising sum w b.(R a) is the
	 * eigenvector of the largest eigenvalue of N. Being a quaternion,
	 * it is always a proper rotation. */
	N[0][0] = S[0][0] + S[1][1] + S[2][2];
	N[1][1] = S[0][0] - S[1][1] - S[2][2];
	N[2][2] = -S[0][0] + S[1][1] - S[2][2];
	N[3][3] = -S[0][0] - S[1][1] + S[2][2];
	N[0][1] = N[1][0] = S[1][2] - S[2][1];
	N[0][2] = N[2][0] = S[2][0] - S[0][2];
	N[0][3] = N[3][0] = S[0][1] - S[1][0];
	N[1][2] = N[2][1] = S[0][1] + S[1][0];
	N[1][3] = N[3][1] = S[2][0] + S[0][2];
	N[2][3] = N[3][2] = S[1][2] + S[2][1];
	jacobi4(N, V);
	/* Ties go to the lowest index, so an all-zero S gives identity. */
	best = 0;
	for (i = 1; i < 4; i++)
		if (N[i][i] > N[best][best])
			best = i;
	for (i = 0; i < 4; i++)
		q[i] = V[i][best];
	if (q[0] < 0)
		for (i = 0; i < 4; i++)
			q[i] = -q[i];
	rt_qnormalize(q);

	/* The unconstrained orthogonal optimum U V^T has det = sign(det S).
	 * For planar or collinear sets det S is zero up to rounding and a
	 * rotation fits exactly as well as a reflection, so only a clearly
	 * negative determinant (relative to |S|^3) reports -1. */
	det = S[0][0] * (S[1][1] * S[2][2] - S[1][2] * S[2][1]) -
	      S[0][1] * (S[1][0] * S[2][2] - S[1][2] * S[2][0]) +
	      S[0][2] * (S[1][0] * S[2][1] - S[1][1] * S[2][0]);
	fro2 = 0;
	for (r = 0; r < 3; r++)
		for (c = 0; c < 3; c++)
			fro2 += S[r][c] * S[r][c];
	if (det < -1e-12 * fro2 * sqrt(fro2))
		return -1;
	return 1;
}
