/* retarget-bench: shared types.
 *
 * A take is a list of per-frame distance-geometry problems (paper eq. 5),
 * recorded once from the real retargeter and then fed, identically, to
 * every solver. Every problem is self-contained: target distances d, the
 * frame's weights w, the start X the retargeter's solver got, and the
 * temporal anchor (weight mu, 0 on first frames and cuts).
 */
#ifndef RT_BENCH_H
#define RT_BENCH_H

#include <stddef.h>
#include <stdint.h>

#include "rt_error.h"

/* The two objectives a solver can be asked to minimise. */
typedef enum bench_objective {
	OBJ_ANCHORED = 0, /* eq. 5 + mu sum |x_u - a_u|^2: what the retargeter solves */
	OBJ_EQ5 = 1,	  /* exactly eq. 5 */
	OBJ_COUNT = 2,
} bench_objective;

typedef struct bench_take {
	char name[64];	  /* short label ("cmu-mb_13_29") */
	char path[512];	  /* the BVH file, or "synthetic" */
	char scale[64];	  /* the --scale argument applied to the target */
	int joints;	  /* target joints */
	int np;		  /* EDM points (the problem's n) */
	int npairs;
	int nframes;	  /* problems kept */
	int take_frames;  /* frames of the take the retargeter ran over */
	double mu_pre;	  /* anchor weight the retargeter's preconditioner assumes */
	double pre_tol, pre_turn; /* its solver's rebuild tolerances */
	double *d;	  /* nframes x npairs */
	double *w;	  /* nframes x npairs */
	double *start;	  /* nframes x np x 3 */
	double *anchor;	  /* nframes x np x 3 (meaningful where mu > 0) */
	double *mu;	  /* nframes */
	int *src_frame;	  /* take frame each problem came from */
	double *ref[OBJ_COUNT]; /* nframes: tightly converged objective */
	/* The retargeter as deployed (default options, no deadline): its own
	 * result on each recorded problem. */
	double *prod_obj; /* nframes, anchored objective at its answer */
	double *prod_us;  /* nframes, time of its solve call */
	int *prod_iters;
	double *prod_lambda; /* nframes: its spectral step on entry */
	int *prod_cap;	  /* nframes: its iteration cap */
	double *prod_gtol; /* nframes: its gradient tolerance */
	int resolves;	  /* limb-repair re-solves seen (not recorded) */
	int replay_identical; /* problems whose replay matched it bit for bit */
	double ref_seconds; /* time spent on the references */
} bench_take;

static inline const double *take_d(const bench_take *t, int f)
{
	return t->d + (size_t)f * (size_t)t->npairs;
}
static inline const double *take_w(const bench_take *t, int f)
{
	return t->w + (size_t)f * (size_t)t->npairs;
}
static inline const double (*take_start(const bench_take *t, int f))[3]
{
	return (const double(*)[3])(t->start + (size_t)f * 3 * (size_t)t->np);
}
static inline const double (*take_anchor(const bench_take *t, int f))[3]
{
	return (const double(*)[3])(t->anchor + (size_t)f * 3 * (size_t)t->np);
}

/* What recording keeps: every frame (max_frames = 0), the first
 * first_frames frames only (--quick: the retargeter stops there), or
 * max_frames problems evenly spread over the take (frame 0 always in). */
typedef struct bench_record_opts {
	const char *scale; /* NULL: try '*ForeArm=1.35', then 'LowerArm_*=1.35' */
	int first_frames;
	int max_frames;
} bench_record_opts;

/* Load a BVH take, build the rig (target = source with the scale applied),
 * run the retargeter over it and record the problems. */
int bench_take_record_file(bench_take *t, const char *path,
			   const bench_record_opts *o, rt_err *err);
/* The same for the synthetic 128-joint skeleton (six arms with five
 * three-joint fingers each), frames frames of smooth random motion. */
int bench_take_record_synthetic(bench_take *t, int frames,
				const bench_record_opts *o, rt_err *err);
void bench_take_free(bench_take *t);

/* Objective obj of frame f at x (untimed; the common yardstick). */
double bench_objective_value(const bench_take *t, int f, bench_objective obj,
			     const double (*x)[3]);
/* Check the recording: solve every problem again with the retargeter's
 * own settings (cap, tolerance, spectral step on entry) and count the
 * frames whose objective is bit-identical to the retargeter's. Sets and
 * returns t->replay_identical. */
int bench_take_replay(bench_take *t);
/* Compute t->ref[] (our solver, 5000 iterations, gtol 0, same start). */
int bench_take_references(bench_take *t, int iters, rt_err *err);

/* ------------------------------------------------------------ solvers */

typedef struct bench_result {
	int iterations;
	int evaluations;
	int64_t setup_ns; /* per-frame setup inside the timed call (weights) */
	int rebuilds;	  /* preconditioner builds inside the call */
} bench_result;

typedef struct bench_solver {
	const char *name;
	const char *what;	  /* one line for the table legend */
	bench_objective objective;
	/* Setup (untimed): everything that depends on the take only. */
	void *(*create)(const bench_take *t, rt_err *err);
	/* Solve frame f with at most budget iterations, from the recorded
	 * start, into x (np x 3). Timed as a whole: anything the solver must
	 * do per frame (take the new weights, the anchor) is inside. */
	int (*solve)(void *state, const bench_take *t, int f, int budget,
		     double (*x)[3], bench_result *r);
	void (*destroy)(void *state);
	int optional; /* run only when --solvers names it */
} bench_solver;

/* The solvers compiled in, in table order; returns their count. */
int bench_solvers(const bench_solver **list);

/* Ceres is compiled in (bench/ceres_harness.cc)? */
int bench_have_ceres(void);
int bench_have_lbfgs(void);

/* ------------------------------------------------------------ allocations */

/* Heap allocations (malloc, calloc, realloc, aligned) since start. */
uint64_t bench_alloc_count(void);
/* 0 when the count is not available (not glibc, or under ASan). */
int bench_alloc_counting(void);

#endif
