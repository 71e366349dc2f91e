/* retargetd core: the distance-geometry solver (paper eq. 5).
 *
 *   stress(X) = sum_{u<v} w_uv (|x_u - x_v| - d_uv)^2
 *
 * minimised by the nonmonotone spectral projected gradient method
 * (Barzilai-Borwein step, Glunt-Hayden-Raydan 1993) with the Zhang-Hager
 * (2004) nonmonotone Armijo line search. Pairs are stored in upper-triangle
 * row order: pair (u,v), u<v, has index rt_pair_index(n,u,v).
 *
 * rt_solver_init allocates one workspace; rt_solver_solve never allocates.
 */
#ifndef RT_SOLVER_H
#define RT_SOLVER_H

#include <stdint.h>

#include "rt_error.h"

static inline int rt_pair_index(int n, int u, int v)
{
	/* u < v */
	return u * n - u * (u + 1) / 2 + (v - u - 1);
}

static inline int rt_npairs(int n) { return n * (n - 1) / 2; }

typedef struct rt_solve_info {
	int iterations;	 /* gradient iterations taken */
	int evaluations; /* stress evaluations (incl. line-search trials) */
	double stress;	 /* eq. 5 at the returned X */
	int converged;	 /* 1 if the gradient test was met */
	int deadline_hit; /* 1 if the wall-clock deadline stopped it */
} rt_solve_info;

typedef struct rt_solver {
	int n;
	int npairs;
	const double *w; /* npairs weights, owned by the caller */
	double *ws;	 /* workspace, owned */
	double lambda;	 /* spectral step, kept across frames */
	double wscale;	 /* max over u of sum_v w_uv (for the stop test) */
} rt_solver;

/* Bounds on the spectral step (Birgin-Martinez-Raydan safeguards), in units
 * of 1 / wscale. */
#define RT_SPG_LAMBDA_MIN 1e-10
#define RT_SPG_LAMBDA_MAX 1e10

/* Allocate the workspace for n points with the given pair weights (kept by
 * reference: w must outlive the solver). Returns 0 or RT_ERR_NOMEM /
 * RT_ERR_INVALID (n < 2, a negative or non-finite weight). */
int rt_solver_init(rt_solver *s, int n, const double *w, rt_err *err);
void rt_solver_free(rt_solver *s);

/* Solve from the start X (n x 3, overwritten with the result, which is the
 * best iterate seen). d: npairs target distances. Stops after max_iters
 * iterations, when converged (max_u |grad_u| <= gtol * wscale * dscale,
 * dscale = max d), or once CLOCK_MONOTONIC passes deadline_ns (0: none).
 * Never allocates. Safe when s^T y <= 0 (the step falls back to the
 * largest safe one). Returns 0, or RT_ERR_INVALID if X or d is not finite
 * (X is then left as given). */
int rt_solver_solve(rt_solver *s, const double *d, double (*x)[3],
		    int max_iters, double gtol, int64_t deadline_ns,
		    rt_solve_info *info);

/* eq. 5 and, if g is non-NULL, its gradient (n x 3). Pairs at zero distance
 * contribute to the stress but not to the gradient (a subgradient). */
double rt_stress(int n, const double *w, const double *d,
		 const double (*x)[3], double (*g)[3]);

/* Monotonic clock in nanoseconds. */
int64_t rt_now_ns(void);

#endif
