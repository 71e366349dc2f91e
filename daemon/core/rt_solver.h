/* retargetd core: the distance-geometry solver (paper eq. 5).
 *
 *   stress(X) = sum_{u<v} w_uv (|x_u - x_v| - d_uv)^2
 *
 * Two methods, one switch (rt_solver_precondition):
 *
 *  - plain (the default, the paper's method): the nonmonotone spectral
 *    gradient method (Barzilai-Borwein step, Glunt-Hayden-Raydan 1993)
 *    with the Zhang-Hager (2004) nonmonotone Armijo line search;
 *  - preconditioned (ours, what the retargeter runs): limited-memory BFGS
 *    whose initial inverse Hessian is gamma P^-1, P a Gauss-Newton
 *    stiffness matrix of the weighted pairs at a recent pose (see
 *    rt_solver_precondition), with an Armijo line search.
 *
 * Pairs are stored in upper-triangle row order: pair (u,v), u<v, has index
 * rt_pair_index(n,u,v).
 *
 * rt_solver_init and rt_solver_precondition allocate; rt_solver_solve and
 * rt_solver_set_weights never do.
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

/* The instruction set of the solver's kernels, chosen at run time
 * (rt_solver_init picks the best the CPU has; rt_solver_set_isa forces
 * one). They solve the same problem the same way and end at the same
 * solution to the stopping tolerance; iterates differ by rounding:
 *
 *  - scalar: portable C, double precision throughout;
 *  - AVX2: the stress and gradient four pairs a step (double, exact sqrt
 *    and divide), the rest as scalar but vectorised by the compiler;
 *  - AVX-512: the preconditioned method starts in single precision (the
 *    stress and gradient sixteen pairs a step, 1/r from a 14-bit
 *    reciprocal square root and one Newton step; its preconditioner
 *    factored and applied in single precision) and switches to double
 *    (eight pairs a step, two Newton steps) once a step can gain less than
 *    1e-5 of the objective; the plain method is double throughout. */
typedef enum rt_solver_isa {
	RT_ISA_SCALAR = 0, /* portable C */
	RT_ISA_AVX2 = 1,   /* x86-64 AVX2 + FMA */
	RT_ISA_AVX512 = 2, /* x86-64 AVX-512 F/VL/DQ */
} rt_solver_isa;

typedef struct rt_solve_info {
	int iterations;	 /* gradient iterations taken */
	int evaluations; /* stress evaluations (incl. line-search trials) */
	double stress;	 /* eq. 5 at the returned X (without the anchor
			    term); to single precision when an AVX-512
			    solve ended in its single-precision phase */
	int converged;	 /* 1 if the gradient test was met */
	int deadline_hit; /* 1 if the wall-clock deadline stopped it */
	int rebuilds;	 /* preconditioner (re)builds inside this solve */
} rt_solve_info;

/* A bend-side term (rt_solver_set_sides): middle point b of a hinge a-b-c
 * should sit at least margin along the unit direction e from the point
 * a + lam (c - a) of the line through its neighbours. */
typedef struct rt_side {
	int a, b, c;	/* point indices */
	double lam;	/* where the middle point's foot is on a-c */
	double e[3];	/* the side it should bend to (unit) */
	double margin;	/* the offset along e below which the term pulls */
	double k;	/* its weight (0: off) */
} rt_side;

#define RT_SOLVER_MAX_SIDES 16

typedef struct rt_solver {
	int n;
	int npairs;
	const double *w; /* npairs weights, owned by the caller */
	double *ws;	 /* workspace, owned */
	double lambda;	 /* plain: the spectral step, kept across solves
			    (0: unset, the first solve takes the safe
			    step); preconditioned: the last quasi-Newton
			    scaling gamma (each solve starts at 1/2) */
	double wscale;	 /* max over u of sum_v w_uv (for the stop test) */
	double *minv;	 /* the preconditioner's matrix (built and factored
			    there), or NULL: the plain method */
	double mu;	 /* weight of the anchor term, 0: none */
	double mu_pre;	 /* the anchor weight the preconditioner assumes */
	double *pre_scratch; /* the preconditioner's build space */
	double *pre_w;	 /* the weights it was built from */
	double pre_tol;	 /* rt_solver_set_weights asks for a rebuild only
			    when, at some point u, the weights moved by more
			    than this relative to the point's weighted
			    degree (sum_v |w_uv - pre_w_uv| > pre_tol sum_v
			    pre_w_uv); 0 (the default): at every change */
	double pre_turn; /* a solve rebuilds the preconditioner when the
			    pair directions have turned since the build by
			    more than this (weighted mean sin^2); default
			    rt_solver_pre_turn_default(n), 0: at every solve */
	int pre_kind;	 /* 0 none, 1 Gauss-Newton (3n x 3n), 2 Laplacian
			    (n x n, n > RT_SOLVER_GN_MAX) */
	int pre_state;	 /* 0: to build at the next solve, 1: built, 2: the
			    build failed (rounding): unpreconditioned until
			    the next build */
	double *pre_dir; /* per pair, at the build pose: unit direction
			    (3 x npairs) and 1 / r^2 */
	void *pre_f;	 /* the inverse factor in single precision, as applied */
	void *f32;	 /* single-precision kernel tables (AVX-512) */
	int f32_w;	 /* 1: their weights are the current ones */
	int isa;	 /* rt_solver_isa in use */
	int nsides;	 /* bend-side terms (rt_solver_set_sides) */
	rt_side sides[RT_SOLVER_MAX_SIDES];
} rt_solver;

/* Bounds on the spectral step (Birgin-Martinez-Raydan safeguards), in units
 * of 1 / wscale. */
#define RT_SPG_LAMBDA_MIN 1e-10
#define RT_SPG_LAMBDA_MAX 1e10

/* The Gauss-Newton preconditioner is used up to this many points (3n x 3n,
 * O(n^3) to build); past it, the weighted Laplacian (n x n, follows the
 * weights only). */
#define RT_SOLVER_GN_MAX 64
/* Default pre_turn up to 28 points: rebuild once the pairs have turned by
 * about 2.6 degrees (root mean square, weighted); beyond, it grows as n^2
 * (rt_solver_pre_turn_default), up to 0.02. */
#define RT_SOLVER_PRE_TURN 0.002
double rt_solver_pre_turn_default(int n);

/* Allocate the workspace for n points with the given pair weights (kept by
 * reference: w must outlive the solver). Returns 0 or RT_ERR_NOMEM /
 * RT_ERR_INVALID (n < 2, a negative or non-finite weight). */
int rt_solver_init(rt_solver *s, int n, const double *w, rt_err *err);
void rt_solver_free(rt_solver *s);

/* Change the objective's weights (same n and pair order; kept by
 * reference; zero weights are fine). Recomputes wscale and, when
 * preconditioning is on and the weights moved more than pre_tol, marks the
 * preconditioner for a rebuild at the next solve. One pass over the pairs,
 * never allocates. Returns RT_ERR_INVALID for
 * a negative or non-finite weight, or, when preconditioning is on, a
 * disconnected pair graph with no anchor weight (the solver then keeps its
 * old weights). */
int rt_solver_set_weights(rt_solver *s, const double *w);

/* Turn on (on = 1) or off (0) the preconditioned method: limited-memory
 * BFGS (RT_SOLVER_LBFGS_M pairs, reset at every solve) with the initial
 * inverse Hessian gamma P^-1 and an Armijo line search from the full step.
 * For n <= RT_SOLVER_GN_MAX points
 *
 *   P = sum_{u<v} w_uv (e e^T + RT_SOLVER_GN_ISO I3) (x) (1_u - 1_v)(1_u - 1_v)^T
 *       + mu I + (11^T / n) (x) I3,
 *
 * e the unit vector from x_v to x_u at the pose P was built at (I3 / 3
 * for coincident points): half the Gauss-Newton Hessian of the stress,
 * stiff along each pair and, through the small isotropic part, slightly
 * across it; mu I the anchor's Hessian / 2 (mu is the weight of the anchor
 * term that will be used, or 0); 11^T / n a unit weight on the
 * translations. Beyond RT_SOLVER_GN_MAX, P = (L(w) + mu I + 11^T / n) (x)
 * I3, L the weighted graph Laplacian. gamma = s^T y / y^T P^-1 y of the
 * newest pair, 1/2 (the Gauss-Newton step) on a solve's first step. P is
 * (re)built inside a solve, at its start (and again at the iterate inside
 * long solves, checked after 8, 16, 32, ... iterations, once it has turned
 * by 16 pre_turn), when there is none yet,
 * when rt_solver_set_weights asked for it (pre_tol) or when the pairs have
 * turned by more than pre_turn since it was built; the Laplacian only on
 * weight changes. The Gauss-Newton P^-1 is kept factored (P = U^T U, V =
 * U^-1, P^-1 = V V^T), the Laplacian's inverse explicitly.
 * Allocates (setup only). Returns 0, RT_ERR_NOMEM, or RT_ERR_INVALID (mu <
 * 0 or not finite, or mu = 0 and the pair graph is not connected). */
int rt_solver_precondition(rt_solver *s, int on, double mu, rt_err *err);

/* The quasi-Newton memory (pairs) and the isotropic part of P. */
#define RT_SOLVER_LBFGS_M 5
#define RT_SOLVER_GN_ISO 0.003

/* Add mu sum_u |x_u - a_u|^2 to the objective (a copied into the
 * workspace; mu <= 0 or a = NULL removes it). Used as a temporal term: a is
 * the predicted pose. Never allocates. */
void rt_solver_set_anchor(rt_solver *s, const double (*a)[3], double mu);

/* Add to the objective, for each side term i,
 *
 *   k_i max(0, margin_i - e_i . (x_b - (1 - lam_i) x_a - lam_i x_c))^2,
 *
 * a one-sided pull keeping the middle point of a hinge on one side of the
 * line through its neighbours (the retargeter: each elbow and knee on the
 * source's side). Copied; n = 0 removes them; at most RT_SOLVER_MAX_SIDES
 * (RT_ERR_INVALID beyond, for a point out of range or a non-finite value;
 * nothing changes then). Never allocates. The stress the solver reports
 * is eq. 5 alone, without these terms or the anchor. */
int rt_solver_set_sides(rt_solver *s, const rt_side *sides, int n);

/* Solve from the start X (n x 3, overwritten with the result, which is the
 * best iterate seen). d: npairs target distances. Stops after max_iters
 * iterations, when converged (plain: max_u |grad_u| <= gtol * wscale *
 * dscale, dscale = max d; preconditioned: max_u |(P^-1 grad)_u| <= gtol *
 * dscale, twice the Gauss-Newton step: a positional tolerance), or once
 * CLOCK_MONOTONIC passes deadline_ns (0: none). Never allocates. Safe when
 * s^T y <= 0 (plain: the previous step is kept; preconditioned: the pair
 * is not stored). Returns 0, or RT_ERR_INVALID if X or d is not finite (X
 * is then left as given). */
int rt_solver_solve(rt_solver *s, const double *d, double (*x)[3],
		    int max_iters, double gtol, int64_t deadline_ns,
		    rt_solve_info *info);

/* Forget what the solver carried from earlier solves (the spectral step or
 * quasi-Newton scaling, the preconditioner's pose): the next solve is a
 * fresh solver's. Never allocates. */
void rt_solver_forget(rt_solver *s);

/* The best instruction set this build and CPU offer; its name
 * ("scalar", "avx2", "avx512"). */
rt_solver_isa rt_solver_isa_best(void);
/* What rt_solver_init uses: the best, or the environment's RETARGETD_ISA
 * (scalar, avx2 or avx512) when that is set and the CPU has it (one it
 * lacks, or an unknown name, gives the best). */
rt_solver_isa rt_solver_isa_default(void);
const char *rt_solver_isa_name(rt_solver_isa isa);
/* Use isa's kernels from now on. Returns 0, or RT_ERR_INVALID when this
 * build or CPU does not have it (nothing changes). */
int rt_solver_set_isa(rt_solver *s, rt_solver_isa isa);

/* eq. 5 and, if g is non-NULL, its gradient (n x 3). Pairs at zero distance
 * contribute to the stress but not to the gradient (a subgradient). */
double rt_stress(int n, const double *w, const double *d,
		 const double (*x)[3], double (*g)[3]);

/* Monotonic clock in nanoseconds. */
int64_t rt_now_ns(void);

#endif
