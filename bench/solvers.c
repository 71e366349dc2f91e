/* retarget-bench: the solvers under test, behind one interface
 * (bench_solver in bench.h).
 *
 * Every solver gets the same problem (weights, distances, start) and runs
 * exactly its iteration budget: each one's own convergence test is set to
 * zero so the budget is the single knob of the accuracy sweep, and no
 * solver is favoured by a stopping rule tuned for it. A solver may still
 * stop earlier when it cannot make progress (line search failure).
 *
 * The peers evaluate eq. 5 with rt_stress, the library's portable scalar
 * evaluator with its analytic gradient (point-major x, the layout they
 * take); ours uses its own kernels (run-time chosen SIMD). That difference
 * is part of what is measured: evaluations per frame are reported next to
 * the times so the two effects (fewer evaluations, cheaper evaluations)
 * can be told apart.
 */
#include <stdlib.h>
#include <string.h>

#include "bench.h"
#include "rt_solver.h"

#ifdef RT_BENCH_HAVE_LBFGS
#include <lbfgs.h>
#endif
#ifdef RT_BENCH_HAVE_CERES
#include "ceres_harness.h"
#endif

/* ------------------------------------------------------------ ours */

typedef struct ours_state {
	rt_solver s;
	int anchored;
} ours_state;

/* isa < 0: the solver's own choice (the best the CPU has) */
static void *ours_create_(const bench_take *t, int precond, int anchored, int isa, rt_err *err)
{
	ours_state *o = calloc(1, sizeof *o);
	if (!o) {
		rt_err_set(err, RT_ERR_NOMEM, "out of memory");
		return NULL;
	}
	o->anchored = anchored;
	/* exactly as rt_retargeter_init: the preconditioner assumes the
	 * temporal weight whether or not a given frame has an anchor */
	if (rt_solver_init(&o->s, t->np, take_w(t, 0), err) ||
	    (precond && rt_solver_precondition(&o->s, 1, anchored ? t->mu_pre : 0, err))) {
		rt_solver_free(&o->s);
		free(o);
		return NULL;
	}
	/* and with the retargeter's rebuild tolerances */
	o->s.pre_tol = t->pre_tol;
	o->s.pre_turn = t->pre_turn;
	if (isa >= 0 && rt_solver_set_isa(&o->s, (rt_solver_isa)isa)) {
		rt_err_set(err, RT_ERR_INVALID, "%s kernels not available on this CPU/build",
			   rt_solver_isa_name((rt_solver_isa)isa));
		rt_solver_free(&o->s);
		free(o);
		return NULL;
	}
	return o;
}

static void *ours_create(const bench_take *t, rt_err *err)
{
	return ours_create_(t, 1, 1, -1, err);
}
static void *ours_eq5_create(const bench_take *t, rt_err *err)
{
	return ours_create_(t, 1, 0, -1, err);
}
static void *ours_eq5_avx2_create(const bench_take *t, rt_err *err)
{
	return ours_create_(t, 1, 0, RT_ISA_AVX2, err);
}
static void *ours_eq5_scalar_create(const bench_take *t, rt_err *err)
{
	return ours_create_(t, 1, 0, RT_ISA_SCALAR, err);
}
static void *paper_create(const bench_take *t, rt_err *err)
{
	return ours_create_(t, 0, 0, -1, err);
}

static int ours_solve(void *state, const bench_take *t, int f, int budget, double (*x)[3],
		      bench_result *r)
{
	ours_state *o = state;
	/* The frame's weights and anchor, as the retargeter hands them over
	 * (with the preconditioner on, this rebuilds M^-1: per-frame cost). */
	int64_t t0 = rt_now_ns();
	if (rt_solver_set_weights(&o->s, take_w(t, f)))
		return RT_ERR_INVALID;
	if (o->anchored && t->mu[f] > 0)
		rt_solver_set_anchor(&o->s, take_anchor(t, f), t->mu[f]);
	else
		rt_solver_set_anchor(&o->s, NULL, 0);
	r->setup_ns = rt_now_ns() - t0;
	memcpy(x, take_start(t, f), sizeof(double[3]) * (size_t)t->np);
	rt_solve_info info;
	int rc = rt_solver_solve(&o->s, take_d(t, f), x, budget, 0.0, 0, &info);
	r->iterations = info.iterations;
	r->evaluations = info.evaluations;
	r->rebuilds = info.rebuilds;
	return rc;
}

static void ours_destroy(void *state)
{
	ours_state *o = state;
	if (o)
		rt_solver_free(&o->s);
	free(o);
}

/* ------------------------------------------------------------ liblbfgs */

#ifdef RT_BENCH_HAVE_LBFGS
_Static_assert(sizeof(lbfgsfloatval_t) == sizeof(double), "liblbfgs built for double");

typedef struct lb_state {
	const bench_take *t;
	int f;
	int evals, iters;
	lbfgsfloatval_t *x;
	lbfgs_parameter_t p;
} lb_state;

static lbfgsfloatval_t lb_eval(void *inst, const lbfgsfloatval_t *x, lbfgsfloatval_t *g,
			       const int n, const lbfgsfloatval_t step)
{
	(void)n;
	(void)step;
	lb_state *s = inst;
	s->evals++;
	return rt_stress(s->t->np, take_w(s->t, s->f), take_d(s->t, s->f),
			 (const double(*)[3])x, (double(*)[3])g);
}

static int lb_progress(void *inst, const lbfgsfloatval_t *x, const lbfgsfloatval_t *g,
		       const lbfgsfloatval_t fx, const lbfgsfloatval_t xnorm,
		       const lbfgsfloatval_t gnorm, const lbfgsfloatval_t step, int n, int k,
		       int ls)
{
	(void)x, (void)g, (void)fx, (void)xnorm, (void)gnorm, (void)step, (void)n, (void)ls;
	((lb_state *)inst)->iters = k;
	return 0;
}

static void *lb_create(const bench_take *t, rt_err *err)
{
	lb_state *s = calloc(1, sizeof *s);
	if (s)
		s->x = lbfgs_malloc(3 * t->np);
	if (!s || !s->x) {
		free(s);
		rt_err_set(err, RT_ERR_NOMEM, "out of memory");
		return NULL;
	}
	s->t = t;
	lbfgs_parameter_init(&s->p);
	/* defaults (m = 6, More-Thuente line search) except the stopping
	 * tests: epsilon = 0 and no delta test, the budget decides */
	s->p.epsilon = 0;
	s->p.past = 0;
	s->p.delta = 0;
	return s;
}

static int lb_solve(void *state, const bench_take *t, int f, int budget, double (*x)[3],
		    bench_result *r)
{
	lb_state *s = state;
	s->f = f;
	s->evals = s->iters = 0;
	s->p.max_iterations = budget; /* > 0: 0 would mean "no limit" */
	memcpy(s->x, take_start(t, f), sizeof(double[3]) * (size_t)t->np);
	lbfgsfloatval_t fx;
	int rc = lbfgs(3 * t->np, s->x, &fx, lb_eval, lb_progress, s, &s->p);
	memcpy(x, s->x, sizeof(double[3]) * (size_t)t->np);
	r->iterations = s->iters;
	r->evaluations = s->evals;
	/* Running out of iterations is the expected end; a failed line search
	 * (rounding) leaves the last good iterate in x: also an answer. Only
	 * argument errors are failures. */
	return rc == LBFGSERR_OUTOFMEMORY || rc == LBFGSERR_INVALID_N || rc == LBFGSERR_INVALID_X_SSE
		       ? RT_ERR_INVALID
		       : 0;
}

static void lb_destroy(void *state)
{
	lb_state *s = state;
	if (s)
		lbfgs_free(s->x);
	free(s);
}
#endif

/* ------------------------------------------------------------ Ceres */

#ifdef RT_BENCH_HAVE_CERES
typedef struct ce_state {
	bench_ceres *c;
} ce_state;

static void *ce_create_(const bench_take *t, bench_ceres_kind kind, rt_err *err)
{
	ce_state *s = calloc(1, sizeof *s);
	if (s)
		s->c = bench_ceres_new(kind, t->np);
	if (!s || !s->c) {
		free(s);
		rt_err_set(err, RT_ERR_NOMEM, "Ceres harness setup failed");
		return NULL;
	}
	return s;
}
static void *ce_lm_create(const bench_take *t, rt_err *err)
{
	return ce_create_(t, BENCH_CERES_LM, err);
}
static void *ce_lbfgs_create(const bench_take *t, rt_err *err)
{
	return ce_create_(t, BENCH_CERES_LBFGS, err);
}

static int ce_solve(void *state, const bench_take *t, int f, int budget, double (*x)[3],
		    bench_result *r)
{
	ce_state *s = state;
	memcpy(x, take_start(t, f), sizeof(double[3]) * (size_t)t->np);
	return bench_ceres_solve(s->c, take_w(t, f), take_d(t, f), &x[0][0], budget,
				 &r->iterations, &r->evaluations)
		       ? RT_ERR_INVALID
		       : 0;
}

static void ce_destroy(void *state)
{
	ce_state *s = state;
	if (s)
		bench_ceres_free(s->c);
	free(s);
}
#endif

/* ------------------------------------------------------------ the list */

static const bench_solver solvers[] = {
	{"ours", "rt_solver as the retargeter runs it: L-BFGS with the Gauss-Newton "
		 "preconditioner + temporal anchor (objective: eq. 5 + anchor)",
	 OBJ_ANCHORED, ours_create, ours_solve, ours_destroy, 0},
	{"ours-eq5", "rt_solver, preconditioned, no anchor (objective: exactly eq. 5)", OBJ_EQ5,
	 ours_eq5_create, ours_solve, ours_destroy, 0},
	{"ours-eq5-avx2", "ours-eq5 with the AVX2 kernels forced", OBJ_EQ5, ours_eq5_avx2_create,
	 ours_solve, ours_destroy, 1},
	{"ours-eq5-scalar", "ours-eq5 with the portable scalar kernels forced", OBJ_EQ5,
	 ours_eq5_scalar_create, ours_solve, ours_destroy, 1},
	{"paper-spg", "the paper's method: plain spectral gradient + Zhang-Hager line search "
		      "(rt_solver without preconditioner), eq. 5",
	 OBJ_EQ5, paper_create, ours_solve, ours_destroy, 0},
#ifdef RT_BENCH_HAVE_LBFGS
	{"liblbfgs", "liblbfgs L-BFGS (m = 6, More-Thuente), analytic gradient (rt_stress), eq. 5",
	 OBJ_EQ5, lb_create, lb_solve, lb_destroy, 0},
#endif
#ifdef RT_BENCH_HAVE_CERES
	{"ceres-lm", NULL, OBJ_EQ5, ce_lm_create, ce_solve, ce_destroy, 0},
	{"ceres-lbfgs", NULL, OBJ_EQ5, ce_lbfgs_create, ce_solve, ce_destroy, 0},
#endif
};

int bench_solvers(const bench_solver **list)
{
	static bench_solver copy[sizeof solvers / sizeof *solvers];
	static int ready;
	const int n = (int)(sizeof solvers / sizeof *solvers);
	if (!ready) {
		for (int i = 0; i < n; i++) {
			copy[i] = solvers[i];
#ifdef RT_BENCH_HAVE_CERES
			if (!copy[i].what)
				copy[i].what = bench_ceres_describe(
				    strcmp(copy[i].name, "ceres-lm") ? BENCH_CERES_LBFGS : BENCH_CERES_LM);
#endif
		}
		ready = 1;
	}
	*list = copy;
	return n;
}

int bench_have_ceres(void)
{
#ifdef RT_BENCH_HAVE_CERES
	return 1;
#else
	return 0;
#endif
}

int bench_have_lbfgs(void)
{
#ifdef RT_BENCH_HAVE_LBFGS
	return 1;
#else
	return 0;
#endif
}
