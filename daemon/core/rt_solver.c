/* retargetd core: the distance-geometry solver (see rt_solver.h).
 *
 * Plain method (the paper's). x_{k+1} = x_k + t_k d_k, d_k = -lambda_k g_k,
 * where lambda_k is the spectral (Barzilai-Borwein) step s^T s / s^T y of
 * the previous iteration (Glunt-Hayden-Raydan 1993), clamped to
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
 * Preconditioned method (ours). The stiff pairs (bones weigh 100x, contacts
 * up to 101x) make the stress badly conditioned, and the stiffness is
 * directional: a bone resists stretching, not turning. The weighted
 * Laplacian (isotropic, what SMACOF and the previous version of this solver
 * used) treats a turning bone as if it were being stretched, so the
 * preconditioned gradient crawls along exactly the motions retargeting is
 * about. P (rt_solver.h) is the Gauss-Newton matrix instead: per pair
 * w e e^T, stiff along the pair only, plus 0.3% of it across. Measured on
 * the real retargeter's problems (retarget-bench, CMU 13_29, exactly eq. 5,
 * iterations to a median excess of 1e-3): the spectral gradient with the
 * Laplacian 58, L-BFGS with the Laplacian 31, L-BFGS with P 4.
 *
 * L-BFGS (Nocedal 1980) two-loop recursion with H0 = gamma P^-1. P^-1 is
 * applied once per iteration, to the new gradient (z = P^-1 g, which the
 * stop test needs anyway); each stored pair keeps P^-1 y = z_{k+1} - z_k,
 * so H0 q in the recursion is a combination of stored vectors and gamma =
 * s^T y / y^T P^-1 y costs a dot product. The two loops are fused so that
 * each pass over the vectors also takes the next dot product. Every solve
 * starts afresh (memory kept across frames found other, higher minima;
 * gamma kept across frames needed more iterations than the Gauss-Newton
 * step 1/2).
 *
 * P depends on the pose, so it is rebuilt (3n x 3n: P = U^T U, V = U^-1,
 * P^-1 = V V^T, applied as two triangular products) only when the pairs
 * have turned enough since the last build, when the weights moved
 * (pre_tol), and inside long solves (first frames, cuts) once the iterate
 * has turned away from the build pose.
 *
 * Layout. Positions and gradients are kept as structure-of-arrays blocks
 * (x[], y[], z[], each padded to RT_SOLVER_PAD doubles) so that the inner
 * loop over v > u of a pair row reads and writes contiguous memory.
 * Padding entries stay zero.
 *
 * Kernels (rt_solver.h, rt_solver_isa). Portable: double precision, the
 * stress + gradient pass (and the stress-only pass of line-search trials)
 * over upper-triangle rows. AVX2: the same four pairs a step. AVX-512, the
 * plain method and the end of a preconditioned solve: eight pairs a step,
 * 1/r from the 14-bit reciprocal square root and two Newton steps (the
 * exact sqrt and divide bound the pass otherwise). AVX-512, the start of a
 * preconditioned solve: single precision over "rotation tiles" of 16 x 16
 * pairs (no horizontal sums, no partial rows), P factored and applied in
 * single precision; it ends when single precision stops resolving the
 * progress (RT_F32_SWITCH). The small vector algebra (quasi-Newton
 * updates, the anchor term) uses eight-lane GNU C vectors, element-wise:
 * the same bits on every instruction set.
 */
#include "rt_solver.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "rt_math.h"

/* SIMD kernels are compiled in on x86-64 GCC / Clang and used when the CPU
 * has them; -DRT_SOLVER_SCALAR keeps the portable loops only. */
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__)) && !defined(RT_SOLVER_SCALAR)
#define RT_SOLVER_X86 1
#include <immintrin.h>
#define RT_AVX2_FN   __attribute__((target("avx2,fma")))
#define RT_AVX512_FN __attribute__((target("avx512f,avx512vl,avx512dq,avx2,fma")))
#else
#define RT_SOLVER_X86 0
#endif

#define RT_INLINE static inline __attribute__((always_inline))

/* Eight doubles, the unit of the small vector algebra below (GNU C vector
 * extensions: one zmm register with AVX-512, two ymm with AVX2, SSE2
 * pairs otherwise; the arithmetic is element-wise, so every instruction
 * set computes the same bits). */
#if defined(__GNUC__) && !defined(__clang__)
/* the helpers are always inlined: no vector crosses a call */
#pragma GCC diagnostic ignored "-Wpsabi"
#endif
typedef double v8d __attribute__((vector_size(64)));
typedef long long v8l __attribute__((vector_size(64)));
RT_INLINE v8d ld8(const double *p)
{
	v8d v;
	memcpy(&v, p, sizeof v);
	return v;
}
RT_INLINE void st8(double *p, v8d v)
{
	memcpy(p, &v, sizeof v);
}
RT_INLINE double hsum8(v8d v)
{
	return ((v[0] + v[1]) + (v[2] + v[3])) + ((v[4] + v[5]) + (v[6] + v[7]));
}

#define RT_SPG_DELTA         1e-4 /* Armijo sufficient-decrease constant */
#define RT_SPG_ETA           0.85 /* Zhang-Hager averaging weight */
#define RT_SPG_SIGMA1        0.1  /* backtracking: t_new in [SIGMA1 t, SIGMA2 t] */
#define RT_SPG_SIGMA2        0.5
#define RT_SPG_MAX_BACKTRACK 20

/* Inside one solve the iterate is checked for having turned away from the
 * preconditioner's pose after this many iterations, then after twice as
 * many, and so on; it is rebuilt there when the turn reaches
 * RT_PRE_TURN_MID x pre_turn (a rebuild in mid-solve also discards the
 * quasi-Newton pairs: measured on first frames and on the distance
 * input's noisy solves, rebuilding at 1x took longer than at 16x). */
#define RT_PRE_CHECK_FIRST 8
#define RT_PRE_TURN_MID    16

#define RT_SOLVER_PAD   8 /* doubles: one 64-byte line */
/* Pairs closer than 1e-150 (r^2 below 1e-300) count as coincident in the
 * AVX-512 kernel and the preconditioner (the scalar kernels: r = 0). */
#define RT_R2_TINY 1e-300
#define RT_SOLVER_MAX_N 46340 /* rt_npairs(n) fits an int */

/* Workspace blocks of 3 np doubles: positions (rotating roles), gradients,
 * preconditioned gradients, the anchor, two-loop scratch and direction,
 * then the quasi-Newton pairs (s, y, P^-1 y). */
enum { BLK_P0, BLK_P1, BLK_P2, BLK_G, BLK_H, BLK_ZG, BLK_ZH, BLK_A, BLK_Q, BLK_D, BLK_MEM };
#define RT_SOLVER_NBLOCKS (BLK_MEM + 3 * RT_SOLVER_LBFGS_M)

enum { PRE_NONE = 0, PRE_GN = 1, PRE_LAP = 2 };

/* The next trial step of a backtracking line search: the minimiser of the
 * quadratic through f, f'(0) = gd < 0 and f(t) = ft, safeguarded to
 * [SIGMA1 t, SIGMA2 t]. A failed trial has ft > f + delta t gd > f + t gd,
 * so the denominator is positive unless ft is not finite (then, or on a
 * rounding accident, it cuts hardest). */
static double backtrack(double t, double f, double ft, double gd)
{
	const double den = 2 * (ft - f - t * gd);
	double tq = den > 0 ? -gd * t * t / den : RT_SPG_SIGMA1 * t;
	if (!(tq >= RT_SPG_SIGMA1 * t))
		tq = RT_SPG_SIGMA1 * t;
	else if (tq > RT_SPG_SIGMA2 * t)
		tq = RT_SPG_SIGMA2 * t;
	return tq;
}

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

/* ------------------------------------------------------------ kernels */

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

#if RT_SOLVER_X86
/* AVX2 + FMA, four pairs at a time. A row's last partial block uses masked
 * loads and stores, so nothing past the row is touched: w and d are the
 * caller's arrays. Lanes masked off load zeros (w = 0: no stress, no
 * gradient). */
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
RT_AVX2_FN RT_INLINE void fg_block(const double *w, const double *d, const __m256d pu[3],
                                   const double *xv, const double *yv, const double *zv,
                                   double *gxv, double *gyv, double *gzv, int masked,
                                   __m256i mask, __m256d *f, __m256d gu[3])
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

RT_AVX2_FN RT_INLINE __m256d f_block(const double *w, const double *d, const __m256d pu[3],
                                     const double *xv, const double *yv, const double *zv,
                                     int masked, __m256i mask, __m256d f)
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

/* AVX-512, eight pairs at a time, masked tails. 1/r: vrsqrt14pd (relative
 * error below 2^-14) and two Newton steps y <- y (3/2 - r^2 y^2 / 2), which
 * leave it within a few ulps of 1 / sqrt(r^2); r = r^2 / r. Pairs closer
 * than 1e-150 (r^2 below 1e-300) count as coincident: no gradient, r = 0
 * (the scalar kernel's rule for r = 0, extended past where rsqrt14 is
 * specified for normal numbers only). */

RT_AVX512_FN RT_INLINE __m512d inv_sqrt8(__m512d r2, __mmask8 nz)
{
	const __m512d half = _mm512_set1_pd(0.5), three_half = _mm512_set1_pd(1.5);
	__m512d y = _mm512_maskz_rsqrt14_pd(nz, r2);
	const __m512d h = _mm512_mul_pd(half, r2);
	y = _mm512_mul_pd(y, _mm512_fnmadd_pd(h, _mm512_mul_pd(y, y), three_half));
	y = _mm512_mul_pd(y, _mm512_fnmadd_pd(h, _mm512_mul_pd(y, y), three_half));
	return y;
}

RT_AVX512_FN static double eval_fg_avx512(int n, int np, const double *w, const double *d,
                                          const double *p, double *g)
{
	const double *px = p, *py = p + np, *pz = p + 2 * np;
	double *gx = g, *gy = g + np, *gz = g + 2 * np;
	const __m512d tiny = _mm512_set1_pd(RT_R2_TINY);
	__m512d f = _mm512_setzero_pd();

	memset(g, 0, 3 * (size_t)np * sizeof *g);
	for (int u = 0; u < n - 1; u++) {
		const int m = n - u - 1, v = u + 1;
		const __m512d xu = _mm512_set1_pd(px[u]), yu = _mm512_set1_pd(py[u]),
		              zu = _mm512_set1_pd(pz[u]);
		__m512d gxu = _mm512_setzero_pd(), gyu = _mm512_setzero_pd(),
		        gzu = _mm512_setzero_pd();
		for (int k = 0; k < m; k += 8) {
			const __mmask8 lm = m - k >= 8 ? (__mmask8)0xff : (__mmask8)((1u << (m - k)) - 1);
			const __m512d ex = _mm512_sub_pd(xu, _mm512_maskz_loadu_pd(lm, px + v + k));
			const __m512d ey = _mm512_sub_pd(yu, _mm512_maskz_loadu_pd(lm, py + v + k));
			const __m512d ez = _mm512_sub_pd(zu, _mm512_maskz_loadu_pd(lm, pz + v + k));
			const __m512d r2 =
			    _mm512_fmadd_pd(ex, ex, _mm512_fmadd_pd(ey, ey, _mm512_mul_pd(ez, ez)));
			const __mmask8 nz = _mm512_mask_cmp_pd_mask(lm, r2, tiny, _CMP_GT_OQ);
			const __m512d ir = inv_sqrt8(r2, nz);
			const __m512d r = _mm512_mul_pd(r2, ir);
			const __m512d res = _mm512_sub_pd(r, _mm512_maskz_loadu_pd(lm, d + k));
			const __m512d we = _mm512_mul_pd(_mm512_maskz_loadu_pd(lm, w + k), res);
			f = _mm512_fmadd_pd(we, res, f);
			const __m512d c = _mm512_mul_pd(_mm512_add_pd(we, we), ir);
			gxu = _mm512_fmadd_pd(c, ex, gxu);
			gyu = _mm512_fmadd_pd(c, ey, gyu);
			gzu = _mm512_fmadd_pd(c, ez, gzu);
			double *qx = gx + v + k, *qy = gy + v + k, *qz = gz + v + k;
			_mm512_mask_storeu_pd(qx, lm,
			                      _mm512_fnmadd_pd(c, ex, _mm512_maskz_loadu_pd(lm, qx)));
			_mm512_mask_storeu_pd(qy, lm,
			                      _mm512_fnmadd_pd(c, ey, _mm512_maskz_loadu_pd(lm, qy)));
			_mm512_mask_storeu_pd(qz, lm,
			                      _mm512_fnmadd_pd(c, ez, _mm512_maskz_loadu_pd(lm, qz)));
		}
		gx[u] += _mm512_reduce_add_pd(gxu);
		gy[u] += _mm512_reduce_add_pd(gyu);
		gz[u] += _mm512_reduce_add_pd(gzu);
		w += m;
		d += m;
	}
	return _mm512_reduce_add_pd(f);
}

RT_AVX512_FN static double eval_f_avx512(int n, int np, const double *w, const double *d,
                                         const double *p)
{
	const double *px = p, *py = p + np, *pz = p + 2 * np;
	const __m512d tiny = _mm512_set1_pd(RT_R2_TINY);
	__m512d f = _mm512_setzero_pd();

	for (int u = 0; u < n - 1; u++) {
		const int m = n - u - 1, v = u + 1;
		const __m512d xu = _mm512_set1_pd(px[u]), yu = _mm512_set1_pd(py[u]),
		              zu = _mm512_set1_pd(pz[u]);
		for (int k = 0; k < m; k += 8) {
			const __mmask8 lm = m - k >= 8 ? (__mmask8)0xff : (__mmask8)((1u << (m - k)) - 1);
			const __m512d ex = _mm512_sub_pd(xu, _mm512_maskz_loadu_pd(lm, px + v + k));
			const __m512d ey = _mm512_sub_pd(yu, _mm512_maskz_loadu_pd(lm, py + v + k));
			const __m512d ez = _mm512_sub_pd(zu, _mm512_maskz_loadu_pd(lm, pz + v + k));
			const __m512d r2 =
			    _mm512_fmadd_pd(ex, ex, _mm512_fmadd_pd(ey, ey, _mm512_mul_pd(ez, ez)));
			const __mmask8 nz = _mm512_mask_cmp_pd_mask(lm, r2, tiny, _CMP_GT_OQ);
			const __m512d r = _mm512_mul_pd(r2, inv_sqrt8(r2, nz));
			const __m512d res = _mm512_sub_pd(r, _mm512_maskz_loadu_pd(lm, d + k));
			f = _mm512_fmadd_pd(_mm512_mul_pd(_mm512_maskz_loadu_pd(lm, w + k), res), res,
			                    f);
		}
		w += m;
		d += m;
	}
	return _mm512_reduce_add_pd(f);
}

/* Single precision, "rotation tiles" (AVX-512). Points in blocks of 16
 * (lanes); for blocks I <= J the pairs (16 I + l, 16 J + (l + s) mod 16)
 * for s = 0..15 (I < J) or s = 1..8 (I = J; at s = 8 lanes 0..7 only) are
 * all pairs, once: one step per s, the J block rotated by one lane between
 * steps, its gradient accumulated in the rotated frame and rotated along.
 * No horizontal sums, no partial rows; the pair constants (w, d) are
 * gathered into step order (w when the weights change, d once a solve).
 * Positions enter relative to a centre (the start's centroid), so that
 * single precision resolves them finely. */
typedef struct f32_tab {
	int npf, nblk, nsteps; /* padded points, blocks, steps */
	int *idx;	       /* nsteps x 16 pair indices, -1: none */
	float *w, *d;	       /* nsteps x 16 */
	float *p, *g;	       /* 3 x npf each */
	float *u;	       /* 4 x nsteps x 16: the preconditioner's pair
				  directions and 1 / r^2, for the turn test */
	double c[3];	       /* the centre */
} f32_tab;

static int f32_steps(int nblk)
{
	return nblk * 8 + nblk * (nblk - 1) / 2 * 16;
}

static size_t f32_bytes(int n)
{
	const int nblk = (n + 15) / 16, ns = f32_steps(nblk);
	const size_t a = (sizeof(f32_tab) + 63) / 64 * 64;
	return a + 7 * (size_t)ns * 16 * 4 + 2 * 3 * (size_t)nblk * 16 * 4;
}

static void f32_init(void *mem, int n)
{
	f32_tab *t = mem;
	t->nblk = (n + 15) / 16;
	t->npf = 16 * t->nblk;
	t->nsteps = f32_steps(t->nblk);
	char *b = (char *)mem + (sizeof(f32_tab) + 63) / 64 * 64;
	const size_t ls = (size_t)t->nsteps * 16 * 4;
	t->idx = (int *)b;
	t->w = (float *)(b + ls);
	t->d = (float *)(b + 2 * ls);
	t->p = (float *)(b + 3 * ls);
	t->g = t->p + 3 * t->npf;
	t->u = t->g + 3 * t->npf;
	int o = 0;
	for (int I = 0; I < t->nblk; I++)
		for (int J = I; J < t->nblk; J++)
			for (int st = I == J; st <= (I == J ? 8 : 15); st++)
				for (int l = 0; l < 16; l++, o++) {
					const int u = 16 * I + l, v = 16 * J + ((l + st) & 15);
					int k = -1;
					if (!(I == J && st == 8 && l >= 8) && u < n && v < n)
						k = u < v ? rt_pair_index(n, u, v) : rt_pair_index(n, v, u);
					t->idx[o] = k;
				}
}

/* dst[o] = src[idx[o]] (0 where idx < 0), as floats */
RT_AVX512_FN static void f32_gather(const f32_tab *t, const double *src, float *dst)
{
	const __m512i none = _mm512_set1_epi32(-1);
	for (int o = 0; o < t->nsteps * 16; o += 16) {
		const __m512i ix = _mm512_load_si512((const void *)(t->idx + o));
		const __mmask16 ok = _mm512_cmpneq_epi32_mask(ix, none);
		const __m512d a = _mm512_mask_i32gather_pd(_mm512_setzero_pd(), (__mmask8)ok,
		                                           _mm512_castsi512_si256(ix), src, 8);
		const __m512d b =
		    _mm512_mask_i32gather_pd(_mm512_setzero_pd(), (__mmask8)(ok >> 8),
		                             _mm512_extracti64x4_epi64(ix, 1), src, 8);
		_mm512_store_ps(dst + o, _mm512_insertf32x8(_mm512_castps256_ps512(_mm512_cvtpd_ps(a)),
		                                            _mm512_cvtpd_ps(b), 1));
	}
}

/* The SoA point p (double, np stride) relative to the centre into t->p. */
RT_AVX512_FN RT_INLINE void f32_load(f32_tab *t, int n, int np, const double *p)
{
	for (int c = 0; c < 3; c++) {
		const __m512d cc = _mm512_set1_pd(t->c[c]);
		float *dst = t->p + c * t->npf;
		for (int u = 0; u < t->npf; u += 8) {
			const __mmask8 lm = n - u >= 8 ? (__mmask8)0xff : n > u ? (__mmask8)((1u << (n - u)) - 1) : 0;
			_mm256_store_ps(dst + u, _mm512_cvtpd_ps(_mm512_maskz_sub_pd(
			                             lm, _mm512_maskz_loadu_pd(lm, p + c * np + u), cc)));
		}
	}
}

RT_AVX512_FN RT_INLINE __m512 inv_sqrt16(__m512 r2, __mmask16 nz)
{
	const __m512 y = _mm512_maskz_rsqrt14_ps(nz, r2);
	/* one Newton step: 14 bits -> 23 */
	return _mm512_mul_ps(y, _mm512_fnmadd_ps(_mm512_mul_ps(_mm512_set1_ps(0.5f), r2),
	                                         _mm512_mul_ps(y, y), _mm512_set1_ps(1.5f)));
}

/* Stress (and, with g, the gradient into the double SoA g) at t->p; with
 * turn, also the preconditioner's turn test (gn_turn) at the same pass. */
RT_AVX512_FN RT_INLINE double f32_eval(f32_tab *t, int n, int np, double *g, int grad,
                                       double *turn)
{
	const int npf = t->npf;
	const float *pf = t->p;
	float *gf = t->g;
	const __m512 tiny = _mm512_set1_ps(1e-30f);
	const __m512i rot = _mm512_setr_epi32(1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 0);
	const __m512i back = _mm512_setr_epi32(7, 8, 9, 10, 11, 12, 13, 14, 15, 0, 1, 2, 3, 4, 5, 6);
	__m512d fd = _mm512_setzero_pd();
	if (grad)
		for (int i = 0; i < 3 * npf; i += 16)
			_mm512_store_ps(gf + i, _mm512_setzero_ps());
	const float *wt = t->w, *dt = t->d;
	const size_t ls = (size_t)t->nsteps * 16;
	const float *ut = t->u;
	__m512 tacc = _mm512_setzero_ps(), tw = tacc;
	for (int I = 0; I < t->nblk; I++) {
		const __m512 xi = _mm512_load_ps(pf + 16 * I), yi = _mm512_load_ps(pf + npf + 16 * I),
		             zi = _mm512_load_ps(pf + 2 * npf + 16 * I);
		for (int J = I; J < t->nblk; J++) {
			__m512 xj = _mm512_load_ps(pf + 16 * J), yj = _mm512_load_ps(pf + npf + 16 * J),
			       zj = _mm512_load_ps(pf + 2 * npf + 16 * J);
			__m512 gix = _mm512_setzero_ps(), giy = gix, giz = gix, gjx = gix, gjy = gix,
			       gjz = gix, f = gix;
			const int diag = I == J, s1 = diag ? 8 : 15;
			if (diag) {
				xj = _mm512_permutexvar_ps(rot, xj);
				yj = _mm512_permutexvar_ps(rot, yj);
				zj = _mm512_permutexvar_ps(rot, zj);
			}
			for (int st = diag; st <= s1; st++, wt += 16, dt += 16, ut += 16) {
				const __m512 ex = _mm512_sub_ps(xi, xj), ey = _mm512_sub_ps(yi, yj),
				             ez = _mm512_sub_ps(zi, zj);
				const __m512 r2 =
				    _mm512_fmadd_ps(ex, ex, _mm512_fmadd_ps(ey, ey, _mm512_mul_ps(ez, ez)));
				if (turn) {
					const __m512 dtp = _mm512_fmadd_ps(
					    ex, _mm512_load_ps(ut),
					    _mm512_fmadd_ps(ey, _mm512_load_ps(ut + ls),
					                    _mm512_mul_ps(ez, _mm512_load_ps(ut + 2 * ls))));
					const __m512 wv = _mm512_load_ps(wt);
					tacc = _mm512_fmadd_ps(_mm512_mul_ps(wv, _mm512_fnmadd_ps(dtp, dtp, r2)),
					                       _mm512_load_ps(ut + 3 * ls), tacc);
					tw = _mm512_add_ps(tw, wv);
				}
				const __m512 y = inv_sqrt16(r2, _mm512_cmp_ps_mask(r2, tiny, _CMP_GT_OQ));
				const __m512 res = _mm512_sub_ps(_mm512_mul_ps(r2, y), _mm512_load_ps(dt));
				const __m512 we = _mm512_mul_ps(_mm512_load_ps(wt), res);
				f = _mm512_fmadd_ps(we, res, f);
				xj = _mm512_permutexvar_ps(rot, xj);
				yj = _mm512_permutexvar_ps(rot, yj);
				zj = _mm512_permutexvar_ps(rot, zj);
				if (grad) {
					const __m512 c = _mm512_mul_ps(_mm512_add_ps(we, we), y);
					gix = _mm512_fmadd_ps(c, ex, gix);
					giy = _mm512_fmadd_ps(c, ey, giy);
					giz = _mm512_fmadd_ps(c, ez, giz);
					gjx = _mm512_permutexvar_ps(rot, _mm512_fnmadd_ps(c, ex, gjx));
					gjy = _mm512_permutexvar_ps(rot, _mm512_fnmadd_ps(c, ey, gjy));
					gjz = _mm512_permutexvar_ps(rot, _mm512_fnmadd_ps(c, ez, gjz));
				}
			}
			fd = _mm512_add_pd(fd, _mm512_add_pd(_mm512_cvtps_pd(_mm512_castps512_ps256(f)),
			                                     _mm512_cvtps_pd(_mm512_extractf32x8_ps(f, 1))));
			if (!grad)
				continue;
			if (diag) { /* rotated by 9 lanes: back to 0 */
				gjx = _mm512_permutexvar_ps(back, gjx);
				gjy = _mm512_permutexvar_ps(back, gjy);
				gjz = _mm512_permutexvar_ps(back, gjz);
			}
			float *qi = gf + 16 * I, *qj = gf + 16 * J;
			_mm512_store_ps(qi, _mm512_add_ps(_mm512_load_ps(qi), gix));
			_mm512_store_ps(qi + npf, _mm512_add_ps(_mm512_load_ps(qi + npf), giy));
			_mm512_store_ps(qi + 2 * npf, _mm512_add_ps(_mm512_load_ps(qi + 2 * npf), giz));
			_mm512_store_ps(qj, _mm512_add_ps(_mm512_load_ps(qj), gjx));
			_mm512_store_ps(qj + npf, _mm512_add_ps(_mm512_load_ps(qj + npf), gjy));
			_mm512_store_ps(qj + 2 * npf, _mm512_add_ps(_mm512_load_ps(qj + 2 * npf), gjz));
		}
	}
	if (grad)
		for (int c = 0; c < 3; c++)
			for (int u = 0; u < np; u += 8)
				_mm512_store_pd(g + c * np + u,
				                _mm512_cvtps_pd(_mm256_load_ps(gf + c * npf + u)));
	if (turn) {
		const double ws = _mm512_reduce_add_ps(tw);
		*turn = ws > 0 ? _mm512_reduce_add_ps(tacc) / ws : 0;
	}
	(void)n;
	return _mm512_reduce_add_pd(fd);
}

RT_AVX512_FN static double eval_fg_f32(f32_tab *t, int n, int np, const double *p, double *g)
{
	f32_load(t, n, np, p);
	return f32_eval(t, n, np, g, 1, NULL);
}

RT_AVX512_FN static double eval_f_f32(f32_tab *t, int n, int np, const double *p)
{
	f32_load(t, n, np, p);
	return f32_eval(t, n, np, NULL, 0, NULL);
}

/* eval_fg_f32 and the turn test (the tables in t->u must be current) */
RT_AVX512_FN static double eval_fg_turn_f32(f32_tab *t, int n, int np, const double *p,
                                            double *g, double *turn)
{
	f32_load(t, n, np, p);
	return f32_eval(t, n, np, g, 1, turn);
}

static int cpu_has(rt_solver_isa isa)
{
	if (isa == RT_ISA_AVX2)
		return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
	if (isa == RT_ISA_AVX512)
		return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") &&
		       __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx2") &&
		       __builtin_cpu_supports("fma");
	return isa == RT_ISA_SCALAR;
}
#else
static int cpu_has(rt_solver_isa isa)
{
	return isa == RT_ISA_SCALAR;
}
#endif

rt_solver_isa rt_solver_isa_best(void)
{
	if (cpu_has(RT_ISA_AVX512))
		return RT_ISA_AVX512;
	if (cpu_has(RT_ISA_AVX2))
		return RT_ISA_AVX2;
	return RT_ISA_SCALAR;
}

rt_solver_isa rt_solver_isa_default(void)
{
	static const char *const names[] = {"scalar", "avx2", "avx512"};
	const rt_solver_isa best = rt_solver_isa_best();
	const char *e = getenv("RETARGETD_ISA");
	if (!e || !*e)
		return best;
	for (int i = 0; i < 3; i++)
		if (!strcmp(e, names[i]))
			/* never above what the CPU has: a lower one is honoured */
			return (rt_solver_isa)i <= best ? (rt_solver_isa)i : best;
	return best;
}

const char *rt_solver_isa_name(rt_solver_isa isa)
{
	switch (isa) {
	case RT_ISA_SCALAR:
		return "scalar";
	case RT_ISA_AVX2:
		return "avx2";
	case RT_ISA_AVX512:
		return "avx512";
	}
	return "unknown";
}

int rt_solver_set_isa(rt_solver *s, rt_solver_isa isa)
{
	if (!s || (isa != RT_ISA_SCALAR && isa != RT_ISA_AVX2 && isa != RT_ISA_AVX512) ||
	    !cpu_has(isa))
		return RT_ERR_INVALID;
	/* the AVX-512 path keeps the preconditioner in its own form */
	if ((isa == RT_ISA_AVX512) != (s->isa == RT_ISA_AVX512) && s->pre_kind == 1)
		s->pre_state = 0;
	s->isa = isa;
	return 0;
}

static double eval_fg(int isa, int n, int np, const double *w, const double *d, const double *p,
                      double *g)
{
#if RT_SOLVER_X86
	if (isa == RT_ISA_AVX512)
		return eval_fg_avx512(n, np, w, d, p, g);
	if (isa == RT_ISA_AVX2)
		return eval_fg_avx2(n, np, w, d, p, g);
#endif
	(void)isa;
	return eval_fg_scalar(n, np, w, d, p, g);
}

static double eval_f(int isa, int n, int np, const double *w, const double *d, const double *p)
{
#if RT_SOLVER_X86
	if (isa == RT_ISA_AVX512)
		return eval_f_avx512(n, np, w, d, p);
	if (isa == RT_ISA_AVX2)
		return eval_f_avx2(n, np, w, d, p);
#endif
	(void)isa;
	return eval_f_scalar(n, np, w, d, p);
}

/* The optional anchor term mu sum_u |x_u - a_u|^2 (rt_solver_set_anchor),
 * added to a stress (and gradient) computed by the kernels above. Over
 * whole blocks (the padding of p and a is zero). */
RT_INLINE double anchor_fg(int n, int np, double mu, const double *restrict a,
                           const double *restrict p, double *restrict g)
{
	v8d acc = {0};
	(void)n;
	for (int i = 0; i < 3 * np; i += 8) {
		const v8d e = ld8(p + i) - ld8(a + i);
		acc += e * e;
		if (g)
			st8(g + i, ld8(g + i) + (2 * mu) * e);
	}
	return mu * hsum8(acc);
}

/* The bend-side terms (rt_solver_set_sides), added like the anchor: one
 * pass over at most RT_SOLVER_MAX_SIDES hinges, in double precision. */
static double sides_fg(const rt_solver *s, int np, const double *restrict p,
                       double *restrict g)
{
	double f = 0;
	for (int i = 0; i < s->nsides; i++) {
		const rt_side *h = &s->sides[i];
		const double ca = -(1 - h->lam), cc = -h->lam;
		double off = 0;
		for (int c = 0; c < 3; c++)
			off += h->e[c] * (p[c * np + h->b] + ca * p[c * np + h->a] +
			                  cc * p[c * np + h->c]);
		const double v = h->margin - off;
		if (!(v > 0))
			continue;
		f += h->k * v * v;
		if (g)
			for (int c = 0; c < 3; c++) {
				const double q = -2 * h->k * v * h->e[c];
				g[c * np + h->b] += q;
				g[c * np + h->a] += ca * q;
				g[c * np + h->c] += cc * q;
			}
	}
	return f;
}

/* ------------------------------------------------------------ small algebra
 *
 * Over whole blocks (nb a multiple of RT_SOLVER_PAD), eight lanes; sums
 * keep eight partial sums, lane k adding elements k, k + 8, ..., combined
 * in a fixed order. */
RT_INLINE double dot_blocks(int nb, const double *restrict a, const double *restrict b)
{
	v8d acc = {0};
	for (int i = 0; i < nb; i += RT_SOLVER_PAD)
		acc += ld8(a + i) * ld8(b + i);
	return hsum8(acc);
}

/* o = a + t b */
RT_INLINE void axpy_blocks(int nb, double *restrict o, const double *restrict a, double t,
                           const double *restrict b)
{
	for (int i = 0; i < nb; i += RT_SOLVER_PAD)
		st8(o + i, ld8(a + i) + t * ld8(b + i));
}

/* max_u |z_u|^2 (padding is zero) */
RT_INLINE double max_point2(int n, int np, const double *restrict z)
{
	v8d mx = {0};
	(void)n;
	for (int u = 0; u < np; u += RT_SOLVER_PAD) {
		const v8d x = ld8(z + u), y = ld8(z + np + u), w = ld8(z + 2 * np + u);
		const v8d a = x * x + y * y + w * w;
		const v8l gt = a > mx;
		mx = (v8d)(((v8l)a & gt) | ((v8l)mx & ~gt));
	}
	double m = 0;
	for (int l = 0; l < RT_SOLVER_PAD; l++)
		m = mx[l] > m ? mx[l] : m;
	return m;
}

/* The L-BFGS two-loop recursion, fused: D = H g with H0 = gamma P^-1
 * and z = P^-1 g, each pass updating the vectors and taking the dot
 * product the next step needs. Pair j (0 newest .. cnt - 1 oldest) is ring
 * slot (head - 1 - j) mod M; sg = s_newest^T g (from the step that made
 * it). Returns g^T D. */
#define QN_RING(j) ((head - 1 - (j) + 2 * RT_SOLVER_LBFGS_M) % RT_SOLVER_LBFGS_M)

/* q -= a y, d -= a z, returns v^T (d if dot_d, else q) */
RT_INLINE double qn_pass1(int nb, double a, double *restrict q, double *restrict d,
                          const double *restrict y, const double *restrict z,
                          const double *restrict v, int dot_d)
{
	v8d acc = {0};
	for (int e = 0; e < nb; e += RT_SOLVER_PAD) {
		const v8d qn = ld8(q + e) - a * ld8(y + e), dn = ld8(d + e) - a * ld8(z + e);
		st8(q + e, qn);
		st8(d + e, dn);
		acc += ld8(v + e) * (dot_d ? dn : qn);
	}
	return hsum8(acc);
}

/* d = sc d + c s, returns v^T d */
RT_INLINE double qn_pass2(int nb, double sc, double c, double *restrict d,
                          const double *restrict s, const double *restrict v)
{
	v8d acc = {0};
	for (int e = 0; e < nb; e += RT_SOLVER_PAD) {
		const v8d dn = sc * ld8(d + e) + c * ld8(s + e);
		st8(d + e, dn);
		acc += ld8(v + e) * dn;
	}
	return hsum8(acc);
}

RT_INLINE double qn_direction(int nb, int cnt, int head, double gamma, double sg,
                              const double *restrict G, const double *restrict ZG,
                              double *restrict Qv, double *restrict D, double *const *Sm,
                              double *const *Ym, double *const *Zm, const double *rho,
                              double *alpha)
{
	memcpy(D, ZG, sizeof(double) * (size_t)nb);
	if (cnt == 0)
		return qn_pass2(nb, gamma, 0.0, D, ZG, G);
	memcpy(Qv, G, sizeof(double) * (size_t)nb);
	/* first loop, newest to oldest: alpha_i = rho_i s_i^T q, q -= alpha_i
	 * y_i, z -= alpha_i P^-1 y_i (z in D); the last pass also takes
	 * y_oldest^T z for the second loop */
	double a = rho[QN_RING(0)] * sg;
	for (int j = 0; j < cnt; j++) {
		const int i = QN_RING(j), last = j == cnt - 1;
		alpha[i] = a;
		const double dt = qn_pass1(nb, a, Qv, D, Ym[i], Zm[i], last ? Ym[i] : Sm[QN_RING(j + 1)],
		                           last);
		a = last ? dt : rho[QN_RING(j + 1)] * dt;
	}
	/* second loop, oldest to newest: D = gamma D first, then D += (alpha_i
	 * - beta_i) s_i, beta_i = rho_i y_i^T D; each pass takes the next y^T D,
	 * the last one g^T D */
	double ytd = gamma * a; /* y_oldest^T (gamma D) */
	double sc = gamma;
	for (int j = cnt - 1; j >= 0; j--) {
		const int i = QN_RING(j);
		ytd = qn_pass2(nb, sc, alpha[i] - rho[i] * ytd, D, Sm[i], j > 0 ? Ym[QN_RING(j - 1)] : G);
		sc = 1;
	}
	return ytd;
}

/* After a step: s = T - X, y = H - G, P^-1 y = ZH - ZG into the ring slot;
 * returns s^T y, y^T P^-1 y and s^T H (the next first-loop product). */
RT_INLINE void qn_pair(int nb, const double *restrict T, const double *restrict X,
                       const double *restrict H, const double *restrict G,
                       const double *restrict ZH, const double *restrict ZG, double *restrict Sn,
                       double *restrict Yn, double *restrict Zn, double *sy, double *yzy,
                       double *sh)
{
	v8d a1 = {0}, a2 = {0}, a3 = {0};
	for (int e = 0; e < nb; e += RT_SOLVER_PAD) {
		const v8d h = ld8(H + e), sv = ld8(T + e) - ld8(X + e), yv = h - ld8(G + e),
		          zv = ld8(ZH + e) - ld8(ZG + e);
		st8(Sn + e, sv);
		st8(Yn + e, yv);
		st8(Zn + e, zv);
		a1 += sv * yv;
		a2 += yv * zv;
		a3 += sv * h;
	}
	*sy = hsum8(a1);
	*yzy = hsum8(a2);
	*sh = hsum8(a3);
}

/* ------------------------------------------------------------ preconditioner
 *
 * Gauss-Newton (n <= RT_SOLVER_GN_MAX). P is 3n x 3n, index c n + u for
 * coordinate c of point u, row-major with leading dimension ldp (a
 * multiple of 8) in s->minv; only the upper triangle is used. It is built
 * there, factored in place (P = U^T U) and inverted in place (V = U^-1,
 * upper triangular): P^-1 = V V^T. */

static int gn_ld(int n)
{
	return pad_n(3 * n);
}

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

/* z = P^-1 g = V (V^T g) on SoA blocks (padding of z left zero). gc, t:
 * 3n doubles each. */
#if RT_SOLVER_X86
/* V in single precision, the form the solve applies it in: rows of V in
 * 16-float blocks (block b of row i: V_i,16b..16b+15, zero left of the
 * diagonal and past N), then columns of V (block b of column k:
 * V_16b..,k, zero below the diagonal); off[i] and off[N + k] index their
 * first float. A product V V^T with V rounded is still positive
 * semidefinite: rounding the factor, not the inverse, keeps P^-1 a valid
 * (positive definite) initial inverse Hessian. */
static int gn_ldf(int n)
{
	return (3 * n + 15) / 16 * 16;
}

static size_t gn_f_len(int n)
{
	const int N = 3 * n, nbk = gn_ldf(n) / 16;
	size_t len = 0;
	for (int i = 0; i < N; i++)
		len += 16 * (size_t)(nbk - i / 16) + 16 * (size_t)(i / 16 + 1);
	return len;
}

/* Offsets into the packed V (after the 2N ints of off, 64-byte aligned). */
static void gn_f_layout(int n, int *off)
{
	const int N = 3 * n, nbk = gn_ldf(n) / 16;
	int o = 0;
	for (int i = 0; i < N; i++) {
		off[i] = o;
		o += 16 * (nbk - i / 16);
	}
	for (int k = 0; k < N; k++) {
		off[N + k] = o;
		o += 16 * (k / 16 + 1);
	}
}

static float *gn_f_data(const rt_solver *s)
{
	return (float *)((char *)s->pre_f + (2 * (size_t)(3 * s->n) * sizeof(int) + 63) / 64 * 64);
}

#endif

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

/* Scratch of the preconditioner (s->pre_scratch), in doubles. */
static size_t pre_scratch_len(int n, int kind)
{
	if (kind == PRE_GN)
		return 12 * (size_t)n + 4 * 3 * (size_t)n; /* gn_build tmp; r, acc; gc, t */
	return (size_t)n * n + (size_t)n;
}

#if RT_SOLVER_X86
/* The single-precision factor: offsets, packed V, then gc, t, zf. */
static size_t gn_f_bytes(int n)
{
	const size_t head = (2 * (size_t)(3 * n) * sizeof(int) + 63) / 64 * 64;
	return head + (gn_f_len(n) + 3 * ((size_t)gn_ldf(n) + 16) + 3 * (size_t)n * gn_ldf(n)) *
	                  sizeof(float);
}

static float *gn_f_scratch(const rt_solver *s, int which)
{
	return gn_f_data(s) + gn_f_len(s->n) + (size_t)which * ((size_t)gn_ldf(s->n) + 16);
}

#endif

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

static int pre_build_scalar(rt_solver *s, const double *p, double iso)
{
	return pre_build_body(s, p, iso);
}
static void pre_apply_scalar(const rt_solver *s, const double *g, double *z)
{
	pre_apply_body(s, g, z);
}
static double gn_turn_scalar(const rt_solver *s, const double *p)
{
	return gn_turn(s->n, pad_n(s->n), s->w, p, s->pre_dir);
}
#if RT_SOLVER_X86
RT_AVX2_FN static int pre_build_avx2(rt_solver *s, const double *p, double iso)
{
	return pre_build_body(s, p, iso);
}
RT_AVX2_FN static void pre_apply_avx2(const rt_solver *s, const double *g, double *z)
{
	pre_apply_body(s, g, z);
}
RT_AVX2_FN static double gn_turn_avx2(const rt_solver *s, const double *p)
{
	return gn_turn(s->n, pad_n(s->n), s->w, p, s->pre_dir);
}

/* AVX-512 versions of the Gauss-Newton pieces: the same computations,
 * eight doubles or sixteen floats a step, with FMA. */
RT_AVX512_FN RT_INLINE __mmask8 mask8(int left)
{
	return left <= 0 ? 0 : left >= 8 ? (__mmask8)0xff : (__mmask8)((1u << left) - 1);
}

/* gn_build in AVX-512; with uf non-NULL P goes there in single precision
 * (rows of gn_ldf floats), what chol_f32 factors, instead of m. */
RT_AVX512_FN static void gn_build_avx512(int n, int np, const double *restrict w, double mu,
                                         double iso, const double *restrict p,
                                         double *restrict m, float *restrict uf,
                                         double *restrict dir, double *restrict deg)
{
	const int ld = uf ? gn_ldf(n) : gn_ld(n), npairs = rt_npairs(n);
	const double *px = p, *py = p + np, *pz = p + 2 * np;
	double *ex = dir, *ey = dir + npairs, *ez = dir + 2 * npairs, *ir2 = dir + 3 * npairs;
	static const int cc[6][2] = {{0, 0}, {0, 1}, {0, 2}, {1, 1}, {1, 2}, {2, 2}};
	const double inv_n = 1.0 / n;
	const __m512d tiny = _mm512_set1_pd(RT_R2_TINY), viso = _mm512_set1_pd(iso),
	              third = _mm512_set1_pd(1.0 / 3);
	const __m512i lane = _mm512_setr_epi64(0, 1, 2, 3, 4, 5, 6, 7);

	for (int i = 0; i < 6 * n; i++)
		deg[i] = 0;
	for (int u = 0, k0 = 0; u < n - 1; u++) {
		const int len = n - u - 1, v = u + 1;
		const __m512d xu = _mm512_set1_pd(px[u]), yu = _mm512_set1_pd(py[u]),
		              zu = _mm512_set1_pd(pz[u]);
		__m512d rs[6];
		for (int q = 0; q < 6; q++)
			rs[q] = _mm512_setzero_pd();
		for (int j = 0; j < len; j += 8) {
			const __mmask8 lm = mask8(len - j);
			const int k = k0 + j;
			const __m512d e0 = _mm512_sub_pd(xu, _mm512_maskz_loadu_pd(lm, px + v + j));
			const __m512d e1 = _mm512_sub_pd(yu, _mm512_maskz_loadu_pd(lm, py + v + j));
			const __m512d e2 = _mm512_sub_pd(zu, _mm512_maskz_loadu_pd(lm, pz + v + j));
			const __m512d r2 =
			    _mm512_fmadd_pd(e0, e0, _mm512_fmadd_pd(e1, e1, _mm512_mul_pd(e2, e2)));
			const __mmask8 nz = _mm512_mask_cmp_pd_mask(lm, r2, tiny, _CMP_GT_OQ);
			const __m512d ir = inv_sqrt8(r2, nz);
			const __m512d u0 = _mm512_mul_pd(e0, ir), u1 = _mm512_mul_pd(e1, ir),
			              u2 = _mm512_mul_pd(e2, ir);
			_mm512_mask_storeu_pd(ex + k, lm, u0);
			_mm512_mask_storeu_pd(ey + k, lm, u1);
			_mm512_mask_storeu_pd(ez + k, lm, u2);
			_mm512_mask_storeu_pd(ir2 + k, lm, _mm512_mul_pd(ir, ir));
			const __m512d wk = _mm512_maskz_loadu_pd(lm, w + k);
			const __m512d di =
			    _mm512_mul_pd(wk, _mm512_mask_add_pd(viso, (__mmask8)~nz, viso, third));
			const __m512d w0 = _mm512_mul_pd(wk, u0), w1 = _mm512_mul_pd(wk, u1);
			__m512d b[6];
			b[0] = _mm512_fmadd_pd(w0, u0, di);
			b[1] = _mm512_mul_pd(w0, u1);
			b[2] = _mm512_mul_pd(w0, u2);
			b[3] = _mm512_fmadd_pd(w1, u1, di);
			b[4] = _mm512_mul_pd(w1, u2);
			b[5] = _mm512_fmadd_pd(_mm512_mul_pd(wk, u2), u2, di);
			const __m512i rows = _mm512_mullo_epi64(
			    _mm512_add_epi64(_mm512_set1_epi64(v + j), lane), _mm512_set1_epi64(ld));
			for (int q = 0; q < 6; q++) {
				const int c = cc[q][0], c2 = cc[q][1];
				const size_t at = (size_t)(c * n + u) * ld + c2 * n + v + j;
				const __m512d val = _mm512_sub_pd(_mm512_set1_pd(c == c2 ? inv_n : 0), b[q]);
				double *dq = deg + q * n + v + j;
				if (uf)
					_mm256_mask_storeu_ps(uf + at, lm, _mm512_cvtpd_ps(val));
				else
					_mm512_mask_storeu_pd(m + at, lm, val);
				_mm512_mask_storeu_pd(dq, lm,
				                      _mm512_add_pd(_mm512_maskz_loadu_pd(lm, dq), b[q]));
				rs[q] = _mm512_add_pd(rs[q], b[q]);
				if (c == c2)
					continue;
				/* block (c, c2) below its diagonal: rows c n + v */
				const size_t tat = (size_t)(c * n) * ld + c2 * n + u;
				const __m512d neg = _mm512_sub_pd(_mm512_setzero_pd(), b[q]);
				if (uf)
					_mm512_mask_i64scatter_ps(uf + tat, lm, rows, _mm512_cvtpd_ps(neg), 4);
				else
					_mm512_mask_i64scatter_pd(m + tat, lm, rows, neg, 8);
			}
		}
		for (int q = 0; q < 6; q++)
			deg[q * n + u] += _mm512_reduce_add_pd(rs[q]);
		k0 += len;
	}
	for (int q = 0; q < 6; q++) {
		const int c = cc[q][0], c2 = cc[q][1];
		for (int u = 0; u < n; u++) {
			const double dv = (c == c2 ? inv_n + mu : 0) + deg[q * n + u];
			const size_t at = (size_t)(c * n + u) * ld + c2 * n + u;
			if (uf)
				uf[at] = (float)dv;
			else
				m[at] = dv;
		}
	}
}

/* The Cholesky factor P = U^T U in double precision, left-looking: each
 * row of U is accumulated in registers, eight columns a vector, up to
 * eight vectors at once, and stored once (the right-looking form's
 * repeated loads and stores of the same rows cost more than its arithmetic
 * here). Entries left of the diagonal are scratch: they only ever feed
 * entries left of the diagonal. r: the reciprocal pivots. Used when the
 * single-precision factorisation (chol_f32) cannot resolve P. */
#define RT_CHOL_VB 8 /* vectors per pass */

RT_AVX512_FN static int chol_avx512(int N, int ld, double *restrict m, double *restrict r)
{
	for (int j = 0; j < N; j++) {
		double *restrict uj = m + (size_t)j * ld;
		const double mjj = uj[j];
		/* row j minus sum_{i<j} U_ij U_i., columns from j rounded down */
		for (int c0 = j / 8 * 8; c0 < N; c0 += 8 * RT_CHOL_VB) {
			const int nv = (N - c0 + 7) / 8 < RT_CHOL_VB ? (N - c0 + 7) / 8 : RT_CHOL_VB;
			__m512d a[RT_CHOL_VB], b[RT_CHOL_VB];
			for (int q = 0; q < RT_CHOL_VB; q++) {
				a[q] = q < nv ? _mm512_loadu_pd(uj + c0 + 8 * q) : _mm512_setzero_pd();
				b[q] = _mm512_setzero_pd();
			}
			int i = 0;
			for (; i + 2 <= j; i += 2) {
				const double *restrict ui = m + (size_t)i * ld + c0, *restrict ui1 = ui + ld;
				const __m512d ci = _mm512_set1_pd(ui[j - c0]), ci1 = _mm512_set1_pd(ui1[j - c0]);
				for (int q = 0; q < RT_CHOL_VB; q++)
					if (q < nv) {
						a[q] = _mm512_fnmadd_pd(ci, _mm512_loadu_pd(ui + 8 * q), a[q]);
						b[q] = _mm512_fnmadd_pd(ci1, _mm512_loadu_pd(ui1 + 8 * q), b[q]);
					}
			}
			if (i < j) {
				const double *restrict ui = m + (size_t)i * ld + c0;
				const __m512d ci = _mm512_set1_pd(ui[j - c0]);
				for (int q = 0; q < RT_CHOL_VB; q++)
					if (q < nv)
						a[q] = _mm512_fnmadd_pd(ci, _mm512_loadu_pd(ui + 8 * q), a[q]);
			}
			for (int q = 0; q < nv; q++)
				_mm512_storeu_pd(uj + c0 + 8 * q, _mm512_add_pd(a[q], b[q]));
		}
		double dj = uj[j];
		if (!(dj > 1e-12 * (1.0 + fabs(mjj))))
			return -1;
		dj = sqrt(dj);
		const double id = 1.0 / dj;
		r[j] = id;
		const __m512d vid = _mm512_set1_pd(id);
		for (int k = j / 8 * 8; k < N; k += 8)
			_mm512_storeu_pd(uj + k, _mm512_mul_pd(vid, _mm512_loadu_pd(uj + k)));
		uj[j] = dj;
	}
	return 0;
}

/* P = U^T U in single precision, left-looking like chol_inv_avx512, on
 * the float copy uf of P's upper triangle (N rows of ldf floats). A pivot
 * below RT_CHOL_F32_REL of its row's diagonal is where single precision
 * stops resolving the matrix: returns -1 there (the caller factors in
 * double instead). r: the reciprocal pivots (doubles). */
#define RT_CHOL_F32_REL 1e-5
RT_AVX512_FN static int chol_f32(int N, int ldf, float *restrict uf, double *restrict r)
{
	for (int j = 0; j < N; j++) {
		float *restrict uj = uf + (size_t)j * ldf;
		const float mjj = uj[j];
		/* each vector of row j from the diagonal's block on: minus
		 * sum_{i<j} U_ij U_i., four partial sums */
		for (int c = j / 16 * 16; c < N; c += 16) {
			__m512 a0 = _mm512_load_ps(uj + c), a1 = _mm512_setzero_ps(), a2 = a1, a3 = a1;
			const float *restrict ui = uf + c;
			int i = 0;
			for (; i + 4 <= j; i += 4, ui += 4 * ldf) {
				a0 = _mm512_fnmadd_ps(_mm512_set1_ps(ui[j - c]), _mm512_load_ps(ui), a0);
				a1 = _mm512_fnmadd_ps(_mm512_set1_ps(ui[ldf + j - c]),
				                      _mm512_load_ps(ui + ldf), a1);
				a2 = _mm512_fnmadd_ps(_mm512_set1_ps(ui[2 * ldf + j - c]),
				                      _mm512_load_ps(ui + 2 * ldf), a2);
				a3 = _mm512_fnmadd_ps(_mm512_set1_ps(ui[3 * ldf + j - c]),
				                      _mm512_load_ps(ui + 3 * ldf), a3);
			}
			for (; i < j; i++, ui += ldf)
				a0 = _mm512_fnmadd_ps(_mm512_set1_ps(ui[j - c]), _mm512_load_ps(ui), a0);
			_mm512_store_ps(uj + c, _mm512_add_ps(_mm512_add_ps(a0, a1), _mm512_add_ps(a2, a3)));
		}
		const float dj = uj[j];
		if (!(dj > RT_CHOL_F32_REL * mjj))
			return -1;
		const float sq = sqrtf(dj), id = 1.0f / sq;
		r[j] = id;
		const __m512 vid = _mm512_set1_ps(id);
		for (int k = j / 16 * 16; k < N; k += 16)
			_mm512_store_ps(uj + k, _mm512_mul_ps(vid, _mm512_load_ps(uj + k)));
		uj[j] = sq;
		for (int k = j / 16 * 16; k < j; k++) /* left of the diagonal: zero */
			uj[k] = 0;
	}
	return 0;
}

RT_AVX512_FN static void f32_copy_upper(int n, const double *restrict m, float *restrict uf)
{
	const int N = 3 * n, ld = gn_ld(n), ldf = gn_ldf(n);
	for (int i = 0; i < N; i++) {
		const double *restrict mi = m + (size_t)i * ld;
		float *restrict fi = uf + (size_t)i * ldf;
		for (int c = 0; c < ldf; c += 8) {
			const __mmask8 lm = c + 8 <= i ? 0 : mask8(N - c) & (__mmask8)(0xffu << (i > c ? i - c : 0));
			_mm256_store_ps(fi + c, _mm512_cvtpd_ps(_mm512_maskz_loadu_pd(lm, mi + c)));
		}
	}
}

RT_AVX512_FN static void inv_pack_f32(int n, const double *restrict r, float *restrict uf,
                                      const int *restrict off, float *restrict vf)
{
	const int N = 3 * n, ldf = gn_ldf(n);
	for (int i = N - 1; i >= 0; i--) {
		float *restrict ui = uf + (size_t)i * ldf;
		float urow[RT_SOLVER_GN_MAX * 3 + 16];
		memcpy(urow + i, ui + i, sizeof(float) * (size_t)(N - i));
		const __m512 ri = _mm512_set1_ps((float)r[i]);
		/* each vector of row i from the diagonal's block on: e_i minus
		 * sum_{j>i} U_ij V_j., rows j up to the vector's last column
		 * (V_jk = 0 for j > k), four partial sums */
		for (int c = i / 16 * 16; c < N; c += 16) {
			__m512 a0 = _mm512_setzero_ps(), a1 = a0, a2 = a0, a3 = a0;
			if (i >= c)
				a0 = _mm512_mask_mov_ps(a0, (__mmask16)(1u << (i - c)), _mm512_set1_ps(1.0f));
			const int jend = c + 16 < N ? c + 16 : N;
			int j = i + 1;
			const float *restrict vj = uf + (size_t)j * ldf + c;
			for (; j + 4 <= jend; j += 4, vj += 4 * ldf) {
				a0 = _mm512_fnmadd_ps(_mm512_set1_ps(urow[j]), _mm512_load_ps(vj), a0);
				a1 = _mm512_fnmadd_ps(_mm512_set1_ps(urow[j + 1]), _mm512_load_ps(vj + ldf), a1);
				a2 = _mm512_fnmadd_ps(_mm512_set1_ps(urow[j + 2]),
				                      _mm512_load_ps(vj + 2 * ldf), a2);
				a3 = _mm512_fnmadd_ps(_mm512_set1_ps(urow[j + 3]),
				                      _mm512_load_ps(vj + 3 * ldf), a3);
			}
			for (; j < jend; j++, vj += ldf)
				a0 = _mm512_fnmadd_ps(_mm512_set1_ps(urow[j]), _mm512_load_ps(vj), a0);
			_mm512_store_ps(ui + c, _mm512_mul_ps(
			                            _mm512_add_ps(_mm512_add_ps(a0, a1), _mm512_add_ps(a2, a3)),
			                            ri));
		}
	}
	/* rows of V: their blocks from the diagonal's on */
	for (int i = 0; i < N; i++) {
		const int c0 = i / 16 * 16;
		memcpy(vf + off[i], uf + (size_t)i * ldf + c0, sizeof(float) * (size_t)(ldf - c0));
	}
	/* columns of V: column k, rows q0 .. q0 + 15 = row k - kc of the
	 * transposed tile */
	const __m512i a0 = _mm512_setr_epi32(0, 16, 2, 18, 4, 20, 6, 22, 8, 24, 10, 26, 12, 28, 14, 30),
	              a1 = _mm512_setr_epi32(1, 17, 3, 19, 5, 21, 7, 23, 9, 25, 11, 27, 13, 29, 15, 31),
	              b0 = _mm512_setr_epi32(0, 1, 16, 17, 4, 5, 20, 21, 8, 9, 24, 25, 12, 13, 28, 29),
	              b1 = _mm512_setr_epi32(2, 3, 18, 19, 6, 7, 22, 23, 10, 11, 26, 27, 14, 15, 30, 31),
	              c0v = _mm512_setr_epi32(0, 1, 2, 3, 16, 17, 18, 19, 8, 9, 10, 11, 24, 25, 26, 27),
	              c1v = _mm512_setr_epi32(4, 5, 6, 7, 20, 21, 22, 23, 12, 13, 14, 15, 28, 29, 30, 31),
	              d0 = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 16, 17, 18, 19, 20, 21, 22, 23),
	              d1 = _mm512_setr_epi32(8, 9, 10, 11, 12, 13, 14, 15, 24, 25, 26, 27, 28, 29, 30, 31);
	for (int q0 = 0; q0 < ldf; q0 += 16)
		for (int kc = q0; kc < N; kc += 16) {
			__m512 t[16], u[16];
			for (int l = 0; l < 16; l++)
				t[l] = q0 + l < N ? _mm512_load_ps(uf + (size_t)(q0 + l) * ldf + kc)
				                  : _mm512_setzero_ps();
			for (int l = 0; l < 16; l += 2) {
				u[l] = _mm512_permutex2var_ps(t[l], a0, t[l + 1]);
				u[l + 1] = _mm512_permutex2var_ps(t[l], a1, t[l + 1]);
			}
			for (int l = 0; l < 16; l += 4)
				for (int h = 0; h < 2; h++) {
					t[l + h] = _mm512_permutex2var_ps(u[l + h], b0, u[l + h + 2]);
					t[l + h + 2] = _mm512_permutex2var_ps(u[l + h], b1, u[l + h + 2]);
				}
			for (int l = 0; l < 16; l += 8)
				for (int h = 0; h < 4; h++) {
					u[l + h] = _mm512_permutex2var_ps(t[l + h], c0v, t[l + h + 4]);
					u[l + h + 4] = _mm512_permutex2var_ps(t[l + h], c1v, t[l + h + 4]);
				}
			for (int h = 0; h < 8; h++) {
				t[h] = _mm512_permutex2var_ps(u[h], d0, u[h + 8]);
				t[h + 8] = _mm512_permutex2var_ps(u[h], d1, u[h + 8]);
			}
			for (int l = 0; l < 16 && kc + l < N; l++)
				_mm512_store_ps(vf + off[N + kc + l] + q0, t[l]);
		}
}

/* a0..a3 += sum_{r < rows} x[r] * (the 16 floats at base + r stride), the
 * rows dealt round the four accumulators (r mod 4; the tail into a0). Both
 * triangular products of gn_apply_avx512. */
RT_AVX512_FN RT_INLINE void f32_rows16(const float *restrict base, int stride,
                                       const float *restrict x, int rows, __m512 *a0,
                                       __m512 *a1, __m512 *a2, __m512 *a3)
{
	int r = 0;
	for (; r + 4 <= rows; r += 4) {
		*a0 = _mm512_fmadd_ps(_mm512_set1_ps(x[r]), _mm512_load_ps(base + r * stride), *a0);
		*a1 = _mm512_fmadd_ps(_mm512_set1_ps(x[r + 1]),
		                      _mm512_load_ps(base + (r + 1) * stride), *a1);
		*a2 = _mm512_fmadd_ps(_mm512_set1_ps(x[r + 2]),
		                      _mm512_load_ps(base + (r + 2) * stride), *a2);
		*a3 = _mm512_fmadd_ps(_mm512_set1_ps(x[r + 3]),
		                      _mm512_load_ps(base + (r + 3) * stride), *a3);
	}
	for (; r < rows; r++)
		*a0 = _mm512_fmadd_ps(_mm512_set1_ps(x[r]), _mm512_load_ps(base + r * stride), *a0);
}

RT_AVX512_FN static void gn_apply_avx512(int n, int np, const int *restrict off,
                                         const float *restrict vf, const double *restrict g,
                                         double *restrict z, float *restrict gc,
                                         float *restrict t)
{
	const int N = 3 * n, nbk = gn_ldf(n) / 16;
	for (int c = 0; c < 3; c++)
		for (int u = 0; u < n; u += 8)
			_mm256_storeu_ps(gc + c * n + u, _mm512_cvtpd_ps(_mm512_loadu_pd(g + c * np + u)));
	for (int k = N; k < 16 * nbk; k++)
		gc[k] = 0;
	/* t = V^T gc, one output block b at a time, over the 16-row groups q
	 * <= b; within a group the rows are evenly spaced (16 (nbk - q)
	 * floats) */
	for (int b = 0; b < nbk; b++) {
		__m512 a0 = _mm512_setzero_ps(), a1 = a0, a2 = a0, a3 = a0;
		for (int q = 0; q <= b; q++) {
			const float *restrict base = vf + off[16 * q] + 16 * (b - q);
			const float *restrict gq = gc + 16 * q;
			const int stride = 16 * (nbk - q), rows = N - 16 * q < 16 ? N - 16 * q : 16;
			f32_rows16(base, stride, gq, rows, &a0, &a1, &a2, &a3);
		}
		_mm512_store_ps(t + 16 * b, _mm512_add_ps(_mm512_add_ps(a0, a1), _mm512_add_ps(a2, a3)));
	}
	/* z = V t, one output block b at a time, over the column groups q >= b
	 * (columns of group q: 16 (q + 1) floats apart) */
	const int *offc = off + N;
	for (int b = 0; b < nbk; b++) {
		__m512 a0 = _mm512_setzero_ps(), a1 = a0, a2 = a0, a3 = a0;
		for (int q = b; q < nbk; q++) {
			const float *restrict base = vf + offc[16 * q] + 16 * b;
			const float *restrict tq = t + 16 * q;
			const int stride = 16 * (q + 1), cols = N - 16 * q < 16 ? N - 16 * q : 16;
			f32_rows16(base, stride, tq, cols, &a0, &a1, &a2, &a3);
		}
		_mm512_store_ps(gc + 16 * b, _mm512_add_ps(_mm512_add_ps(a0, a1), _mm512_add_ps(a2, a3)));
	}
	for (int c = 0; c < 3; c++)
		for (int u = 0; u < n; u += 8) {
			const __mmask8 lm = mask8(n - u);
			_mm512_mask_storeu_pd(z + c * np + u, lm,
			                      _mm512_cvtps_pd(_mm256_loadu_ps(gc + c * n + u)));
		}
}

RT_AVX512_FN static double gn_turn_avx512(const rt_solver *s, const double *p)
{
	const int n = s->n, np = pad_n(n), npairs = s->npairs;
	const double *w = s->w, *dir = s->pre_dir;
	const double *px = p, *py = p + np, *pz = p + 2 * np;
	const double *ex = dir, *ey = dir + npairs, *ez = dir + 2 * npairs, *ir2 = dir + 3 * npairs;
	__m512d acc = _mm512_setzero_pd(), wac = _mm512_setzero_pd();
	for (int u = 0, k0 = 0; u < n - 1; u++) {
		const int len = n - u - 1, v = u + 1;
		const __m512d xu = _mm512_set1_pd(px[u]), yu = _mm512_set1_pd(py[u]),
		              zu = _mm512_set1_pd(pz[u]);
		for (int j = 0; j < len; j += 8) {
			const __mmask8 lm = mask8(len - j);
			const int k = k0 + j;
			const __m512d e0 = _mm512_sub_pd(xu, _mm512_maskz_loadu_pd(lm, px + v + j));
			const __m512d e1 = _mm512_sub_pd(yu, _mm512_maskz_loadu_pd(lm, py + v + j));
			const __m512d e2 = _mm512_sub_pd(zu, _mm512_maskz_loadu_pd(lm, pz + v + j));
			const __m512d dt = _mm512_fmadd_pd(
			    e0, _mm512_maskz_loadu_pd(lm, ex + k),
			    _mm512_fmadd_pd(e1, _mm512_maskz_loadu_pd(lm, ey + k),
			                    _mm512_mul_pd(e2, _mm512_maskz_loadu_pd(lm, ez + k))));
			const __m512d r2 =
			    _mm512_fmadd_pd(e0, e0, _mm512_fmadd_pd(e1, e1, _mm512_mul_pd(e2, e2)));
			const __m512d perp = _mm512_fnmadd_pd(dt, dt, r2);
			const __m512d wk = _mm512_maskz_loadu_pd(lm, w + k);
			acc = _mm512_fmadd_pd(_mm512_mul_pd(wk, perp), _mm512_maskz_loadu_pd(lm, ir2 + k),
			                      acc);
			wac = _mm512_add_pd(wac, wk);
		}
		k0 += len;
	}
	const double a = _mm512_reduce_add_pd(acc), ws = _mm512_reduce_add_pd(wac);
	return ws > 0 ? a / ws : 0;
}

RT_AVX512_FN static int pre_build_avx512(rt_solver *s, const double *p, double iso)
{
	const int n = s->n, np = pad_n(n);
	double *sc = s->pre_scratch;
	if (s->pre_kind == PRE_GN) {
		/* built and factored in single precision when that resolves P,
		 * else in double (then converted); the inverse is single
		 * precision either way */
		float *uf = gn_f_scratch(s, 3);
		gn_build_avx512(n, np, s->w, s->mu_pre, iso, p, NULL, uf, s->pre_dir, sc);
		if (chol_f32(3 * n, gn_ldf(n), uf, sc + 12 * n)) {
			gn_build_avx512(n, np, s->w, s->mu_pre, iso, p, s->minv, NULL, s->pre_dir, sc);
			if (chol_avx512(3 * n, gn_ld(n), s->minv, sc + 12 * n))
				return -1;
			f32_copy_upper(n, s->minv, uf);
		}
		inv_pack_f32(n, sc + 12 * n, uf, (const int *)s->pre_f, gn_f_data(s));
		if (s->f32) { /* the directions in step order, for the fused turn test */
			f32_tab *t = s->f32;
			const size_t ls = (size_t)t->nsteps * 16;
			for (int c = 0; c < 4; c++)
				f32_gather(t, s->pre_dir + (size_t)c * s->npairs, t->u + c * ls);
		}
		return 0;
	}
	return lap_build(n, np, s->w, s->mu_pre, sc, sc + (size_t)n * n, s->minv) ? -1 : 0;
}

RT_AVX512_FN static void pre_apply_avx512(const rt_solver *s, const double *g, double *z)
{
	const int n = s->n, np = pad_n(n);
	if (s->pre_kind == PRE_GN)
		gn_apply_avx512(n, np, (const int *)s->pre_f, gn_f_data(s), g, z, gn_f_scratch(s, 0),
		                gn_f_scratch(s, 1));
	else
		lap_apply(n, np, s->minv, g, z);
}
#endif

static int pre_build_isa(rt_solver *s, const double *p, double iso)
{
#if RT_SOLVER_X86
	if (s->isa == RT_ISA_AVX512)
		return pre_build_avx512(s, p, iso);
	if (s->isa == RT_ISA_AVX2)
		return pre_build_avx2(s, p, iso);
#endif
	return pre_build_scalar(s, p, iso);
}

static void pre_apply(const rt_solver *s, const double *g, double *z)
{
#if RT_SOLVER_X86
	if (s->isa == RT_ISA_AVX512) {
		pre_apply_avx512(s, g, z);
		return;
	}
	if (s->isa == RT_ISA_AVX2) {
		pre_apply_avx2(s, g, z);
		return;
	}
#endif
	pre_apply_scalar(s, g, z);
}

static double pre_turned(const rt_solver *s, const double *p)
{
#if RT_SOLVER_X86
	if (s->isa == RT_ISA_AVX512)
		return gn_turn_avx512(s, p);
	if (s->isa == RT_ISA_AVX2)
		return gn_turn_avx2(s, p);
#endif
	return gn_turn_scalar(s, p);
}

/* (Re)build the preconditioner at the SoA pose p from the current
 * weights. Should rounding make P look singular (it is positive definite
 * whenever the weighted pair graph is connected or mu > 0, which
 * rt_solver_set_weights checks), the isotropic part is raised to the
 * weights themselves (P >= the Laplacian); failing that, the solve runs
 * unpreconditioned (pre_state 2: P = 4 wscale I). */
static void pre_build(rt_solver *s, const double *p)
{
	if (pre_build_isa(s, p, RT_SOLVER_GN_ISO) && (s->pre_kind != PRE_GN || pre_build_isa(s, p, 1.0)))
		s->pre_state = 2;
	else
		s->pre_state = 1;
	memcpy(s->pre_w, s->w, sizeof(double) * (size_t)s->npairs);
}

/* ------------------------------------------------------------ setup */

/* wscale: the largest weighted degree sum_v w_uv. */
#define RT_SOLVER_DEG_MAX 1024 /* stack buffer for the degree pass */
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

/* Is the graph of the pairs with w > 0 connected? O(pairs); all weights
 * positive (the position input's case) answers at once. */
static int connected(int n, const double *w)
{
	const int npairs = rt_npairs(n);
	int k = 0;
	while (k < npairs && w[k] > 0)
		k++;
	if (k == npairs)
		return 1;
	/* grow the component of point 0: a point joins when a pair to a member
	 * has weight; repeat until nothing joins (a few sweeps in practice) */
	unsigned char in[RT_SOLVER_MAX_N > 4096 ? 4096 : RT_SOLVER_MAX_N];
	if (n > (int)sizeof in)
		return 1; /* not checked: the build will tell */
	memset(in, 0, (size_t)n);
	in[0] = 1;
	int count = 1, grew = 1;
	while (grew && count < n) {
		grew = 0;
		for (int u = 0, kk = 0; u < n; u++)
			for (int v = u + 1; v < n; v++, kk++)
				if (w[kk] > 0 && in[u] != in[v]) {
					in[u] = in[v] = 1;
					count++;
					grew = 1;
				}
	}
	return count == n;
}

/* One pass over new weights w: are they all finite and >= 0, is one of
 * them 0, the largest weighted degree, and (pw non-NULL) has the
 * preconditioner's stiffness at some point moved by more than tol: sum_v
 * |w_uv - pw_uv| > tol sum_v pw_uv? Per point rather than per pair: a
 * weak pair doubling next to stiff bones changes nothing that matters.
 * Needs n <= RT_SOLVER_DEG_MAX. */
typedef struct wscan {
	int bad, zero, moved;
	double wscale;
} wscan;

/* In eight-lane vectors with a fixed order, so that every instruction set
 * (and rt_solver_init) gets the same wscale, to the bit. */
RT_INLINE void weights_scan_body(int n, const double *restrict w, const double *restrict pw,
                                 double tol, wscan *o)
{
	double deg[RT_SOLVER_DEG_MAX + 8], dd[RT_SOLVER_DEG_MAX + 8], db[RT_SOLVER_DEG_MAX + 8];
	for (int u = 0; u < n + 8; u++)
		deg[u] = dd[u] = db[u] = 0;
	const v8d zero = {0}, big = zero + 1.7976931348623157e308;
	const v8l lane = {0, 1, 2, 3, 4, 5, 6, 7}, absm = (v8l){0} + 0x7fffffffffffffffLL;
	v8l bad = {0}, zr = {0};
	for (int u = 0, k = 0; u < n - 1; u++) {
		const int len = n - u - 1;
		v8d sum = zero, sd = zero, sb = zero;
		for (int j = 0; j < len; j += 8) {
			v8d x = zero, p = zero;
			if (len - j >= 8) {
				x = ld8(w + k + j);
				if (pw)
					p = ld8(pw + k + j);
			} else {
				for (int l = 0; l < len - j; l++) {
					x[l] = w[k + j + l];
					if (pw)
						p[l] = pw[k + j + l];
				}
			}
			const v8l valid = lane < (v8l){0} + (len - j);
			bad |= (~(x >= zero) | (x > big)) & valid; /* NaN, < 0, +inf */
			zr |= (x == zero) & valid;
			sum += x;
			st8(deg + u + 1 + j, ld8(deg + u + 1 + j) + x);
			if (pw) {
				const v8d c = (v8d)((v8l)(x - p) & absm);
				sd += c;
				sb += p;
				st8(dd + u + 1 + j, ld8(dd + u + 1 + j) + c);
				st8(db + u + 1 + j, ld8(db + u + 1 + j) + p);
			}
		}
		deg[u] += hsum8(sum);
		if (pw) {
			dd[u] += hsum8(sd);
			db[u] += hsum8(sb);
		}
		k += len;
	}
	double m = 0;
	int moved = 0, anybad = 0, anyzero = 0;
	for (int l = 0; l < 8; l++) {
		anybad |= bad[l] != 0;
		anyzero |= zr[l] != 0;
	}
	for (int u = 0; u < n; u++) {
		m = deg[u] > m ? deg[u] : m;
		moved |= pw && !(dd[u] <= tol * db[u]);
	}
	o->bad = anybad;
	o->zero = anyzero;
	o->moved = moved;
	o->wscale = m;
}

static void weights_scan_c(int n, const double *w, const double *pw, double tol, wscan *o)
{
	weights_scan_body(n, w, pw, tol, o);
}
#if RT_SOLVER_X86
/* The same in AVX-512 intrinsics, operation for operation (masked loads
 * give the zero lanes, the row sums are added up as hsum8 does): the same
 * bits, several times faster than the compiler's rendering of the GNU C
 * vectors with their scalar tails. */
RT_AVX512_FN static double hsum8_512(__m512d v)
{
	double a[8];
	_mm512_storeu_pd(a, v);
	return ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]));
}

RT_AVX512_FN static void weights_scan_avx512(int n, const double *restrict w,
                                             const double *restrict pw, double tol, wscan *o)
{
	double deg[RT_SOLVER_DEG_MAX + 8], dd[RT_SOLVER_DEG_MAX + 8], db[RT_SOLVER_DEG_MAX + 8];
	for (int u = 0; u < n + 8; u++)
		deg[u] = dd[u] = db[u] = 0;
	const __m512d big = _mm512_set1_pd(1.7976931348623157e308), zero = _mm512_setzero_pd();
	const __m512i absm = _mm512_set1_epi64(0x7fffffffffffffffLL);
	__mmask8 bad = 0, zr = 0;
	for (int u = 0, k = 0; u < n - 1; u++) {
		const int len = n - u - 1;
		__m512d sum = zero, sd = zero, sb = zero;
		for (int j = 0; j < len; j += 8) {
			const __mmask8 lm = mask8(len - j);
			const __m512d x = _mm512_maskz_loadu_pd(lm, w + k + j);
			bad |= _mm512_mask_cmp_pd_mask(lm, x, zero, _CMP_NGE_UQ) |
			       _mm512_mask_cmp_pd_mask(lm, x, big, _CMP_NLE_UQ);
			zr |= _mm512_mask_cmp_pd_mask(lm, x, zero, _CMP_EQ_OQ);
			sum = _mm512_add_pd(sum, x);
			double *dq = deg + u + 1 + j;
			_mm512_storeu_pd(dq, _mm512_add_pd(_mm512_loadu_pd(dq), x));
			if (pw) {
				const __m512d p = _mm512_maskz_loadu_pd(lm, pw + k + j);
				const __m512d c = _mm512_castsi512_pd(
				    _mm512_and_si512(_mm512_castpd_si512(_mm512_sub_pd(x, p)), absm));
				sd = _mm512_add_pd(sd, c);
				sb = _mm512_add_pd(sb, p);
				double *q1 = dd + u + 1 + j, *q2 = db + u + 1 + j;
				_mm512_storeu_pd(q1, _mm512_add_pd(_mm512_loadu_pd(q1), c));
				_mm512_storeu_pd(q2, _mm512_add_pd(_mm512_loadu_pd(q2), p));
			}
		}
		deg[u] += hsum8_512(sum);
		if (pw) {
			dd[u] += hsum8_512(sd);
			db[u] += hsum8_512(sb);
		}
		k += len;
	}
	double m = 0;
	int moved = 0;
	for (int u = 0; u < n; u++) {
		m = deg[u] > m ? deg[u] : m;
		moved |= pw && !(dd[u] <= tol * db[u]);
	}
	o->bad = bad != 0;
	o->zero = zr != 0;
	o->moved = moved;
	o->wscale = m;
}
#endif

int rt_solver_set_weights(rt_solver *s, const double *w)
{
	if (!s || !w)
		return RT_ERR_INVALID;
	const int ask = s->minv && s->pre_state != 0 && s->pre_tol > 0;
	wscan sc;
	if (s->n > RT_SOLVER_DEG_MAX) {
		sc.bad = sc.zero = sc.moved = 0;
		sc.wscale = 0;
		for (int k = 0; k < s->npairs; k++) {
			sc.bad |= !(isfinite(w[k]) && w[k] >= 0);
			sc.zero |= w[k] == 0;
			if (ask)
				sc.moved |= !(fabs(w[k] - s->pre_w[k]) <= s->pre_tol * s->pre_w[k]);
		}
		if (!sc.bad)
			sc.wscale = max_degree(s->n, w);
	}
#if RT_SOLVER_X86
	else if (s->isa == RT_ISA_AVX512)
		weights_scan_avx512(s->n, w, ask ? s->pre_w : NULL, s->pre_tol, &sc);
#endif
	else
		weights_scan_c(s->n, w, ask ? s->pre_w : NULL, s->pre_tol, &sc);
	if (sc.bad)
		return RT_ERR_INVALID;
	if (s->minv && !(s->mu_pre > 0) && sc.zero && !connected(s->n, w))
		return RT_ERR_INVALID;
	s->w = w;
	s->wscale = sc.wscale;
	s->f32_w = 0;
	/* the preconditioner need not be exact: it is kept while no weight has
	 * moved more than pre_tol from the ones it was built with (the line
	 * search covers the difference); pre_tol 0: rebuilt at every change */
	if (s->minv && s->pre_state != 0 && (s->pre_tol <= 0 || sc.moved))
		s->pre_state = 0;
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

int rt_solver_set_sides(rt_solver *s, const rt_side *sides, int n)
{
	if (n < 0 || n > RT_SOLVER_MAX_SIDES || (n > 0 && !sides))
		return RT_ERR_INVALID;
	for (int i = 0; i < n; i++) {
		const rt_side *h = &sides[i];
		if (h->a < 0 || h->a >= s->n || h->b < 0 || h->b >= s->n || h->c < 0 ||
		    h->c >= s->n || !isfinite(h->lam) || !isfinite(h->margin) || !isfinite(h->k) ||
		    h->k < 0 || !isfinite(h->e[0]) || !isfinite(h->e[1]) || !isfinite(h->e[2]))
			return RT_ERR_INVALID;
	}
	if (n > 0)
		memcpy(s->sides, sides, sizeof *sides * (size_t)n);
	s->nsides = n;
	return 0;
}

static void pre_free(rt_solver *s)
{
	free(s->minv);
	free(s->pre_scratch);
	free(s->pre_w);
	free(s->pre_dir);
	free(s->pre_f);
	s->minv = s->pre_scratch = s->pre_w = s->pre_dir = NULL;
	s->pre_f = NULL;
	s->pre_kind = PRE_NONE;
	s->pre_state = 0;
}

int rt_solver_precondition(rt_solver *s, int on, double mu, rt_err *err)
{
	pre_free(s);
	s->lambda = 0; /* the step's units change */
	if (!on)
		return 0;
	if (!isfinite(mu) || mu < 0)
		return rt_err_set(err, RT_ERR_INVALID, "preconditioner: mu = %g must be >= 0", mu);
	if (!(mu > 0) && !connected(s->n, s->w))
		return rt_err_set(err, RT_ERR_INVALID,
		                  "preconditioner is singular: the weighted pair graph is not "
		                  "connected");
	const int n = s->n, np = pad_n(n);
	const int kind = n <= RT_SOLVER_GN_MAX ? PRE_GN : PRE_LAP;
	const size_t mat = kind == PRE_GN ? (size_t)3 * n * (size_t)gn_ld(n) : (size_t)n * np;
	s->minv = aligned_alloc(64, (mat * sizeof(double) + 63) / 64 * 64);
	s->pre_scratch = malloc(pre_scratch_len(n, kind) * sizeof(double));
	s->pre_w = malloc((size_t)s->npairs * sizeof(double));
	s->pre_dir = kind == PRE_GN ? malloc(4 * (size_t)s->npairs * sizeof(double)) : NULL;
#if RT_SOLVER_X86
	/* the AVX-512 path's single-precision factor */
	s->pre_f = kind == PRE_GN ? aligned_alloc(64, (gn_f_bytes(n) + 63) / 64 * 64) : NULL;
	const int f_missing = kind == PRE_GN && !s->pre_f;
#else
	const int f_missing = 0;
#endif
	if (!s->minv || !s->pre_scratch || !s->pre_w || (kind == PRE_GN && !s->pre_dir) ||
	    f_missing) {
		pre_free(s);
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for the preconditioner");
	}
	memset(s->minv, 0, mat * sizeof(double));
#if RT_SOLVER_X86
	if (kind == PRE_GN) {
		memset(s->pre_f, 0, gn_f_bytes(n));
		gn_f_layout(n, (int *)s->pre_f);
	}
#endif
	s->pre_kind = kind;
	s->mu_pre = mu;
	s->pre_state = 0;
	if (kind == PRE_LAP) { /* pose-free: build now, as it will be */
		pre_build(s, NULL);
		if (s->pre_state != 1) {
			pre_free(s);
			return rt_err_set(err, RT_ERR_INVALID,
			                  "preconditioner is singular: the weighted pair graph is "
			                  "not connected");
		}
	}
	return 0;
}

double rt_solver_pre_turn_default(int n)
{
	/* a rebuild costs O(n^3), an iteration O(n^2): the larger the body,
	 * the more turn it takes for a rebuild to pay (measured: 0.002 at 28
	 * points, 0.008 at 57; fewer points are not rebuilt more often) */
	const double t = RT_SOLVER_PRE_TURN * (n / 28.0) * (n / 28.0);
	return t < RT_SOLVER_PRE_TURN ? RT_SOLVER_PRE_TURN : t > 0.02 ? 0.02 : t;
}

void rt_solver_forget(rt_solver *s)
{
	s->lambda = 0;
	if (s->pre_kind == PRE_GN)
		s->pre_state = 0;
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

	double wscale;
	if (n > RT_SOLVER_DEG_MAX) {
		wscale = max_degree(n, w);
	} else {
		wscan sc;
		weights_scan_c(n, w, NULL, 0, &sc);
		wscale = sc.wscale;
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
	s->pre_turn = rt_solver_pre_turn_default(n);
	s->isa = rt_solver_isa_default();
#if RT_SOLVER_X86
	/* the single-precision tables, for the AVX-512 kernels */
	s->f32 = aligned_alloc(64, (f32_bytes(n) + 63) / 64 * 64);
	if (!s->f32) {
		free(ws);
		memset(s, 0, sizeof *s);
		return rt_err_set(err, RT_ERR_NOMEM, "%s:%d: solver tables for %d points", __FILE__,
		                  __LINE__, n);
	}
	memset(s->f32, 0, f32_bytes(n));
	f32_init(s->f32, n);
#endif
	return 0;
}

void rt_solver_free(rt_solver *s)
{
	if (!s)
		return;
	free(s->ws);
	free(s->f32);
	s->ws = NULL;
	s->f32 = NULL;
	pre_free(s);
}

/* ------------------------------------------------------------ the plain method */

#define OBJ_FG(T_, H_)                                                                     \
	(eval_fg(isa, n, np, w, d, (T_), (H_)) + (mu > 0 ? anchor_fg(n, np, mu, A, (T_), (H_)) : 0) + \
	 (s->nsides ? sides_fg(s, np, (T_), (H_)) : 0))
#define OBJ_F(T_)                                                                          \
	(eval_f(isa, n, np, w, d, (T_)) + (mu > 0 ? anchor_fg(n, np, mu, A, (T_), NULL) : 0) + \
	 (s->nsides ? sides_fg(s, np, (T_), NULL) : 0))

RT_INLINE int solve_spg(rt_solver *s, const double *d, int max_iters, double gtol,
                        double dscale, int64_t deadline_ns, rt_solve_info *info)
{
	const int n = s->n, np = pad_n(n), nb = 3 * np, isa = s->isa;
	const double *w = s->w;
	/* Three position blocks with rotating roles (current iterate, best
	 * iterate, trial; the best may be the current one) and two gradient
	 * blocks (current, trial): no copies per iteration. */
	double *P[3] = {s->ws + BLK_P0 * nb, s->ws + BLK_P1 * nb, s->ws + BLK_P2 * nb};
	double *G = s->ws + BLK_G * nb, *H = s->ws + BLK_H * nb;
	int cur = 0, best_i = 0;

	const double iw = s->wscale > 0 ? 1 / s->wscale : 1;
	const double lmin = RT_SPG_LAMBDA_MIN * iw, lmax = RT_SPG_LAMBDA_MAX * iw;
	double lambda = s->lambda;
	if (!(lambda >= lmin && lambda <= lmax))
		lambda = 0.25 * iw; /* first call: the safe step */

	/* Stop test on the per-point norm, squared, of the gradient. A
	 * negative or NaN threshold never stops. */
	const double gthr = gtol * s->wscale * dscale;
	const int can_converge = gthr >= 0;
	const double gthr2 = gthr * gthr;

	const double mu = s->mu;
	const double *A = s->ws + BLK_A * nb;
	double f = OBJ_FG(P[cur], G);
	double best = f, C = f, Q = 1;
	double gg = dot_blocks(nb, G, G), gmax2 = max_point2(n, np, G);
	int iters = 0, evals = 1, converged = 0, deadline_hit = 0;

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
			ft = bt == 0 ? OBJ_FG(T, H) : OBJ_F(T);
			evals++;
			if (ft <= C + RT_SPG_DELTA * t * gd) {
				accepted = 1;
				break;
			}
			if (bt++ == RT_SPG_MAX_BACKTRACK)
				break;
			t = backtrack(t, f, ft, gd);
		}
		if (!accepted)
			break; /* no decrease at working precision */
		if (bt > 0) {
			ft = OBJ_FG(T, H);
			evals++;
		}
		iters++;

		/* Spectral step from s = step g, y = h - g:
		 * s^T s = step^2 g^T g, s^T y = step g^T (h - g). */
		const double step = -t * lambda;
		double gy = 0, hh = 0;
		{
			double acc1[RT_SOLVER_PAD] = {0}, acc2[RT_SOLVER_PAD] = {0};
			for (int i = 0; i < nb; i += RT_SOLVER_PAD)
				for (int j = 0; j < RT_SOLVER_PAD; j++) {
					acc1[j] += G[i + j] * (H[i + j] - G[i + j]);
					acc2[j] += H[i + j] * H[i + j];
				}
			gy = ((acc1[0] + acc1[1]) + (acc1[2] + acc1[3])) +
			     ((acc1[4] + acc1[5]) + (acc1[6] + acc1[7]));
			hh = ((acc2[0] + acc2[1]) + (acc2[2] + acc2[3])) +
			     ((acc2[4] + acc2[5]) + (acc2[6] + acc2[7]));
		}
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
		gmax2 = max_point2(n, np, G);
		cur = tr;
		f = ft;
		if (f < best) {
			best = f;
			best_i = cur;
		}
	}

	s->lambda = lambda;
	info->iterations = iters;
	info->evaluations = evals;
	info->stress = best;
	info->converged = converged;
	info->deadline_hit = deadline_hit;
	return best_i;
}

/* ------------------------------------------------------------ the preconditioned method */

/* The single-precision phase (AVX-512) ends once a step can only gain less
 * than RT_F32_SWITCH of the objective (-g^T d; single precision resolves
 * about 1e-7 of it), once the positional test max |P^-1 g| has come down
 * to RT_F32_POS of the largest distance (single-precision gradients have
 * a noise floor a few decades below), or when its line search fails; the
 * rest of the solve is in double precision. */
#define RT_F32_SWITCH 1e-5
#define RT_F32_POS    1e-5

RT_INLINE int solve_qn(rt_solver *s, const double *d, int max_iters, double gtol, double dscale,
                       int64_t deadline_ns, rt_solve_info *info, int use_f32)
{
	const int n = s->n, np = pad_n(n), nb = 3 * np, isa = s->isa;
	const double *w = s->w;
	double *X = s->ws + BLK_P0 * nb, *T = s->ws + BLK_P1 * nb;
	double *G = s->ws + BLK_G * nb, *H = s->ws + BLK_H * nb;
	double *ZG = s->ws + BLK_ZG * nb, *ZH = s->ws + BLK_ZH * nb;
	double *Qv = s->ws + BLK_Q * nb, *D = s->ws + BLK_D * nb;
	double *Sm[RT_SOLVER_LBFGS_M], *Ym[RT_SOLVER_LBFGS_M], *Zm[RT_SOLVER_LBFGS_M];
	double rho[RT_SOLVER_LBFGS_M] = {0}, alpha[RT_SOLVER_LBFGS_M] = {0};
	for (int i = 0; i < RT_SOLVER_LBFGS_M; i++) {
		Sm[i] = s->ws + (BLK_MEM + 3 * i) * nb;
		Ym[i] = Sm[i] + nb;
		Zm[i] = Ym[i] + nb;
	}
	int head = 0, cnt = 0, rebuilds = 0;
	double sg = 0; /* s_newest^T g */

	/* P: built at this start when it is missing, when the weights asked
	 * for it, or when the pairs have turned since it was built */
	const int gn = s->pre_kind == PRE_GN;
	/* (the single-precision phase takes the turn test in its first
	 * evaluation, below) */
	if (s->pre_state != 1 ||
	    (gn && !use_f32 && (s->pre_turn <= 0 || !(pre_turned(s, X) < s->pre_turn)))) {
		pre_build(s, X);
		rebuilds++;
	}
	int next_check = RT_PRE_CHECK_FIRST;

	const double lmin = RT_SPG_LAMBDA_MIN, lmax = RT_SPG_LAMBDA_MAX;
	/* the first step: the Gauss-Newton step (P is half the Hessian);
	 * starting from the last solve's gamma instead was measured to need
	 * more iterations */
	double gamma = 0.5;
	const double gthr = gtol * dscale;
	const int can_converge = gthr >= 0;
	const double gthr2 = gthr * gthr;
	/* unpreconditioned fallback (pre_state 2): P = 4 wscale I */
	const double ident = s->wscale > 0 ? 0.25 / s->wscale : 1;
#define APPLY(G_, Z_)                                                                      \
	do {                                                                                \
		if (s->pre_state == 1)                                                      \
			pre_apply(s, (G_), (Z_));                                           \
		else                                                                        \
			for (int i_ = 0; i_ < nb; i_++)                                     \
				(Z_)[i_] = ident * (G_)[i_];                                \
	} while (0)

	const double mu = s->mu;
	const double *A = s->ws + BLK_A * nb;
#if RT_SOLVER_X86
	f32_tab *ft = use_f32 ? s->f32 : NULL;
	int lowp = ft != NULL;
	if (lowp) {
		if (!s->f32_w) {
			f32_gather(ft, w, ft->w);
			s->f32_w = 1;
		}
		f32_gather(ft, d, ft->d);
		for (int c = 0; c < 3; c++) {
			double m = 0;
			for (int u = 0; u < n; u++)
				m += X[c * np + u];
			ft->c[c] = m / n;
		}
	}
#define QN_FG(T_, H_)                                                                          \
	((lowp ? eval_fg_f32(ft, n, np, (T_), (H_)) : eval_fg(isa, n, np, w, d, (T_), (H_))) + \
	 (mu > 0 ? anchor_fg(n, np, mu, A, (T_), (H_)) : 0) +                                  \
	 (s->nsides ? sides_fg(s, np, (T_), (H_)) : 0))
#define QN_F(T_)                                                                 \
	((lowp ? eval_f_f32(ft, n, np, (T_)) : eval_f(isa, n, np, w, d, (T_))) + \
	 (mu > 0 ? anchor_fg(n, np, mu, A, (T_), NULL) : 0) +                    \
	 (s->nsides ? sides_fg(s, np, (T_), NULL) : 0))
#define QN_EQ5(T_) (lowp ? eval_f_f32(ft, n, np, (T_)) : eval_f(isa, n, np, w, d, (T_)))
#else
	(void)use_f32;
	const int lowp = 0;
	(void)lowp;
#define QN_FG(T_, H_) OBJ_FG(T_, H_)
#define QN_F(T_)      OBJ_F(T_)
#define QN_EQ5(T_)    eval_f(isa, n, np, w, d, (T_))
#endif
#if RT_SOLVER_X86
	double f;
	if (lowp && gn && !rebuilds) {
		double turned;
		f = eval_fg_turn_f32(ft, n, np, X, G, &turned) +
		    (mu > 0 ? anchor_fg(n, np, mu, A, X, G) : 0) +
		    (s->nsides ? sides_fg(s, np, X, G) : 0);
		if (s->pre_turn <= 0 || !(turned < s->pre_turn)) {
			pre_build(s, X);
			rebuilds++;
		}
	} else {
		f = QN_FG(X, G);
	}
#else
	double f = QN_FG(X, G);
#endif
	APPLY(G, ZG);
	double gmax2 = max_point2(n, np, ZG);
	int iters = 0, evals = 1, converged = 0, deadline_hit = 0;
#if RT_SOLVER_X86
	const double f32_pos2 = RT_F32_POS * dscale * RT_F32_POS * dscale;
	/* out of the single-precision phase: the objective and gradient at X
	 * again, in double precision */
#define TO_DOUBLE()                                                             \
	do {                                                                    \
		lowp = 0;                                                       \
		f = QN_FG(X, G);                                                \
		evals++;                                                        \
		APPLY(G, ZG);                                                   \
		gmax2 = max_point2(n, np, ZG);                                  \
	} while (0)
#endif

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
		/* D = H g (the step is -D), H the L-BFGS inverse with H0 =
		 * gamma P^-1 */
		double gd = -qn_direction(nb, cnt, head, gamma, sg, G, ZG, Qv, D, Sm, Ym, Zm, rho,
		                          alpha);
		if (!(gd < 0) && cnt > 0) { /* not a descent direction (rounding): restart */
			cnt = 0;
			gd = -qn_direction(nb, 0, head, gamma, sg, G, ZG, Qv, D, Sm, Ym, Zm, rho, alpha);
		}
#if RT_SOLVER_X86
		if (lowp && (!(-gd > RT_F32_SWITCH * fabs(f)) || gmax2 <= f32_pos2)) {
			TO_DOUBLE();
			continue;
		}
#endif
		if (!(gd < 0))
			break; /* zero gradient: nowhere to go */

		/* Armijo search from the full step; the first trial gets its
		 * gradient in the same pass */
		double t = 1, fnew;
		int bt = 0, accepted = 0;
		for (;;) {
			axpy_blocks(nb, T, X, -t, D);
			fnew = bt == 0 ? QN_FG(T, H) : QN_F(T);
			evals++;
			if (fnew <= f + RT_SPG_DELTA * t * gd) {
				accepted = 1;
				break;
			}
			if (bt++ == RT_SPG_MAX_BACKTRACK)
				break;
			t = backtrack(t, f, fnew, gd);
		}
		if (!accepted) {
#if RT_SOLVER_X86
			if (lowp) {
				TO_DOUBLE();
				continue;
			}
#endif
			break; /* no decrease at working precision */
		}
		if (bt > 0) {
			fnew = QN_FG(T, H);
			evals++;
		}
		iters++;
		APPLY(H, ZH);

		/* the pair s = T - X = -t D, y = h - g, P^-1 y = zh - zg */
		double sy, yzy, sh;
		qn_pair(nb, T, X, H, G, ZH, ZG, Sm[head], Ym[head], Zm[head], &sy, &yzy, &sh);
		if (sy > 0 && yzy > 0 && isfinite(sy) && isfinite(yzy)) {
			sg = sh;
			rho[head] = 1 / sy;
			head = (head + 1) % RT_SOLVER_LBFGS_M;
			cnt += cnt < RT_SOLVER_LBFGS_M;
			const double gm = sy / yzy;
			gamma = gm < lmin ? lmin : gm > lmax ? lmax : gm;
		} else if (cnt > 0) {
			/* the pair is dropped (no curvature along s); its slot
			 * held the oldest pair when the memory was full */
			cnt -= cnt == RT_SOLVER_LBFGS_M;
			sg = cnt > 0 ? dot_blocks(nb, Sm[QN_RING(0)], H) : 0;
		}

		double *tmp = X;
		X = T;
		T = tmp;
		tmp = G;
		G = H;
		H = tmp;
		tmp = ZG;
		ZG = ZH;
		ZH = tmp;
		f = fnew;
		gmax2 = max_point2(n, np, ZG);

		/* long solves: rebuild P once the iterate has turned away */
		if (gn && iters == next_check) {
			next_check *= 2;
			if (s->pre_state == 1 && !(pre_turned(s, X) < RT_PRE_TURN_MID * s->pre_turn)) {
				pre_build(s, X);
				rebuilds++;
				APPLY(G, ZG);
				gmax2 = max_point2(n, np, ZG);
				cnt = 0;
			}
		}
	}
#undef APPLY
	s->lambda = gamma;
	info->iterations = iters;
	info->evaluations = evals;
	/* eq. 5 alone (without the anchor term), in the precision the solve
	 * ended in */
	info->stress = mu > 0 || s->nsides ? QN_EQ5(X) : f;
#undef QN_FG
#undef QN_F
#undef QN_EQ5
#undef TO_DOUBLE
	info->converged = converged;
	info->deadline_hit = deadline_hit;
	info->rebuilds = rebuilds;
	return X == s->ws + BLK_P0 * nb ? 0 : 1;
}

#undef OBJ_FG
#undef OBJ_F

/* Each method compiled once per instruction set, so its vector algebra
 * uses the widest vectors (the kernels are chosen inside by s->isa). */
static int solve_spg_scalar(rt_solver *s, const double *d, int it, double gtol, double ds,
                            int64_t dl, rt_solve_info *info)
{
	return solve_spg(s, d, it, gtol, ds, dl, info);
}
static int solve_qn_scalar(rt_solver *s, const double *d, int it, double gtol, double ds,
                           int64_t dl, rt_solve_info *info)
{
	return solve_qn(s, d, it, gtol, ds, dl, info, 0);
}
#if RT_SOLVER_X86
RT_AVX2_FN static int solve_spg_avx2(rt_solver *s, const double *d, int it, double gtol,
                                     double ds, int64_t dl, rt_solve_info *info)
{
	return solve_spg(s, d, it, gtol, ds, dl, info);
}
RT_AVX2_FN static int solve_qn_avx2(rt_solver *s, const double *d, int it, double gtol,
                                    double ds, int64_t dl, rt_solve_info *info)
{
	return solve_qn(s, d, it, gtol, ds, dl, info, 0);
}
RT_AVX512_FN static int solve_spg_avx512(rt_solver *s, const double *d, int it, double gtol,
                                         double ds, int64_t dl, rt_solve_info *info)
{
	return solve_spg(s, d, it, gtol, ds, dl, info);
}
RT_AVX512_FN static int solve_qn_avx512(rt_solver *s, const double *d, int it, double gtol,
                                        double ds, int64_t dl, rt_solve_info *info)
{
	return solve_qn(s, d, it, gtol, ds, dl, info, s->f32 != NULL);
}
#endif

/* Are the distances finite? Their largest (0 if none is positive) into
 * *dmax. Returns 0 or -1. */
static int scan_d_c(int npairs, const double *d, double *dmax)
{
	double m = 0;
	for (int k = 0; k < npairs; k++) {
		if (!isfinite(d[k]))
			return -1;
		m = d[k] > m ? d[k] : m;
	}
	*dmax = m;
	return 0;
}

#if RT_SOLVER_X86
RT_AVX512_FN static int scan_d_avx512(int npairs, const double *d, double *dmax)
{
	const __m512d big = _mm512_set1_pd(1.7976931348623157e308);
	const __m512i absm = _mm512_set1_epi64(0x7fffffffffffffffLL);
	__m512d m = _mm512_setzero_pd();
	__mmask8 bad = 0;
	for (int k = 0; k < npairs; k += 8) {
		const __mmask8 lm = mask8(npairs - k);
		const __m512d x = _mm512_maskz_loadu_pd(lm, d + k);
		const __m512d ax = _mm512_castsi512_pd(_mm512_and_si512(_mm512_castpd_si512(x), absm));
		bad |= _mm512_mask_cmp_pd_mask(lm, ax, big, _CMP_NLE_UQ); /* NaN or inf */
		m = _mm512_max_pd(m, x);
	}
	if (bad)
		return -1;
	*dmax = _mm512_reduce_max_pd(m);
	return 0;
}
#endif

static int scan_d(int isa, int npairs, const double *d, double *dmax)
{
#if RT_SOLVER_X86
	if (isa == RT_ISA_AVX512)
		return scan_d_avx512(npairs, d, dmax);
#endif
	(void)isa;
	return scan_d_c(npairs, d, dmax);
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

	/* Validate before touching anything. */
	double dscale = 0;
	if (scan_d(s->isa, s->npairs, d, &dscale))
		return RT_ERR_INVALID;
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			if (!isfinite(x[u][i]))
				return RT_ERR_INVALID;

	double *P0 = s->ws + BLK_P0 * nb;
	for (int u = 0; u < n; u++) {
		P0[u] = x[u][0];
		P0[np + u] = x[u][1];
		P0[2 * np + u] = x[u][2];
	}
	const int qn = s->minv != NULL;
	int best;
	switch (s->isa) {
#if RT_SOLVER_X86
	case RT_ISA_AVX512:
		best = qn ? solve_qn_avx512(s, d, max_iters, gtol, dscale, deadline_ns, info)
		          : solve_spg_avx512(s, d, max_iters, gtol, dscale, deadline_ns, info);
		break;
	case RT_ISA_AVX2:
		best = qn ? solve_qn_avx2(s, d, max_iters, gtol, dscale, deadline_ns, info)
		          : solve_spg_avx2(s, d, max_iters, gtol, dscale, deadline_ns, info);
		break;
#endif
	default:
		best = qn ? solve_qn_scalar(s, d, max_iters, gtol, dscale, deadline_ns, info)
		          : solve_spg_scalar(s, d, max_iters, gtol, dscale, deadline_ns, info);
		break;
	}
	const double *B = s->ws + (BLK_P0 + best) * nb;
	for (int u = 0; u < n; u++) {
		x[u][0] = B[u];
		x[u][1] = B[np + u];
		x[u][2] = B[2 * np + u];
	}
	/* eq. 5 alone, without the anchor term */
	if ((s->mu > 0 || s->nsides) && !qn)
		info->stress = eval_f(s->isa, n, np, s->w, d, B);
	return 0;
}
