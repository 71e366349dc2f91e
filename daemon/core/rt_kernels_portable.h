/* retargetd core, internal: the portable preconditioner kernels as inline
 * bodies. rt_kernels_scalar.c compiles them for any CPU, rt_kernels_avx2.c
 * for AVX2 (wider vectors, the same operations in the same order: the same
 * bits), and rt_kernels_avx512.c takes the Laplacian's from here. */
#ifndef RT_KERNELS_PORTABLE_H
#define RT_KERNELS_PORTABLE_H

#include <math.h>
#include <string.h>

#include "rt_solver.h"
#include "rt_solver_kernels.h"

/* ------------------------------------------------------------ preconditioner
 *
 * Gauss-Newton (n <= RT_SOLVER_GN_MAX). P is 3n x 3n, index c n + u for
 * coordinate c of point u, row-major with leading dimension ldp (a
 * multiple of 8) in s->minv; only the upper triangle is used. It is built
 * there, factored in place (P = U^T U) and inverted in place (V = U^-1,
 * upper triangular): P^-1 = V V^T. */

/* Build P's upper triangle at the SoA pose p with weights w into m, and
 * keep each pair's unit direction and 1 / r^2 in dir (4 x npairs) for the
 * turn test. tmp: 12 n doubles. */
RT_INLINE void gn_build(int n, int np, const double *restrict w, double mu, double iso,
                        const double *restrict p, double *restrict m, double *restrict dir,
                        double *restrict tmp)
{
	const int ld = gn_ld(n), npairs = rt_npairs(n);
	const double *px = p, *py = p + np, *pz = p + 2 * np;
	double *ex = dir, *ey = dir + npairs, *ez = dir + 2 * npairs, *ir2 = dir + 3 * npairs;
	/* per-point sums of the six products (xx, xy, xz, yy, yz, zz) and
	 * one row's products */
	double *deg = tmp, *b = tmp + 6 * n;
	static const int cc[6][2] = {{0, 0}, {0, 1}, {0, 2}, {1, 1}, {1, 2}, {2, 2}};
	const double inv_n = 1.0 / n;

	for (int i = 0; i < 6 * n; i++)
		deg[i] = 0;
	for (int u = 0, k0 = 0; u < n - 1; u++) {
		const int len = n - u - 1;
		for (int j = 0; j < len; j++) {
			const int k = k0 + j, v = u + 1 + j;
			const double e0 = px[u] - px[v], e1 = py[u] - py[v], e2 = pz[u] - pz[v];
			const double r2 = e0 * e0 + e1 * e1 + e2 * e2;
			double ir = 0, a = 1.0 / 3;
			if (r2 > RT_R2_TINY) {
				ir = 1.0 / sqrt(r2);
				a = 0;
			}
			const double u0 = e0 * ir, u1 = e1 * ir, u2 = e2 * ir, wk = w[k];
			ex[k] = u0;
			ey[k] = u1;
			ez[k] = u2;
			ir2[k] = ir * ir;
			const double di = wk * (iso + a);
			b[0 * n + j] = wk * u0 * u0 + di;
			b[1 * n + j] = wk * u0 * u1;
			b[2 * n + j] = wk * u0 * u2;
			b[3 * n + j] = wk * u1 * u1 + di;
			b[4 * n + j] = wk * u1 * u2;
			b[5 * n + j] = wk * u2 * u2 + di;
		}
		for (int q = 0; q < 6; q++) {
			const int c = cc[q][0], c2 = cc[q][1];
			const double *restrict bq = b + q * n;
			double *restrict row = m + (size_t)(c * n + u) * ld + c2 * n + u + 1;
			double *restrict dq = deg + q * n;
			const double base = c == c2 ? inv_n : 0;
			double sum = 0;
			for (int j = 0; j < len; j++) {
				row[j] = base - bq[j];
				dq[u + 1 + j] += bq[j];
				sum += bq[j];
			}
			dq[u] += sum;
			if (c != c2) /* block (c, c2) below its diagonal: rows c n + v */
				for (int j = 0; j < len; j++)
					m[(size_t)(c * n + u + 1 + j) * ld + c2 * n + u] = -bq[j];
		}
		k0 += len;
	}
	for (int q = 0; q < 6; q++) {
		const int c = cc[q][0], c2 = cc[q][1];
		for (int u = 0; u < n; u++)
			m[(size_t)(c * n + u) * ld + c2 * n + u] =
			    (c == c2 ? inv_n + mu : 0) + deg[q * n + u];
	}
}

/* In place: the upper triangle of the N x N SPD matrix m (leading dimension
 * ld) becomes U (m = U^T U), then V = U^-1. r: N doubles, acc: N doubles.
 * Returns 0, or -1 when a pivot is not positive (relative to the original
 * diagonal). Right-looking, the trailing update four rows at a time; every
 * element sees the same operations in the same order as in the one-row
 * form, whatever the vector width. */
RT_INLINE int chol_inv(int N, int ld, double *restrict m, double *restrict r,
                       double *restrict acc)
{
	for (int j = 0; j < N; j++)
		r[j] = m[(size_t)j * ld + j];
	for (int j0 = 0; j0 < N; j0 += 4) {
		const int jb = N - j0 < 4 ? N - j0 : 4;
		for (int j = j0; j < j0 + jb; j++) {
			double *restrict uj = m + (size_t)j * ld;
			double dj = uj[j];
			if (!(dj > 1e-12 * (1.0 + fabs(r[j]))))
				return -1;
			dj = sqrt(dj);
			const double id = 1.0 / dj;
			uj[j] = dj;
			r[j] = id;
			for (int k = j + 1; k < N; k++)
				uj[k] *= id;
			for (int i = j + 1; i < j0 + jb; i++) {
				double *restrict ui = m + (size_t)i * ld;
				const double c = uj[i];
				for (int k = i; k < N; k++)
					ui[k] -= c * uj[k];
			}
		}
		if (jb < 4)
			break; /* the last block: nothing trails it */
		const double *restrict u0 = m + (size_t)j0 * ld, *restrict u1 = u0 + ld,
		                       *restrict u2 = u1 + ld, *restrict u3 = u2 + ld;
		for (int i = j0 + 4; i < N; i++) {
			double *restrict ui = m + (size_t)i * ld;
			const double c0 = u0[i], c1 = u1[i], c2 = u2[i], c3 = u3[i];
			for (int k = i; k < N; k++) {
				double t = ui[k];
				t -= c0 * u0[k];
				t -= c1 * u1[k];
				t -= c2 * u2[k];
				t -= c3 * u3[k];
				ui[k] = t;
			}
		}
	}
	/* V = U^-1 row by row from the bottom: V_i. = (e_i - sum_{j>i} U_ij
	 * V_j.) / U_ii, rows j > i already V (U's row i is all row i needs) */
	for (int i = N - 1; i >= 0; i--) {
		const double *restrict ui = m + (size_t)i * ld;
		for (int k = i; k < N; k++)
			acc[k] = 0;
		acc[i] = 1;
		int j = i + 1;
		for (; j + 4 <= N; j += 4) {
			const double *restrict v0 = m + (size_t)j * ld, *restrict v1 = v0 + ld,
			                       *restrict v2 = v1 + ld, *restrict v3 = v2 + ld;
			const double c0 = ui[j], c1 = ui[j + 1], c2 = ui[j + 2], c3 = ui[j + 3];
			/* columns j .. j+2 see fewer rows (V is upper) */
			acc[j] -= c0 * v0[j];
			acc[j + 1] -= c0 * v0[j + 1];
			acc[j + 1] -= c1 * v1[j + 1];
			acc[j + 2] -= c0 * v0[j + 2];
			acc[j + 2] -= c1 * v1[j + 2];
			acc[j + 2] -= c2 * v2[j + 2];
			for (int k = j + 3; k < N; k++) {
				double t = acc[k];
				t -= c0 * v0[k];
				t -= c1 * v1[k];
				t -= c2 * v2[k];
				t -= c3 * v3[k];
				acc[k] = t;
			}
		}
		for (; j < N; j++) {
			const double *restrict vj = m + (size_t)j * ld;
			const double c = ui[j];
			for (int k = j; k < N; k++)
				acc[k] -= c * vj[k];
		}
		double *restrict vi = m + (size_t)i * ld;
		for (int k = i; k < N; k++)
			vi[k] = acc[k] * r[i];
	}
	return 0;
}

/* z = P^-1 g = V (V^T g) on SoA blocks (padding of z left zero), in
 * double precision from V in the upper triangle of m (the portable and
 * AVX2 paths): t = V^T g as axpys over the rows of V, then z_i = V_i. t as
 * dot products (eight partial sums, fixed order). gc, t: 3n doubles. */
RT_INLINE void gn_apply_d(int n, int np, const double *restrict m, const double *restrict g,
                          double *restrict z, double *restrict gc, double *restrict t)
{
	const int N = 3 * n, ld = gn_ld(n);
	for (int c = 0; c < 3; c++)
		for (int u = 0; u < n; u++)
			gc[c * n + u] = g[c * np + u];
	for (int k = 0; k < N; k++)
		t[k] = 0;
	for (int i = 0; i < N; i++) {
		const double gi = gc[i];
		const double *restrict row = m + (size_t)i * ld;
		for (int k = i; k < N; k++)
			t[k] += gi * row[k];
	}
	for (int i = 0; i < N; i++) {
		const double *restrict row = m + (size_t)i * ld;
		double a[8] = {0};
		int k = i;
		for (; k + 8 <= N; k += 8)
			for (int l = 0; l < 8; l++)
				a[l] += row[k + l] * t[k + l];
		for (int l = 0; k < N; k++, l++)
			a[l] += row[k] * t[k];
		z[(i / n) * np + i % n] = ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]));
	}
}

/* The weighted mean sin^2 of the angles the pairs have turned through
 * since the build (dir: the build's unit directions and 1/r^2). */
RT_INLINE double gn_turn(int n, int np, const double *restrict w, const double *restrict p,
                         const double *restrict dir)
{
	const int npairs = rt_npairs(n);
	const double *px = p, *py = p + np, *pz = p + 2 * np;
	const double *ex = dir, *ey = dir + npairs, *ez = dir + 2 * npairs, *ir2 = dir + 3 * npairs;
	double acc[RT_SOLVER_PAD] = {0}, wac[RT_SOLVER_PAD] = {0};
	for (int u = 0, k0 = 0; u < n - 1; u++) {
		const int len = n - u - 1;
		const double xu = px[u], yu = py[u], zu = pz[u];
		const double *restrict xv = px + u + 1, *restrict yv = py + u + 1,
		                       *restrict zv = pz + u + 1;
		const double *restrict wk = w + k0, *restrict a0 = ex + k0, *restrict a1 = ey + k0,
		                       *restrict a2 = ez + k0, *restrict q = ir2 + k0;
		for (int j = 0; j < len; j++) {
			const double e0 = xu - xv[j], e1 = yu - yv[j], e2 = zu - zv[j];
			const double dt = e0 * a0[j] + e1 * a1[j] + e2 * a2[j];
			const double perp = (e0 * e0 + e1 * e1 + e2 * e2) - dt * dt;
			acc[j & 7] += wk[j] * perp * q[j];
			wac[j & 7] += wk[j];
		}
		k0 += len;
	}
	double a = 0, ws = 0;
	for (int l = 0; l < RT_SOLVER_PAD; l++) {
		a += acc[l];
		ws += wac[l];
	}
	return ws > 0 ? a / ws : 0;
}

/* Laplacian (n > RT_SOLVER_GN_MAX): M = L(w) + mu I + 11^T/n, n x n, its
 * full inverse in s->minv (row stride np), applied per coordinate. */

/* Passes 1-3 on M in the upper triangle of m (n x n), inverse into inv. */
RT_INLINE int factor_invert(int n, int np, double *restrict m, double *restrict r,
                            double *restrict inv)
{
	for (int j = 0; j < n; j++)
		r[j] = m[(size_t)j * n + j]; /* for the relative pivot test */

	/* 1. Cholesky: row j of U from row j of the updated M, then the
	 * trailing upper triangle loses the outer product of that row. */
	for (int j = 0; j < n; j++) {
		double *restrict uj = m + (size_t)j * n;
		double dj = uj[j];
		if (!(dj > 1e-12 * (1.0 + fabs(r[j])))) /* r[j]: M_jj */
			return RT_ERR_INVALID;
		dj = sqrt(dj);
		const double id = 1.0 / dj;
		uj[j] = dj;
		r[j] = id;
		for (int k = j + 1; k < n; k++)
			uj[k] *= id;
		for (int i = j + 1; i < n; i++) {
			double *restrict ui = m + (size_t)i * n;
			const double c = uj[i];
			for (int k = i; k < n; k++)
				ui[k] -= c * uj[k];
		}
	}

	/* 2. W = L^-1, L = U^T: W_i. = (e_i - sum_{k<i} U_ki W_k.) / U_ii. */
	for (int i = 0; i < n; i++) {
		double *restrict wi = m + (size_t)i * n;
		for (int k = 0; k < i; k++)
			wi[k] = 0;
		for (int k = 0; k < i; k++) {
			const double *restrict wk = m + (size_t)k * n;
			const double c = m[(size_t)k * n + i]; /* U_ki, upper */
			for (int j = 0; j <= k; j++)
				wi[j] -= c * wk[j];
		}
		for (int k = 0; k < i; k++)
			wi[k] *= r[i];
		wi[i] = r[i];
	}

	/* 3. M^-1 = W^T W, lower triangle. */
	for (int i = 0; i < n; i++) {
		double *restrict zi = inv + (size_t)i * np;
		for (int j = 0; j < np; j++)
			zi[j] = 0;
		for (int l = i; l < n; l++) {
			const double *restrict wl = m + (size_t)l * n;
			const double c = wl[i];
			for (int j = 0; j <= i; j++)
				zi[j] += c * wl[j];
		}
	}
	for (int i = 0; i < n; i++)
		for (int j = i + 1; j < n; j++)
			inv[(size_t)i * np + j] = inv[(size_t)j * np + i];
	return 0;
}

RT_INLINE int lap_build(int n, int np, const double *restrict w, double mu, double *restrict m,
                        double *restrict r, double *restrict inv)
{
	for (int u = 0; u < n; u++) {
		double *row = m + (size_t)u * n;
		for (int v = u; v < n; v++)
			row[v] = 1.0 / n;
		row[u] += mu;
	}
	for (int u = 0, k = 0; u < n; u++)
		for (int v = u + 1; v < n; v++, k++) {
			m[(size_t)u * n + v] -= w[k];
			m[(size_t)u * n + u] += w[k];
			m[(size_t)v * n + v] += w[k];
		}
	return factor_invert(n, np, m, r, inv);
}

/* z = M^-1 g for the three coordinate blocks, column form (z += M^-1[:,j]
 * g_j; M^-1 is symmetric so a column is a row). */
RT_INLINE void lap_apply(int n, int np, const double *restrict minv, const double *restrict g,
                         double *restrict z)
{
	memset(z, 0, 3 * (size_t)np * sizeof *z);
	for (int j = 0; j < n; j++) {
		const double *restrict c = minv + (size_t)j * np;
		const double gx = g[j], gy = g[np + j], gz = g[2 * np + j];
		double *restrict zx = z, *restrict zy = z + np, *restrict zz = z + 2 * np;
		for (int i = 0; i < n; i++) {
			zx[i] += c[i] * gx;
			zy[i] += c[i] * gy;
			zz[i] += c[i] * gz;
		}
	}
}

/* Build (kind GN: at the SoA pose p) into s->minv. Returns 0 or -1. */
RT_INLINE int pre_build_body(rt_solver *s, const double *p, double iso)
{
	const int n = s->n, np = pad_n(n);
	double *sc = s->pre_scratch;
	if (s->pre_kind == PRE_GN) {
		gn_build(n, np, s->w, s->mu_pre, iso, p, s->minv, s->pre_dir, sc);
		return chol_inv(3 * n, gn_ld(n), s->minv, sc + 12 * n, sc + 15 * n);
	}
	return lap_build(n, np, s->w, s->mu_pre, sc, sc + (size_t)n * n, s->minv) ? -1 : 0;
}

RT_INLINE void pre_apply_body(const rt_solver *s, const double *g, double *z)
{
	const int n = s->n, np = pad_n(n);
	if (s->pre_kind == PRE_GN)
		gn_apply_d(n, np, s->minv, g, z, s->pre_scratch + 18 * n, s->pre_scratch + 21 * n);
	else
		lap_apply(n, np, s->minv, g, z);
}

#endif
