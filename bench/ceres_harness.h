/* retarget-bench: a C interface to the Ceres Solver harness
 * (ceres_harness.cc). Compiled only when Ceres is found at configure time;
 * the daemon and the library never see it.
 *
 * One harness object per take and solver run: it builds the Ceres problem
 * once (the pair structure does not change from frame to frame) and reads
 * each frame's weights and distances through pointers set per solve.
 */
#ifndef RT_BENCH_CERES_HARNESS_H
#define RT_BENCH_CERES_HARNESS_H

#ifdef __cplusplus
extern "C" {
#endif

typedef enum bench_ceres_kind {
	BENCH_CERES_LM = 0,	/* Levenberg-Marquardt, one residual per pair */
	BENCH_CERES_LBFGS = 1,	/* GradientProblemSolver, L-BFGS */
} bench_ceres_kind;

typedef struct bench_ceres bench_ceres;

/* n points; NULL on failure (out of memory, or an exception). */
bench_ceres *bench_ceres_new(bench_ceres_kind kind, int n);
void bench_ceres_free(bench_ceres *c);

/* Minimise eq. 5 for weights w and distances d (npairs each, upper-triangle
 * row order) from x (n x 3, overwritten with the result) with at most
 * max_iters iterations and every tolerance at zero. Returns 0, or -1 if
 * Ceres refused the problem. */
int bench_ceres_solve(bench_ceres *c, const double *w, const double *d, double *x,
		      int max_iters, int *iterations, int *evaluations);

/* "Ceres 2.1.0, LM: <linear solver>" */
const char *bench_ceres_describe(bench_ceres_kind kind);

#ifdef __cplusplus
}
#endif

#endif
