/* retargetd core: the solver's AVX-512 kernels (rt_solver_kernels.h).
 * Double precision eight pairs a step with 1/r from the 14-bit reciprocal
 * square root and two Newton steps; the single-precision phase over
 * "rotation tiles" of 16 x 16 pairs with P factored and applied in single
 * precision; the Gauss-Newton build, the turn test and the scans eight
 * doubles a step. Compiled in on x86-64 GCC / Clang unless
 * -DRT_SOLVER_SCALAR. */
#include "rt_solver.h"
#include "rt_solver_kernels.h"

#if RT_SOLVER_X86
#include <immintrin.h>
#include <math.h>
#include <string.h>

#include "rt_kernels_portable.h"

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
                                             const double *restrict pw, double tol, rt_wscan *o)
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

/* The single-precision phase's tables for a solve from the SoA point x:
 * the weights (when they changed) and the distances in step order, and the
 * centre (the start's centroid). */
RT_AVX512_FN static void f32_start(rt_solver *s, const double *d, const double *x)
{
	f32_tab *ft = s->f32;
	const int n = s->n, np = pad_n(n);
	if (!s->f32_w) {
		f32_gather(ft, s->w, ft->w);
		s->f32_w = 1;
	}
	f32_gather(ft, d, ft->d);
	for (int c = 0; c < 3; c++) {
		double m = 0;
		for (int u = 0; u < n; u++)
			m += x[c * np + u];
		ft->c[c] = m / n;
	}
}

RT_AVX512_FN static double f32_fg(rt_solver *s, const double *p, double *g)
{
	return eval_fg_f32(s->f32, s->n, pad_n(s->n), p, g);
}

RT_AVX512_FN static double f32_f(rt_solver *s, const double *p)
{
	return eval_f_f32(s->f32, s->n, pad_n(s->n), p);
}

RT_AVX512_FN static double f32_fg_turn(rt_solver *s, const double *p, double *g, double *turn)
{
	return eval_fg_turn_f32(s->f32, s->n, pad_n(s->n), p, g, turn);
}

static void pre_f_init(void *mem, int n)
{
	gn_f_layout(n, (int *)mem);
}

static int cpu_has_avx512(void)
{
	return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") &&
	       __builtin_cpu_supports("avx512dq") && __builtin_cpu_supports("avx2") &&
	       __builtin_cpu_supports("fma");
}

const rt_solver_kernels rt_kernels_avx512 = {
	.isa = RT_ISA_AVX512,
	.cpu_has = cpu_has_avx512,
	.eval_fg = eval_fg_avx512,
	.eval_f = eval_f_avx512,
	.pre_build = pre_build_avx512,
	.pre_apply = pre_apply_avx512,
	.pre_turned = gn_turn_avx512,
	.weights_scan = weights_scan_avx512,
	.scan_d = scan_d_avx512,
	.f32_start = f32_start,
	.f32_fg = f32_fg,
	.f32_f = f32_f,
	.f32_fg_turn = f32_fg_turn,
	.f32_bytes = f32_bytes,
	.f32_init = f32_init,
	.pre_f_bytes = gn_f_bytes,
	.pre_f_init = pre_f_init,
};
#endif
