/* retargetd core, internal: what the solver's algorithm (rt_solver.c) and
 * its kernels (rt_kernels_scalar.c, rt_kernels_avx2.c, rt_kernels_avx512.c)
 * share: the workspace layout, the eight-lane vector helpers and the
 * dispatch table. Not installed; nothing outside the solver includes it.
 *
 * One table per instruction set (rt_solver_kernels_for); rt_solver_init
 * takes the best the CPU has, capped by RETARGETD_ISA
 * (rt_solver_isa_default), and every kernel call of a solve goes through
 * that table. A kernel computes the same thing on every instruction set;
 * where the bits differ (AVX-512's reciprocal square root, its single
 * precision phase) the algorithm converges to the same solution. */
#ifndef RT_SOLVER_KERNELS_H
#define RT_SOLVER_KERNELS_H

#include <stddef.h>
#include <string.h>

/* The solver itself (rt_solver.h) is only named here: this header sits
 * below it, so that the algorithm can include it without a circle. */
struct rt_solver;

/* SIMD kernels are compiled in on x86-64 GCC / Clang and used when the CPU
 * has them; -DRT_SOLVER_SCALAR keeps the portable loops only. */
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__)) && !defined(RT_SOLVER_SCALAR)
#define RT_SOLVER_X86 1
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

#define RT_SOLVER_PAD   8 /* doubles: one 64-byte line */
/* Pairs closer than 1e-150 (r^2 below 1e-300) count as coincident in the
 * AVX-512 kernel and the preconditioner (the scalar kernels: r = 0). */
#define RT_R2_TINY 1e-300

enum { PRE_NONE = 0, PRE_GN = 1, PRE_LAP = 2 };

#define RT_SOLVER_DEG_MAX 1024 /* stack buffer for the degree pass */

static inline int pad_n(int n)
{
	return (n + RT_SOLVER_PAD - 1) / RT_SOLVER_PAD * RT_SOLVER_PAD;
}

/* Leading dimension of the Gauss-Newton matrix (3n rows, s->minv). */
static inline int gn_ld(int n)
{
	return pad_n(3 * n);
}

/* One pass over new weights w: are they all finite and >= 0, is one of
 * them 0, the largest weighted degree, and (pw non-NULL) has the
 * preconditioner's stiffness at some point moved by more than tol: sum_v
 * |w_uv - pw_uv| > tol sum_v pw_uv? Per point rather than per pair: a
 * weak pair doubling next to stiff bones changes nothing that matters.
 * Needs n <= RT_SOLVER_DEG_MAX. */
typedef struct rt_wscan {
	int bad, zero, moved;
	double wscale;
} rt_wscan;

/* The kernels of one instruction set. Positions and gradients are SoA
 * blocks (x, y, z of np = pad_n(n) doubles each, padding zero); w and d are
 * the caller's pair arrays in rt_pair_index order. */
typedef struct rt_solver_kernels {
	int isa; /* rt_solver_isa */
	/* 1 when this CPU can run them */
	int (*cpu_has)(void);
	/* eq. 5 and its gradient at p (g overwritten), and eq. 5 alone (the
	 * line search's trials) */
	double (*eval_fg)(int n, int np, const double *w, const double *d, const double *p,
	                  double *g);
	double (*eval_f)(int n, int np, const double *w, const double *d, const double *p);
	/* the preconditioner (s->pre_kind) at the SoA pose p with isotropic
	 * part iso into s->minv / s->pre_f: 0, or -1 when P looks singular;
	 * z = P^-1 g; the weighted mean sin^2 of the angles the pairs have
	 * turned through since the build */
	int (*pre_build)(struct rt_solver *s, const double *p, double iso);
	void (*pre_apply)(const struct rt_solver *s, const double *g, double *z);
	double (*pre_turned)(const struct rt_solver *s, const double *p);
	/* rt_wscan of new weights (pw: the preconditioner's, or NULL);
	 * n <= RT_SOLVER_DEG_MAX */
	void (*weights_scan)(int n, const double *w, const double *pw, double tol, rt_wscan *o);
	/* are the distances finite (0, else -1), their largest into *dmax */
	int (*scan_d)(int npairs, const double *d, double *dmax);

	/* The single-precision phase (NULL where there is none). f32_start:
	 * the tables for a solve from the SoA point x with distances d (the
	 * weights too unless s->f32_w); then eq. 5 and gradient, eq. 5, and
	 * eq. 5 and gradient with the preconditioner's turn test in one pass. */
	void (*f32_start)(struct rt_solver *s, const double *d, const double *x);
	double (*f32_fg)(struct rt_solver *s, const double *p, double *g);
	double (*f32_f)(struct rt_solver *s, const double *p);
	double (*f32_fg_turn)(struct rt_solver *s, const double *p, double *g, double *turn);
	/* sizes and set-up of s->f32 and s->pre_f (NULL: not needed) */
	size_t (*f32_bytes)(int n);
	void (*f32_init)(void *mem, int n);
	size_t (*pre_f_bytes)(int n);
	void (*pre_f_init)(void *mem, int n);
} rt_solver_kernels;

/* The table of isa, or NULL when it is not compiled in (whether the CPU
 * has it: ->cpu_has). */
const rt_solver_kernels *rt_solver_kernels_for(int isa);

extern const rt_solver_kernels rt_kernels_scalar;
#if RT_SOLVER_X86
extern const rt_solver_kernels rt_kernels_avx2;
extern const rt_solver_kernels rt_kernels_avx512;
#endif

/* The portable weight and distance scans (rt_kernels_scalar.c), which the
 * AVX2 table uses too. */
void rt_kernel_weights_scan_c(int n, const double *w, const double *pw, double tol, rt_wscan *o);
int rt_kernel_scan_d_c(int npairs, const double *d, double *dmax);

#endif
