/* retargetd core: the solver's AVX2 + FMA kernels (rt_solver_kernels.h):
 * the stress and gradient four pairs a step in double precision; the
 * preconditioner is the portable code compiled for AVX2, the scans the
 * portable ones. Compiled in on x86-64 GCC / Clang unless
 * -DRT_SOLVER_SCALAR. */
#include "rt_solver.h"
#include "rt_solver_kernels.h"

#if RT_SOLVER_X86
#include <immintrin.h>

#include "rt_kernels_portable.h"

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

static int cpu_has_avx2(void)
{
	return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
}

const rt_solver_kernels rt_kernels_avx2 = {
	.isa = RT_ISA_AVX2,
	.cpu_has = cpu_has_avx2,
	.eval_fg = eval_fg_avx2,
	.eval_f = eval_f_avx2,
	.pre_build = pre_build_avx2,
	.pre_apply = pre_apply_avx2,
	.pre_turned = gn_turn_avx2,
	.weights_scan = rt_kernel_weights_scan_c,
	.scan_d = rt_kernel_scan_d_c,
};
#endif
