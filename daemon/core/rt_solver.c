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
#define RT_SOLVER_NBLOCKS 5
#define RT_SOLVER_MAX_N   46340 /* rt_npairs(n) fits an int */

enum { BLK_P0, BLK_P1, BLK_P2, BLK_G, BLK_H };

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

	/* wscale: the largest weighted degree sum_v w_uv. */
	double wscale = 0;
	for (int u = 0; u < n; u++) {
		double sum = 0;
		for (int v = 0; v < n; v++)
			if (v != u)
				sum += w[u < v ? rt_pair_index(n, u, v) : rt_pair_index(n, v, u)];
		if (sum > wscale)
			wscale = sum;
	}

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
	s->ws = NULL;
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

/* Over the points: sum |h|^2, max_u |h_u|^2 and sum g (h - g), that is
 * s^T y / step for s = step g, y = h - g. */
static void grad_stats(int n, int np, const double *restrict h, const double *restrict g,
                       double *hh, double *hmax2, double *gy)
{
	const double *hx = h, *hy = h + np, *hz = h + 2 * np;
	const double *gx = g, *gyy = g + np, *gz = g + 2 * np;
	double sum = 0, mx = 0, dot = 0;

	for (int u = 0; u < n; u++) {
		double a = hx[u] * hx[u] + hy[u] * hy[u] + hz[u] * hz[u];
		dot +=
		    gx[u] * (hx[u] - gx[u]) + gyy[u] * (hy[u] - gyy[u]) + gz[u] * (hz[u] - gz[u]);
		sum += a;
		mx = a > mx ? a : mx;
	}
	*hh = sum;
	*hmax2 = mx;
	*gy = dot;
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
	int cur = 0, best_i = 0;

	for (int u = 0; u < n; u++) {
		P[cur][u] = x[u][0];
		P[cur][np + u] = x[u][1];
		P[cur][2 * np + u] = x[u][2];
	}

	const double iw = s->wscale > 0 ? 1 / s->wscale : 1;
	const double lmin = RT_SPG_LAMBDA_MIN * iw, lmax = RT_SPG_LAMBDA_MAX * iw;
	double lambda = s->lambda;
	if (!(lambda >= lmin && lambda <= lmax))
		lambda = 0.25 * iw; /* first call: the safe step */

	/* Stop test on the per-point gradient norm, squared. A negative or
	 * NaN threshold never stops. */
	const double gthr = gtol * s->wscale * dscale;
	const int can_converge = gthr >= 0;
	const double gthr2 = gthr * gthr;

	const int simd = have_avx2();
	double f = eval_fg(simd, n, np, w, d, P[cur], G);
	double best = f, C = f, Q = 1, gg, gmax2, unused;
	int iters = 0, evals = 1, converged = 0, deadline_hit = 0;
	grad_stats(n, np, G, G, &gg, &gmax2, &unused);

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
		const double gd = -lambda * gg; /* g^T d, d = -lambda g */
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
			axpy_blocks(nb, T, X, -t * lambda, G);
			ft = bt == 0 ? eval_fg(simd, n, np, w, d, T, H)
			             : eval_f(simd, n, np, w, d, T);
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
			ft = eval_fg(simd, n, np, w, d, T, H);
			evals++;
		}
		iters++;

		/* Spectral step from s = step g, y = h - g:
		 * s^T s = step^2 |g|^2, s^T y = step g^T (h - g). */
		const double step = -t * lambda;
		double hh, hmax2, gy;
		grad_stats(n, np, H, G, &hh, &hmax2, &gy);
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
		gg = hh;
		gmax2 = hmax2;
		cur = tr;
		f = ft;
		if (f < best) {
			best = f;
			best_i = cur;
		}
	}

	s->lambda = lambda;
	const double *B = P[best_i];
	for (int u = 0; u < n; u++) {
		x[u][0] = B[u];
		x[u][1] = B[np + u];
		x[u][2] = B[2 * np + u];
	}
	info->iterations = iters;
	info->evaluations = evals;
	info->stress = best;
	info->converged = converged;
	info->deadline_hit = deadline_hit;
	return 0;
}
