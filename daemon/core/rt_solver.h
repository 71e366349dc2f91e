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
	double stress;	 /* eq. 5 at the returned X (without the anchor term) */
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
	double *minv;	 /* n x n inverse of the preconditioner, or NULL */
	double mu;	 /* weight of the anchor term, 0: none */
	double mu_pre;	 /* the anchor weight the preconditioner assumes */
	double *pre_scratch; /* n x n + n, for rebuilding minv */
	double *pre_w;	 /* the weights minv was built from */
	double pre_tol;	 /* rt_solver_set_weights rebuilds minv only when a
			    weight moved by more than this (relative) from
			    pre_w; 0 (the default): always */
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

/* Change the objective's weights (same n and pair order; kept by
 * reference). Recomputes wscale and, when preconditioning is on, the
 * preconditioner (O(n^3), about 10 us at n = 28). Never allocates. Returns
 * RT_ERR_INVALID for a negative or non-finite weight, or, when
 * preconditioning is on, a disconnected pair graph with no anchor weight
 * (the solver then keeps its old weights). */
int rt_solver_set_weights(rt_solver *s, const double *w);

/* Precondition the spectral gradient with the weighted graph Laplacian of
 * the objective's weights (on = 0 turns it off): the direction becomes
 * -lambda M^-1 g with M = L(w) + mu I + 11^T/n, and the spectral step
 * s^T M s / s^T y (the preconditioned Barzilai-Borwein step). mu is the
 * weight of the anchor term that will be used (or 0). With M = L(w), the
 * step lambda = 1/2 is exactly the SMACOF (Guttman) majorization step,
 * which can only decrease the stress: the safe first step. M^-1 is kept
 * explicitly (O(n^2) per iteration, a contiguous axpy, about a third of a
 * stress evaluation) and rebuilt by rt_solver_set_weights. Allocates (setup
 * only). Returns 0, RT_ERR_NOMEM, or RT_ERR_INVALID (the pair graph is not
 * connected). */
int rt_solver_precondition(rt_solver *s, int on, double mu, rt_err *err);

/* Add mu sum_u |x_u - a_u|^2 to the objective (a copied into the
 * workspace; mu <= 0 or a = NULL removes it). Used as a temporal term: a is
 * the predicted pose. Never allocates. */
void rt_solver_set_anchor(rt_solver *s, const double (*a)[3], double mu);

/* Solve from the start X (n x 3, overwritten with the result, which is the
 * best iterate seen). d: npairs target distances. Stops after max_iters
 * iterations, when converged (max_u |grad_u| <= gtol * wscale * dscale,
 * dscale = max d; preconditioned: max_u |(M^-1 grad)_u| <= gtol * dscale), or once CLOCK_MONOTONIC passes deadline_ns (0: none).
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
