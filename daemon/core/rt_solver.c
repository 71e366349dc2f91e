/* retargetd core: the distance-geometry solver (see rt_solver.h).
 *
 * Method. x_{k+1} = x_k + t_k d_k, d_k = -lambda_k g_k, where lambda_k is
 * the spectral (Barzilai-Borwein) step s^T s / s^T y of the previous
 * iteration (Glunt-Hayden-Raydan 1993), clamped to
 * [RT_SPG_LAMBDA_MIN, RT_SPG_LAMBDA_MAX] / wscale, and t_k comes from the
 * Zhang-Hager (2004) nonmonotone Armijo search: accept t once
 *
 *	f(x + t d) <= C_k + delta t g^T d,
 *
 * backtracking by safeguarded quadratic interpolation (t in [0.1 t, 0.5 t]);
 * then Q_{k+1} = eta Q_k + 1, C_{k+1} = (eta Q_k C_k + f_{k+1}) / Q_{k+1}.
 *
 * The safe step. Write f = sum w r^2 - 2 sum w d r + const: a quadratic
 * whose Hessian 2 L (L the weighted graph Laplacian, times I3) has norm at
 * most 4 wscale, plus a concave part (d >= 0). Hence s^T y <= 4 wscale s^T s
 * along any step, every BB step is >= 1 / (4 wscale), and the step
 * 1 / (4 wscale) always passes the Armijo test (f decreases by at least
 * t |g|^2 / 2). It is the first step ever taken; after that the step is
 * kept across calls (s->lambda) so the next frame starts with the last
 * spectral step. When s^T y <= 0 (negative curvature along s, or a
 * degenerate step) the previous spectral step is kept; it is within the
 * safeguards and the line search bounds what it can cost.
 *
 * Layout. Positions and gradients are kept as structure-of-arrays blocks
 * (x[], y[], z[], each padded to RT_SOLVER_PAD doubles) so that the inner
 * loop over v > u of a pair row reads and writes contiguous memory. The
 * workspace holds five such blocks: three for positions (the iterate, the
 * best iterate and the trial point, roles rotating so nothing is copied)
 * and two for gradients (the iterate's and the trial's). Padding entries
 * stay zero.
 *
 * Kernels. The stress + gradient pass (and the stress-only pass used for
 * line-search trials) exists twice: portable scalar loops, and AVX2 + FMA
 * (four pairs per step) picked at run time on x86-64. The AVX2 pass is
 * bound by the divider (one sqrt and one divide per pair); approximate
 * reciprocal square roots were measured slower here, so it stays exact.
 */
#include "rt_solver.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "rt_math.h"

/* An AVX2 + FMA kernel is compiled in on x86-64 GCC / Clang and used when
 * the CPU has it; -DRT_SOLVER_SCALAR keeps the portable loops only. */
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__)) && !defined(RT_SOLVER_SCALAR)
#define RT_SOLVER_AVX2 1
#include <immintrin.h>
#else
#define RT_SOLVER_AVX2 0
#endif

#define RT_SPG_DELTA         1e-4 /* Armijo sufficient-decrease constant */
#define RT_SPG_ETA           0.85 /* Zhang-Hager averaging weight */
#define RT_SPG_SIGMA1        0.1  /* backtracking: t_new in [SIGMA1 t, SIGMA2 t] */
#define RT_SPG_SIGMA2        0.5
#define RT_SPG_MAX_BACKTRACK 20

#define RT_SOLVER_PAD     8 /* doubles: one 64-byte line */
#define RT_SOLVER_NBLOCKS 8
#define RT_SOLVER_MAX_N   46340 /* rt_npairs(n) fits an int */
#define RT_SOLVER_DEG_MAX 1024  /* stack buffer for the degree pass */

enum { BLK_P0, BLK_P1, BLK_P2, BLK_G, BLK_H, BLK_ZG, BLK_ZH, BLK_A };

static int pad_n(int n)
{
	return (n + RT_SOLVER_PAD - 1) / RT_SOLVER_PAD * RT_SOLVER_PAD;
}

int64_t rt_now_ns(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

double rt_stress(int n, const double *w, const double *d, const double (*x)[3], double (*g)[3])
{
	double f = 0;
	int k = 0;

	if (g)
		memset(g, 0, (size_t)n * sizeof *g);
	for (int u = 0; u < n; u++) {
		for (int v = u + 1; v < n; v++, k++) {
			double e[3];
			rt_v3sub(e, x[u], x[v]);
			double r = sqrt(rt_v3dot(e, e));
			double res = r - d[k];
			f += w[k] * res * res;
			if (g && r > 0) {
				double c = 2 * w[k] * res / r;
				for (int i = 0; i < 3; i++) {
					g[u][i] += c * e[i];
					g[v][i] -= c * e[i];
				}
			}
		}
	}
	return f;
}

/* Stress and gradient at the SoA point p (x, y, z blocks of np doubles),
 * gradient into g (same layout). One pass over the rows u; the inner loop
 * over v > u is contiguous in w, d, p and g. */
static double eval_fg_scalar(int n, int np, const double *restrict w, const double *restrict d,
                             const double *restrict p, double *restrict g)
{
	const double *px = p, *py = p + np, *pz = p + 2 * np;
	double *gx = g, *gy = g + np, *gz = g + 2 * np;
	double f = 0;

	memset(g, 0, 3 * (size_t)np * sizeof *g);
	for (int u = 0; u < n - 1; u++) {
		const int m = n - u - 1;
		const double xu = px[u], yu = py[u], zu = pz[u];
		const double *restrict xv = px + u + 1;
		const double *restrict yv = py + u + 1;
		const double *restrict zv = pz + u + 1;
		double *restrict gxv = gx + u + 1;
		double *restrict gyv = gy + u + 1;
		double *restrict gzv = gz + u + 1;
		double fu = 0, gxu = 0, gyu = 0, gzu = 0;

		for (int k = 0; k < m; k++) {
			double ex = xu - xv[k], ey = yu - yv[k], ez = zu - zv[k];
			double r = sqrt(ex * ex + ey * ey + ez * ez);
			double we = w[k] * (r - d[k]);
			fu += we * (r - d[k]);
			/* zero distance: no gradient (a subgradient) */
			double c = r > 0 ? 2 * we / r : 0;
			gxu += c * ex;
			gyu += c * ey;
			gzu += c * ez;
			gxv[k] -= c * ex;
			gyv[k] -= c * ey;
			gzv[k] -= c * ez;
		}
		gx[u] += gxu;
		gy[u] += gyu;
		gz[u] += gzu;
		f += fu;
		w += m;
		d += m;
	}
	return f;
}

/* Stress only, for line-search trials. */
static double eval_f_scalar(int n, int np, const double *restrict w, const double *restrict d,
                            const double *restrict p)
{
	const double *px = p, *py = p + np, *pz = p + 2 * np;
	double f = 0;

	for (int u = 0; u < n - 1; u++) {
		const int m = n - u - 1;
		const double xu = px[u], yu = py[u], zu = pz[u];
		const double *xv = px + u + 1, *yv = py + u + 1, *zv = pz + u + 1;
		double fu = 0;

		for (int k = 0; k < m; k++) {
			double ex = xu - xv[k], ey = yu - yv[k], ez = zu - zv[k];
			double r = sqrt(ex * ex + ey * ey + ez * ez);
			fu += w[k] * (r - d[k]) * (r - d[k]);
		}
		f += fu;
		w += m;
		d += m;
	}
	return f;
}

#if RT_SOLVER_AVX2
/* The same two kernels, four pairs at a time (AVX2 + FMA, chosen at run
 * time). A row's last partial block uses masked loads and stores, so
 * nothing past the row is touched: w and d are the caller's arrays. Lanes
 * masked off load zeros (w = 0: no stress, no gradient). */
#define RT_AVX2_FN __attribute__((target("avx2,fma")))

RT_AVX2_FN static inline double hsum4(__m256d v)
{
	__m128d a = _mm_add_pd(_mm256_castpd256_pd128(v), _mm256_extractf128_pd(v, 1));
	return _mm_cvtsd_f64(_mm_add_sd(a, _mm_unpackhi_pd(a, a)));
}

RT_AVX2_FN static inline __m256i tail_mask(int left)
{
	return _mm256_cmpgt_epi64(_mm256_set1_epi64x(left), _mm256_setr_epi64x(0, 1, 2, 3));
}

/* Load four doubles, all or the lanes of mask. */
#define LD4(ptr, masked, mask) ((masked) ? _mm256_maskload_pd((ptr), (mask)) : _mm256_loadu_pd(ptr))

/* Pairs (u, v..v+3): accumulate stress into *f and the gradient of u into
 * *gu, subtract the gradient of v..v+3 from gv. */
RT_AVX2_FN static inline __attribute__((always_inline)) void
fg_block(const double *w, const double *d, const __m256d pu[3], const double *xv, const double *yv,
         const double *zv, double *gxv, double *gyv, double *gzv, int masked, __m256i mask,
         __m256d *f, __m256d gu[3])
{
	const __m256d zero = _mm256_setzero_pd();
	__m256d ex = _mm256_sub_pd(pu[0], LD4(xv, masked, mask));
	__m256d ey = _mm256_sub_pd(pu[1], LD4(yv, masked, mask));
	__m256d ez = _mm256_sub_pd(pu[2], LD4(zv, masked, mask));
	__m256d r2 = _mm256_fmadd_pd(ex, ex, _mm256_fmadd_pd(ey, ey, _mm256_mul_pd(ez, ez)));
	__m256d r = _mm256_sqrt_pd(r2);
	__m256d res = _mm256_sub_pd(r, LD4(d, masked, mask));
	__m256d we = _mm256_mul_pd(LD4(w, masked, mask), res);
	*f = _mm256_fmadd_pd(we, res, *f);
	/* c = 2 w (r - d) / r, and 0 where r = 0 (the masked 0/0 lanes) */
	__m256d c = _mm256_div_pd(_mm256_add_pd(we, we), r);
	c = _mm256_and_pd(c, _mm256_cmp_pd(r, zero, _CMP_GT_OQ));
	gu[0] = _mm256_fmadd_pd(c, ex, gu[0]);
	gu[1] = _mm256_fmadd_pd(c, ey, gu[1]);
	gu[2] = _mm256_fmadd_pd(c, ez, gu[2]);
	if (masked) {
		_mm256_maskstore_pd(gxv, mask,
		                    _mm256_fnmadd_pd(c, ex, _mm256_maskload_pd(gxv, mask)));
		_mm256_maskstore_pd(gyv, mask,
		                    _mm256_fnmadd_pd(c, ey, _mm256_maskload_pd(gyv, mask)));
		_mm256_maskstore_pd(gzv, mask,
		                    _mm256_fnmadd_pd(c, ez, _mm256_maskload_pd(gzv, mask)));
	} else {
		_mm256_storeu_pd(gxv, _mm256_fnmadd_pd(c, ex, _mm256_loadu_pd(gxv)));
		_mm256_storeu_pd(gyv, _mm256_fnmadd_pd(c, ey, _mm256_loadu_pd(gyv)));
		_mm256_storeu_pd(gzv, _mm256_fnmadd_pd(c, ez, _mm256_loadu_pd(gzv)));
	}
}

RT_AVX2_FN static double eval_fg_avx2(int n, int np, const double *w, const double *d,
                                      const double *p, double *g)
{
	const double *px = p, *py = p + np, *pz = p + 2 * np;
	double *gx = g, *gy = g + np, *gz = g + 2 * np;
	__m256d f = _mm256_setzero_pd();

	memset(g, 0, 3 * (size_t)np * sizeof *g);
	for (int u = 0; u < n - 1; u++) {
		const int m = n - u - 1, v = u + 1;
		const __m256d pu[3] = {_mm256_set1_pd(px[u]), _mm256_set1_pd(py[u]),
		                       _mm256_set1_pd(pz[u])};
		__m256d gu[3] = {_mm256_setzero_pd(), _mm256_setzero_pd(), _mm256_setzero_pd()};
		const __m256i all = _mm256_set1_epi64x(-1);
		int k = 0;

		for (; k + 4 <= m; k += 4)
			fg_block(w + k, d + k, pu, px + v + k, py + v + k, pz + v + k, gx + v + k,
			         gy + v + k, gz + v + k, 0, all, &f, gu);
		if (k < m)
			fg_block(w + k, d + k, pu, px + v + k, py + v + k, pz + v + k, gx + v + k,
			         gy + v + k, gz + v + k, 1, tail_mask(m - k), &f, gu);
		gx[u] += hsum4(gu[0]);
		gy[u] += hsum4(gu[1]);
		gz[u] += hsum4(gu[2]);
		w += m;
		d += m;
	}
	return hsum4(f);
}

RT_AVX2_FN static inline __attribute__((always_inline)) __m256d
f_block(const double *w, const double *d, const __m256d pu[3], const double *xv, const double *yv,
        const double *zv, int masked, __m256i mask, __m256d f)
{
	__m256d ex = _mm256_sub_pd(pu[0], LD4(xv, masked, mask));
	__m256d ey = _mm256_sub_pd(pu[1], LD4(yv, masked, mask));
	__m256d ez = _mm256_sub_pd(pu[2], LD4(zv, masked, mask));
	__m256d r =
	    _mm256_sqrt_pd(_mm256_fmadd_pd(ex, ex, _mm256_fmadd_pd(ey, ey, _mm256_mul_pd(ez, ez))));
	__m256d res = _mm256_sub_pd(r, LD4(d, masked, mask));
	return _mm256_fmadd_pd(_mm256_mul_pd(LD4(w, masked, mask), res), res, f);
}

RT_AVX2_FN static double eval_f_avx2(int n, int np, const double *w, const double *d,
                                     const double *p)
{
	const double *px = p, *py = p + np, *pz = p + 2 * np;
	__m256d f = _mm256_setzero_pd();

	for (int u = 0; u < n - 1; u++) {
		const int m = n - u - 1, v = u + 1;
		const __m256d pu[3] = {_mm256_set1_pd(px[u]), _mm256_set1_pd(py[u]),
		                       _mm256_set1_pd(pz[u])};
		const __m256i all = _mm256_set1_epi64x(-1);
		int k = 0;

		for (; k + 4 <= m; k += 4)
			f = f_block(w + k, d + k, pu, px + v + k, py + v + k, pz + v + k, 0, all,
			            f);
		if (k < m)
			f = f_block(w + k, d + k, pu, px + v + k, py + v + k, pz + v + k, 1,
			            tail_mask(m - k), f);
		w += m;
		d += m;
	}
	return hsum4(f);
}
#undef LD4

static int have_avx2(void)
{
	return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
}
#else
static int have_avx2(void)
{
	return 0;
}
#endif

/* Kernel choice, made once per solve. */
static double eval_fg(int simd, int n, int np, const double *w, const double *d, const double *p,
                      double *g)
{
#if RT_SOLVER_AVX2
	if (simd)
		return eval_fg_avx2(n, np, w, d, p, g);
#endif
	(void)simd;
	return eval_fg_scalar(n, np, w, d, p, g);
}

static double eval_f(int simd, int n, int np, const double *w, const double *d, const double *p)
{
#if RT_SOLVER_AVX2
	if (simd)
		return eval_f_avx2(n, np, w, d, p);
#endif
	(void)simd;
	return eval_f_scalar(n, np, w, d, p);
}

/* The optional anchor term mu sum_u |x_u - a_u|^2 (rt_solver_set_anchor),
 * added to a stress (and gradient) computed by the kernels above. */
static double anchor_fg(int n, int np, double mu, const double *restrict a,
                        const double *restrict p, double *restrict g)
{
	double f = 0;
	for (int c = 0; c < 3; c++)
		for (int u = 0; u < n; u++) {
			double e = p[c * np + u] - a[c * np + u];
			f += e * e;
			if (g)
				g[c * np + u] += 2 * mu * e;
		}
	return mu * f;
}

static int build_minv(rt_solver *s);

/* wscale: the largest weighted degree sum_v w_uv. */
static double max_degree(int n, const double *w)
{
	double deg[RT_SOLVER_DEG_MAX];
	double wscale = 0;
	if (n > RT_SOLVER_DEG_MAX) { /* big problems: O(n^2) scan per row */
		for (int u = 0; u < n; u++) {
			double sum = 0;
			for (int v = 0; v < n; v++)
				if (v != u)
					sum += w[u < v ? rt_pair_index(n, u, v)
					               : rt_pair_index(n, v, u)];
			wscale = sum > wscale ? sum : wscale;
		}
		return wscale;
	}
	for (int u = 0; u < n; u++)
		deg[u] = 0;
	for (int u = 0, k = 0; u < n; u++)
		for (int v = u + 1; v < n; v++, k++) {
			deg[u] += w[k];
			deg[v] += w[k];
		}
	for (int u = 0; u < n; u++)
		wscale = deg[u] > wscale ? deg[u] : wscale;
	return wscale;
}

int rt_solver_set_weights(rt_solver *s, const double *w)
{
	if (!s || !w)
		return RT_ERR_INVALID;
	for (int k = 0; k < s->npairs; k++)
		if (!isfinite(w[k]) || w[k] < 0)
			return RT_ERR_INVALID;
	const double *old = s->w;
	s->w = w;
	s->wscale = max_degree(s->n, w);
	if (!s->minv)
		return 0;
	if (s->pre_tol > 0) {
		/* the preconditioner need not be exact: keep it while no
		 * weight has moved more than pre_tol from the ones it was
		 * built with (the line search covers the difference) */
		int close = 1;
		for (int k = 0; k < s->npairs && close; k++)
			close = fabs(w[k] - s->pre_w[k]) <= s->pre_tol * s->pre_w[k];
		if (close)
			return 0;
	}
	if (build_minv(s)) {
		s->w = old;
		s->wscale = max_degree(s->n, old);
		build_minv(s);
		return RT_ERR_INVALID;
	}
	memcpy(s->pre_w, w, sizeof(double) * (size_t)s->npairs);
	return 0;
}

void rt_solver_set_anchor(rt_solver *s, const double (*a)[3], double mu)
{
	const int n = s->n, np = pad_n(n);
	if (!a || !(mu > 0) || !isfinite(mu)) {
		s->mu = 0;
		return;
	}
	double *A = s->ws + BLK_A * 3 * np;
	for (int u = 0; u < n; u++)
		for (int c = 0; c < 3; c++)
			A[c * np + u] = a[u][c];
	s->mu = mu;
}

/* Passes 1-3 of build_minv (below) on M in the upper triangle of m. */
static inline __attribute__((always_inline)) int
factor_invert(int n, int np, double *restrict m, double *restrict r, double *restrict inv)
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

static int factor_invert_base(int n, int np, double *m, double *r, double *inv)
{
	return factor_invert(n, np, m, r, inv);
}

#if RT_SOLVER_AVX2
/* The same code compiled for AVX2 (four doubles per vector step; the
 * loops are the same axpys, no FMA contraction under -std=c17). */
RT_AVX2_FN static int factor_invert_avx2(int n, int np, double *m, double *r, double *inv)
{
	return factor_invert(n, np, m, r, inv);
}
#endif

/* Rebuild M^-1 = (L(w) + mu I + 11^T / n)^-1 from the current weights into
 * the buffers allocated by rt_solver_precondition. The Laplacian is
 * singular along the translations (the all-ones vector); the rank-one
 * term makes M invertible without changing it on mean-free vectors, where
 * the gradient of the stress lives. O(n^3), no allocation. Returns 0 or
 * RT_ERR_INVALID when M is not positive definite (a weighted pair graph
 * that is not connected, and no anchor).
 *
 * Three n^3/6 passes, each an axpy over contiguous row segments (so GCC
 * vectorises them without reassociating anything), all in the n x n
 * scratch matrix S (row-major) plus its n extra doubles r[]:
 *
 *   1. M = U^T U (Cholesky, right-looking, row form): U in the upper
 *      triangle of S, r[j] = 1 / U_jj (before: M_jj, for the pivot test);
 *   2. W = U^-T (lower triangular) row by row, into the lower triangle of
 *      S including the diagonal (U_jj is no longer needed there);
 *   3. M^-1 = U^-1 U^-T = W^T W, lower triangle row by row
 *      (M^-1_i. = sum_{l >= i} W_li W_l.), then mirrored. */
static int build_minv(rt_solver *s)
{
	const int n = s->n, np = pad_n(n);
	const double *w = s->w, mu = s->mu_pre;
	double *restrict m = s->pre_scratch, *restrict r = s->pre_scratch + (size_t)n * n;
	double *restrict inv = s->minv;

	/* M, upper triangle. 1/n: unit weight on the translations. With
	 * weights far from 1 (below 1e-11 or above 1e13) this term would make
	 * M look singular or dominate it; scaling it with the weights was
	 * tried and made the warm-started solves converge slightly worse on
	 * real takes. */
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

#if RT_SOLVER_AVX2
	if (have_avx2())
		return factor_invert_avx2(n, np, m, r, inv);
#endif
	return factor_invert_base(n, np, m, r, inv);
}

int rt_solver_precondition(rt_solver *s, int on, double mu, rt_err *err)
{
	free(s->minv);
	free(s->pre_scratch);
	free(s->pre_w);
	s->minv = s->pre_scratch = s->pre_w = NULL;
	s->lambda = 0; /* the step's units change */
	if (!on)
		return 0;
	if (!isfinite(mu) || mu < 0)
		return rt_err_set(err, RT_ERR_INVALID, "preconditioner: mu = %g must be >= 0", mu);
	const int n = s->n, np = pad_n(n);
	s->minv = aligned_alloc(64, (size_t)n * (size_t)np * sizeof(double));
	s->pre_scratch = malloc(((size_t)n * n + (size_t)n) * sizeof(double));
	s->pre_w = malloc((size_t)s->npairs * sizeof(double));
	if (!s->minv || !s->pre_scratch || !s->pre_w) {
		rt_solver_precondition(s, 0, 0, NULL);
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for the preconditioner");
	}
	s->mu_pre = mu;
	if (build_minv(s)) {
		rt_solver_precondition(s, 0, 0, NULL);
		return rt_err_set(err, RT_ERR_INVALID,
		                  "preconditioner is singular: the weighted pair graph is not "
		                  "connected");
	}
	memcpy(s->pre_w, s->w, sizeof(double) * (size_t)s->npairs);
	return 0;
}

/* z = M^-1 g for the three coordinate blocks. Column form (z += M^-1[:,j]
 * g_j; M^-1 is symmetric so a column is a row): the inner loop is a
 * contiguous axpy that vectorises without reassociating sums. Compiled
 * twice, like factor_invert: the AVX2 copy does the same operations in the
 * same order (no contraction), so both give the same bits. */
static inline __attribute__((always_inline)) void
apply_minv_body(int n, int np, const double *restrict minv, const double *restrict g,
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

#if RT_SOLVER_AVX2
RT_AVX2_FN static void apply_minv_avx2(int n, int np, const double *minv, const double *g,
                                       double *z)
{
	apply_minv_body(n, np, minv, g, z);
}
#endif

static void apply_minv(int simd, int n, int np, const double *minv, const double *g, double *z)
{
#if RT_SOLVER_AVX2
	if (simd) {
		apply_minv_avx2(n, np, minv, g, z);
		return;
	}
#endif
	(void)simd;
	apply_minv_body(n, np, minv, g, z);
}

int rt_solver_init(rt_solver *s, int n, const double *w, rt_err *err)
{
	if (!s)
		return rt_err_set(err, RT_ERR_INVALID, "%s:%d: solver is NULL", __FILE__, __LINE__);
	memset(s, 0, sizeof *s);
	if (n < 2 || n > RT_SOLVER_MAX_N)
		return rt_err_set(err, RT_ERR_INVALID,
		                  "%s:%d: solver needs 2 <= n <= %d points, got %d", __FILE__,
		                  __LINE__, RT_SOLVER_MAX_N, n);
	if (!w)
		return rt_err_set(err, RT_ERR_INVALID, "%s:%d: solver weights are NULL", __FILE__,
		                  __LINE__);

	const int npairs = rt_npairs(n);
	for (int k = 0; k < npairs; k++)
		if (!isfinite(w[k]) || w[k] < 0)
			return rt_err_set(err, RT_ERR_INVALID,
			                  "%s:%d: solver weight %d is %g "
			                  "(must be finite and >= 0)",
			                  __FILE__, __LINE__, k, w[k]);

	const double wscale = max_degree(n, w);

	const size_t bytes = RT_SOLVER_NBLOCKS * 3 * (size_t)pad_n(n) * sizeof(double);
	double *ws = aligned_alloc(64, bytes); /* a multiple of 64 */
	if (!ws)
		return rt_err_set(err, RT_ERR_NOMEM,
		                  "%s:%d: solver workspace (%zu bytes) for %d "
		                  "points",
		                  __FILE__, __LINE__, bytes, n);
	memset(ws, 0, bytes);

	s->n = n;
	s->npairs = npairs;
	s->w = w;
	s->ws = ws;
	s->lambda = 0; /* unset: the first solve takes the safe step */
	s->wscale = wscale;
	return 0;
}

void rt_solver_free(rt_solver *s)
{
	if (!s)
		return;
	free(s->ws);
	free(s->minv);
	free(s->pre_scratch);
	free(s->pre_w);
	s->pre_w = NULL;
	s->ws = NULL;
	s->minv = NULL;
	s->pre_scratch = NULL;
}

/* o = a + t b over whole blocks (nb a multiple of RT_SOLVER_PAD, so the
 * fixed inner loop vectorises even at -O2). */
static void axpy_blocks(int nb, double *restrict o, const double *restrict a, double t,
                        const double *restrict b)
{
	for (int i = 0; i < nb; i += RT_SOLVER_PAD)
		for (int j = 0; j < RT_SOLVER_PAD; j++)
			o[i + j] = a[i + j] + t * b[i + j];
}

/* Over the points, for the new gradient h (and zh = M^-1 h, or h itself
 * without a preconditioner) and the old pair (g, z): max_u |zh_u|^2 for
 * the stop test, z^T (h - g) = s^T y / step for s = step z, y = h - g, and
 * h^T zh, the next g^T z. */
static void grad_stats(int n, int np, const double *restrict h, const double *restrict g,
                       const double *restrict z, const double *restrict zh, double *zmax2,
                       double *zy, double *hzh)
{
	double mx = 0, dot = 0, hz = 0;

	for (int c = 0; c < 3; c++) {
		const double *hc = h + c * np, *gc = g + c * np, *zc = z + c * np,
		             *zhc = zh + c * np;
		for (int u = 0; u < n; u++) {
			dot += zc[u] * (hc[u] - gc[u]);
			hz += hc[u] * zhc[u];
		}
	}
	for (int u = 0; u < n; u++) {
		double a = zh[u] * zh[u] + zh[np + u] * zh[np + u] + zh[2 * np + u] * zh[2 * np + u];
		mx = a > mx ? a : mx;
	}
	*zmax2 = mx;
	*zy = dot;
	*hzh = hz;
}

int rt_solver_solve(rt_solver *s, const double *d, double (*x)[3], int max_iters, double gtol,
                    int64_t deadline_ns, rt_solve_info *info)
{
	rt_solve_info dummy;
	if (!info)
		info = &dummy;
	memset(info, 0, sizeof *info);
	if (!s || !s->ws || !d || !x)
		return RT_ERR_INVALID;

	const int n = s->n, np = pad_n(n), nb = 3 * np;
	const double *w = s->w;

	/* Validate before touching anything. */
	double dscale = 0;
	for (int k = 0; k < s->npairs; k++) {
		if (!isfinite(d[k]))
			return RT_ERR_INVALID;
		if (d[k] > dscale)
			dscale = d[k];
	}
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			if (!isfinite(x[u][i]))
				return RT_ERR_INVALID;

	/* Three position blocks with rotating roles (current iterate, best
	 * iterate, trial; the best may be the current one) and two gradient
	 * blocks (current, trial): no copies per iteration. */
	double *P[3] = {s->ws + BLK_P0 * nb, s->ws + BLK_P1 * nb, s->ws + BLK_P2 * nb};
	double *G = s->ws + BLK_G * nb, *H = s->ws + BLK_H * nb;
	/* preconditioned gradients; without a preconditioner they are the
	 * gradients themselves */
	double *ZG = s->minv ? s->ws + BLK_ZG * nb : G, *ZH = s->minv ? s->ws + BLK_ZH * nb : H;
	int cur = 0, best_i = 0;

	for (int u = 0; u < n; u++) {
		P[cur][u] = x[u][0];
		P[cur][np + u] = x[u][1];
		P[cur][2 * np + u] = x[u][2];
	}

	/* Step units: 1 / wscale plain; 1 preconditioned (the Guttman step is
	 * 1/2 whatever the weights). */
	const double iw = s->minv ? 1.0 : s->wscale > 0 ? 1 / s->wscale : 1;
	const double lmin = RT_SPG_LAMBDA_MIN * iw, lmax = RT_SPG_LAMBDA_MAX * iw;
	double lambda = s->lambda;
	if (!(lambda >= lmin && lambda <= lmax))
		lambda = (s->minv ? 0.5 : 0.25) * iw; /* first call: the safe step */

	/* Stop test on the per-point norm, squared, of the gradient, or with
	 * a preconditioner of M^-1 g (twice the Guttman step: a displacement,
	 * so the test is a positional tolerance, gtol * dscale, whatever the
	 * weights). A negative or NaN threshold never stops. */
	const double gthr = s->minv ? gtol * dscale : gtol * s->wscale * dscale;
	const int can_converge = gthr >= 0;
	const double gthr2 = gthr * gthr;

	const int simd = have_avx2();
	const double mu = s->mu;
	const double *A = s->ws + BLK_A * nb;
#define OBJ_FG(T_, H_) (eval_fg(simd, n, np, w, d, (T_), (H_)) + (mu > 0 ? anchor_fg(n, np, mu, A, (T_), (H_)) : 0))
#define OBJ_F(T_) (eval_f(simd, n, np, w, d, (T_)) + (mu > 0 ? anchor_fg(n, np, mu, A, (T_), NULL) : 0))
	double f = OBJ_FG(P[cur], G);
	if (s->minv)
		apply_minv(simd, n, np, s->minv, G, ZG);
	double best = f, C = f, Q = 1, gg, gmax2, unused;
	int iters = 0, evals = 1, converged = 0, deadline_hit = 0;
	grad_stats(n, np, G, G, ZG, ZG, &gmax2, &unused, &gg); /* gg = g^T z */

	for (;;) {
		if (can_converge && gmax2 <= gthr2) {
			converged = 1;
			break;
		}
		if (iters >= max_iters)
			break;
		if (deadline_ns && rt_now_ns() >= deadline_ns) {
			deadline_hit = 1;
			break;
		}
		const double gd = -lambda * gg; /* g^T d, d = -lambda z */
		if (!(gd < 0))
			break; /* zero gradient: nowhere to go */

		int tr = 0;
		while (tr == cur || tr == best_i)
			tr++;
		double *X = P[cur], *T = P[tr];

		/* Nonmonotone line search. The first trial (t = 1, usually
		 * accepted) gets its gradient in the same pass. */
		double t = 1, ft;
		int bt = 0, accepted = 0;
		for (;;) {
			axpy_blocks(nb, T, X, -t * lambda, ZG);
			ft = bt == 0 ? OBJ_FG(T, H) : OBJ_F(T);
			evals++;
			if (ft <= C + RT_SPG_DELTA * t * gd) {
				accepted = 1;
				break;
			}
			if (bt++ == RT_SPG_MAX_BACKTRACK)
				break;
			/* Minimiser of the quadratic through f, f'(0) = gd
			 * and ft. ft > C + delta t gd >= f + t gd here, so the
			 * denominator is positive unless ft is not finite
			 * (then, or on a rounding accident, cut hardest). */
			double den = 2 * (ft - f - t * gd);
			double tq = den > 0 ? -gd * t * t / den : RT_SPG_SIGMA1 * t;
			if (!(tq >= RT_SPG_SIGMA1 * t))
				tq = RT_SPG_SIGMA1 * t;
			else if (tq > RT_SPG_SIGMA2 * t)
				tq = RT_SPG_SIGMA2 * t;
			t = tq;
		}
		if (!accepted)
			break; /* no decrease at working precision */
		if (bt > 0) {
			ft = OBJ_FG(T, H);
			evals++;
		}
		iters++;

		/* Spectral step from s = step z, y = h - g (z = M^-1 g, or g):
		 * s^T M s = step^2 g^T z, s^T y = step z^T (h - g). */
		const double step = -t * lambda;
		double hh, hmax2, gy;
		if (s->minv)
			apply_minv(simd, n, np, s->minv, H, ZH);
		grad_stats(n, np, H, G, ZG, ZH, &hmax2, &gy, &hh);
		const double sts = step * step * gg, sty = step * gy;
		if (sty > 0 && isfinite(sts)) {
			lambda = sts / sty;
			if (!(lambda >= lmin))
				lambda = lmin;
			else if (lambda > lmax)
				lambda = lmax;
		} /* else: keep the previous spectral step */

		double Qn = RT_SPG_ETA * Q + 1;
		C = (RT_SPG_ETA * Q * C + ft) / Qn;
		Q = Qn;

		double *tmp = G;
		G = H;
		H = tmp;
		tmp = ZG;
		ZG = ZH;
		ZH = tmp;
		gg = hh;
		gmax2 = hmax2;
		cur = tr;
		f = ft;
		if (f < best) {
			best = f;
			best_i = cur;
		}
	}

#undef OBJ_FG
#undef OBJ_F
	s->lambda = lambda;
	const double *B = P[best_i];
	for (int u = 0; u < n; u++) {
		x[u][0] = B[u];
		x[u][1] = B[np + u];
		x[u][2] = B[2 * np + u];
	}
	info->iterations = iters;
	info->evaluations = evals;
	/* eq. 5 alone, without the anchor term */
	info->stress = mu > 0 ? eval_f(simd, n, np, w, d, B) : best;
	info->converged = converged;
	info->deadline_hit = deadline_hit;
	return 0;
}
