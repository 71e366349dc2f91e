/* retarget-bench: per-frame solver speed at equal accuracy, side by side.
 *
 *   retarget-bench [options] [TAKE.bvh ...]
 *
 * For each take: run the real retargeter once (default options, no
 * deadline) and record every frame's problem (bench/problems.c); compute a
 * tightly converged reference per frame; then, pinned to one core, feed the
 * identical problems to every solver (bench/solvers.c) at a sweep of
 * iteration budgets, and report the time per frame at the smallest budget
 * whose median relative excess over the reference is within the target.
 * Output: a table on stdout, --json FILE, --png FILE (gnuplot).
 */
#include <errno.h>
#include <getopt.h>
#include <math.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "bench.h"
#include "rt_solver.h"

#ifndef RT_BENCH_BUILD_TYPE
#define RT_BENCH_BUILD_TYPE "unknown"
#endif
#ifndef RT_BENCH_MOCAP
#define RT_BENCH_MOCAP "../shared/mocap"
#endif

static const char *const default_takes[] = {
	"cmu-mb_13_29.bvh",		      /* 31 joints */
	"cmu-daz-scaled_60_01.bvh",	      /* 43 joints, fingers */
	"dataset-1_dance-short_normal_001.bvh", /* Bandai, 22 joints */
};

/* Iteration budgets swept (then refined by bisection around the target). */
static const int grid[] = {1,   2,   3,   4,   5,   6,   8,    10,   12,   15,   20,
			   25,  30,  40,  50,  60,  80,  100,  120,  150,  200,  250,
			   300, 400, 500, 600, 800, 1000, 1500, 2000, 3000, 5000};
#define NGRID ((int)(sizeof grid / sizeof *grid))

static const char usage_text[] =
	"Usage: retarget-bench [options] [TAKE.bvh ...]\n"
	"\n"
	"Per-frame distance-geometry solves (Bernardin et al. 2017, eq. 5) recorded from\n"
	"the real retargeter (default options, no deadline) on takes retargeted onto\n"
	"their own skeleton with forearms 35% longer, then fed identically, on one\n"
	"core, to every solver: ours (rt_solver), the paper's plain spectral gradient,\n"
	"liblbfgs and Ceres (LM and L-BFGS) when compiled in. Each solver's iteration\n"
	"budget is swept; reported is the time per frame at the smallest budget whose\n"
	"median relative stress excess over a tightly converged reference is <= the\n"
	"target.\n"
	"\n"
	"Takes (default: " RT_BENCH_MOCAP "/{cmu-mb_13_29,cmu-daz-scaled_60_01,\n"
	"dataset-1_dance-short_normal_001}.bvh; missing defaults are skipped):\n"
	"      --scale NAME=F     target scaling (default: '*ForeArm=1.35', or\n"
	"                         'LowerArm_*=1.35' when no joint matches)\n"
	"      --frames N         keep N problems per take, evenly spread over the\n"
	"                         take (frame 0 always kept); 0 = all (default 0)\n"
	"      --synthetic N      add the synthetic 128-joint take with N frames\n"
	"                         (default 240; 0 = none)\n"
	"Sweep:\n"
	"      --solvers LIST     comma-separated subset of the solvers (see below)\n"
	"      --target X         median relative excess to reach (default 1e-3)\n"
	"      --floor X          keep sweeping down to this excess, for the plot\n"
	"                         (default 1e-6)\n"
	"      --ref-iters N      reference: our solver, N iterations, gtol 0 (5000)\n"
	"      --max-seconds S    sweep time per solver and take (default 60)\n"
	"      --max-budget N     largest iteration budget tried (default 5000)\n"
	"      --cpu N            core to pin to (default: the last allowed one)\n"
	"      --repeat R         time the reported budget R times from a fresh\n"
	"                         state, each frame's fastest (default 5; 1 with\n"
	"                         --quick); the sweep itself runs once\n"
	"Output:\n"
	"      --json FILE        results as JSON\n"
	"      --png FILE         time per frame against stress excess (gnuplot)\n"
	"      --quick            smoke test: the first 20 frames of each take, a\n"
	"                         6-frame synthetic take, 2 s per sweep\n"
	"  -h, --help             this help\n"
	"\n"
	"Exit status: 0 ok, 2 bad usage or input, 1 failure.\n";

typedef struct opts {
	const char *json, *png, *scale, *solvers;
	const char *takes[64];
	int ntakes;
	int quick, frames, synthetic, ref_iters, max_budget, cpu, repeat;
	double target, floor, max_seconds;
} opts;

/* ------------------------------------------------------------ results */

typedef struct run_stats {
	int budget;
	int nframes; /* frames run: all, or 1 (a first-frame-only run) */
	double min_ex, med_ex, p90_ex, max_ex;
	double below; /* fraction of frames below the reference (excess < -1e-6) */
	double med_us, p99_us, max_us, mean_us, setup_med_us, solve_med_us;
	double iters, evals, allocs; /* per frame */
	double rebuilds;	    /* preconditioner builds per frame */
	double f0_us, f0_ex;	    /* frame 0 */
	int failures;
	int repeat;		    /* passes timed (per-frame minimum) */
} run_stats;

typedef struct solver_report {
	const bench_solver *s;
	run_stats *runs;
	int nruns, cap;
	int chosen;	/* run at the target, -1: not reached */
	int best;	/* full run with the lowest median excess */
	int first_budget;
	double first_us, first_ex; /* -1 / NAN: not reached */
	int capped;	/* the time cap stopped the sweep */
	int loose;	/* the cap cut the bisection short: budget is an upper bound */
	double seconds;
	char error[RT_ERR_LEN];
} solver_report;

typedef struct take_report {
	bench_take t;
	solver_report *sr;
	int nsr;
	/* the retargeter as deployed, on the same problems */
	double prod_med_ex, prod_med_us, prod_p99_us, prod_max_us, prod_iters;
	int anchored;		/* problems with an anchor */
} take_report;

/* ------------------------------------------------------------ helpers */

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return x < y ? -1 : x > y;
}

/* Quantile q of v[0..n) (sorted in place), linear between ranks. */
static double quantile(double *v, int n, double q)
{
	if (n <= 0)
		return NAN;
	qsort(v, (size_t)n, sizeof *v, cmp_double);
	double pos = q * (n - 1);
	int i = (int)pos;
	if (i >= n - 1)
		return v[n - 1];
	return v[i] + (pos - i) * (v[i + 1] - v[i]);
}

static double rel_excess(double f, double ref)
{
	if (!isfinite(f))
		return INFINITY;
	return (f - ref) / fmax(ref, 1e-300);
}

static double elapsed_s(int64_t t0)
{
	return (double)(rt_now_ns() - t0) / 1e9;
}

/* ------------------------------------------------------------ one run */

typedef struct scratch {
	double *us, *ex, *setup, *solve;
	double (*x)[3];
	volatile double sink;
} scratch;

/* Bring frame f's problem into the cache, as the retargeter has it when it
 * calls its solver (it has just computed the distances and weights): the
 * recorded takes are tens of megabytes, and fetching a frame's 3-300 KB
 * from memory inside the timed call would be timed too. Every solver gets
 * the same. */
static double touch_frame(const bench_take *t, int f)
{
	double s = 0;
	const double *d = take_d(t, f), *w = take_w(t, f);
	const double *x = &take_start(t, f)[0][0], *a = &take_anchor(t, f)[0][0];
	for (int k = 0; k < t->npairs; k += 8)
		s += d[k] + w[k];
	for (int k = 0; k < 3 * t->np; k += 8)
		s += x[k] + a[k];
	return s;
}

/* One run: every frame in order from a fresh solver state, at one
 * budget. With repeat > 1 the whole run is repeated (each time from a
 * fresh state, so every frame sees the same history) and each frame's
 * time is its fastest: on a shared machine that removes the other
 * processes' interruptions rather than averaging them in. Accuracy,
 * counts and allocations come from the first pass (they do not depend on
 * the pass). */
static int run_solver(const bench_solver *s, const bench_take *t, int budget, int nframes,
		      int repeat, scratch *sc, run_stats *o, rt_err *err)
{
	memset(o, 0, sizeof *o);
	o->budget = budget;
	o->nframes = nframes;
	double iters = 0, evals = 0, rebuilds = 0;
	uint64_t allocs = 0;
	for (int pass = 0; pass < (repeat > 1 ? repeat : 1); pass++) {
		void *st = s->create(t, err);
		if (!st)
			return -1;
		for (int f = 0; f < nframes; f++) {
			bench_result r = {0, 0, 0, 0};
			sc->sink += touch_frame(t, f);
			const uint64_t a0 = bench_alloc_count();
			const int64_t t0 = rt_now_ns();
			int rc = s->solve(st, t, f, budget, sc->x, &r);
			const int64_t t1 = rt_now_ns();
			const double us = (double)(t1 - t0) / 1e3, setup = (double)r.setup_ns / 1e3;
			if (pass > 0) {
				if (us < sc->us[f]) {
					sc->us[f] = us;
					sc->setup[f] = setup;
				}
				continue;
			}
			allocs += bench_alloc_count() - a0;
			sc->us[f] = us;
			sc->setup[f] = setup;
			iters += r.iterations;
			evals += r.evaluations;
			rebuilds += r.rebuilds;
			if (rc) {
				o->failures++;
				sc->ex[f] = INFINITY;
			} else {
				double v = bench_objective_value(t, f, s->objective,
								 (const double(*)[3])sc->x);
				sc->ex[f] = rel_excess(v, t->ref[s->objective][f]);
			}
		}
		s->destroy(st);
	}
	o->repeat = repeat > 1 ? repeat : 1;
	o->f0_us = sc->us[0];
	o->f0_ex = sc->ex[0];
	o->iters = iters / nframes;
	o->evals = evals / nframes;
	o->rebuilds = rebuilds / nframes;
	o->allocs = bench_alloc_counting() ? (double)allocs / nframes : NAN;
	double sum = 0;
	for (int f = 0; f < nframes; f++)
		sum += sc->us[f];
	o->mean_us = sum / nframes;
	o->med_ex = quantile(sc->ex, nframes, 0.5);
	o->p90_ex = quantile(sc->ex, nframes, 0.9);
	o->max_ex = sc->ex[nframes - 1];
	o->min_ex = sc->ex[0]; /* sorted by the quantiles above */
	int below = 0;
	while (below < nframes && sc->ex[below] < -1e-6)
		below++;
	o->below = (double)below / nframes;
	for (int f = 0; f < nframes; f++)
		sc->solve[f] = sc->us[f] - sc->setup[f];
	o->solve_med_us = quantile(sc->solve, nframes, 0.5);
	o->setup_med_us = quantile(sc->setup, nframes, 0.5);
	o->med_us = quantile(sc->us, nframes, 0.5);
	o->p99_us = quantile(sc->us, nframes, 0.99);
	o->max_us = sc->us[nframes - 1];
	return 0;
}

static run_stats *add_run(solver_report *r)
{
	if (r->nruns == r->cap) {
		int cap = r->cap ? 2 * r->cap : 32;
		run_stats *p = realloc(r->runs, (size_t)cap * sizeof *p);
		if (!p)
			return NULL;
		r->runs = p;
		r->cap = cap;
	}
	return &r->runs[r->nruns++];
}

/* Run and append; NULL on failure (r->error says why). */
static run_stats *do_run(solver_report *r, const bench_take *t, int budget, int nframes,
			 scratch *sc)
{
	run_stats tmp;
	rt_err err = {""};
	if (run_solver(r->s, t, budget, nframes, 1, sc, &tmp, &err)) {
		snprintf(r->error, sizeof r->error, "%s", err.msg[0] ? err.msg : "setup failed");
		return NULL;
	}
	run_stats *o = add_run(r);
	if (!o) {
		snprintf(r->error, sizeof r->error, "out of memory");
		return NULL;
	}
	*o = tmp;
	return o;
}

static int cmp_run(const void *a, const void *b)
{
	const run_stats *x = a, *y = b;
	if (x->nframes != y->nframes)
		return x->nframes < y->nframes ? 1 : -1; /* full runs first */
	return (x->budget > y->budget) - (x->budget < y->budget);
}

/* The sweep for one solver on one take. */
static void sweep(solver_report *r, const bench_take *t, const opts *o, scratch *sc)
{
	const int64_t t0 = rt_now_ns();
	const int nf = t->nframes;
	int pass = -1, fail = 0, gi = 0; /* budgets bracketing the target */
	double hist[NGRID];

	/* 1. Up the grid to the first budget within the target. Stalled
	 * (no 5% gain over four budget steps): the solver has gone as far as
	 * it goes from these starts. */
	for (; gi < NGRID && grid[gi] <= o->max_budget; gi++) {
		run_stats *s = do_run(r, t, grid[gi], nf, sc);
		if (!s)
			goto done;
		hist[gi] = s->med_ex;
		if (s->med_ex <= o->target) {
			pass = grid[gi];
			break;
		}
		fail = grid[gi];
		if ((gi >= 4 && s->med_ex > 0.95 * hist[gi - 4]) || elapsed_s(t0) > o->max_seconds) {
			r->capped = elapsed_s(t0) > o->max_seconds;
			break;
		}
	}
	/* 2. Bisect between the last budget short of the target and the
	 * first that reaches it: the grid alone would over-state a budget by
	 * up to 50%. */
	while (pass > 0 && pass - fail > 1 && elapsed_s(t0) <= o->max_seconds) {
		const int mid = fail + (pass - fail) / 2;
		run_stats *s = do_run(r, t, mid, nf, sc);
		if (!s)
			goto done;
		if (s->med_ex <= o->target)
			pass = mid;
		else
			fail = mid;
	}
	r->loose = pass > 0 && pass - fail > 1;
	/* 3. For the plot: on down the grid to the floor, while time lasts
	 * and the solver still gains 5% per two steps. */
	if (pass > 0 && hist[gi] > o->floor)
		for (gi++; gi < NGRID && grid[gi] <= o->max_budget; gi++) {
			if (elapsed_s(t0) > o->max_seconds) {
				r->capped = 1;
				break;
			}
			run_stats *s = do_run(r, t, grid[gi], nf, sc);
			if (!s)
				goto done;
			hist[gi] = s->med_ex;
			if (s->med_ex <= o->floor || (gi >= 2 && s->med_ex > 0.95 * hist[gi - 2]))
				break;
		}

	/* First frame: the smallest budget at which frame 0 alone is within
	 * the target, continuing past the full sweep on frame 0 only. */
	int f0_pass = -1, f0_fail = 0;
	for (int i = 0; i < r->nruns; i++) {
		const run_stats *s = &r->runs[i];
		if (s->f0_ex <= o->target) {
			if (f0_pass < 0 || s->budget < f0_pass)
				f0_pass = s->budget;
		}
	}
	for (int i = 0; i < r->nruns; i++) {
		const run_stats *s = &r->runs[i];
		if (s->f0_ex > o->target && s->budget > f0_fail &&
		    (f0_pass < 0 || s->budget < f0_pass))
			f0_fail = s->budget;
	}
	for (int gj = 0; f0_pass < 0 && gj < NGRID && grid[gj] <= o->max_budget; gj++) {
		if (grid[gj] <= f0_fail || elapsed_s(t0) > 2 * o->max_seconds)
			continue;
		run_stats *s = do_run(r, t, grid[gj], 1, sc);
		if (!s)
			goto done;
		if (s->f0_ex <= o->target)
			f0_pass = grid[gj];
		else
			f0_fail = grid[gj];
	}
	while (f0_pass > 0 && f0_pass - f0_fail > 1 && elapsed_s(t0) <= 2 * o->max_seconds) {
		const int mid = f0_fail + (f0_pass - f0_fail) / 2;
		run_stats *s = do_run(r, t, mid, 1, sc);
		if (!s)
			goto done;
		if (s->f0_ex <= o->target)
			f0_pass = mid;
		else
			f0_fail = mid;
	}
	/* One timing of a first frame is one sample: the fastest of --repeat
	 * fresh first frames at that budget. */
	if (f0_pass > 0) {
		run_stats s;
		rt_err err;
		if (run_solver(r->s, t, f0_pass, 1, o->repeat < 3 ? 3 : o->repeat, sc, &s, &err))
			goto done;
		r->first_ex = s.f0_ex;
		r->first_budget = f0_pass;
		r->first_us = s.f0_us;
	}

done:
	qsort(r->runs, (size_t)r->nruns, sizeof *r->runs, cmp_run);
	for (int i = 0; i < r->nruns; i++) {
		const run_stats *s = &r->runs[i];
		if (s->nframes != nf)
			continue;
		if (r->chosen < 0 && s->med_ex <= o->target)
			r->chosen = i;
		if (r->best < 0 || s->med_ex < r->runs[r->best].med_ex)
			r->best = i;
	}
	/* The reported run, timed again: --repeat passes, per-frame minimum. */
	const int rep = r->chosen >= 0 ? r->chosen : r->best;
	if (rep >= 0 && o->repeat > 1) {
		run_stats s;
		rt_err err = {""};
		if (!run_solver(r->s, t, r->runs[rep].budget, nf, o->repeat, sc, &s, &err))
			r->runs[rep] = s;
	}
	r->seconds = elapsed_s(t0);
}

/* ------------------------------------------------------------ the table */

static void fmt_us(char *b, size_t n, double us)
{
	if (!isfinite(us))
		snprintf(b, n, "-");
	else if (us < 100)
		snprintf(b, n, "%.2f", us);
	else if (us < 10000)
		snprintf(b, n, "%.0f", us);
	else
		snprintf(b, n, "%.3g", us);
}

static const run_stats *report_run(const solver_report *r)
{
	if (r->chosen >= 0)
		return &r->runs[r->chosen];
	return r->best >= 0 ? &r->runs[r->best] : NULL;
}

static const solver_report *find_solver(const take_report *tr, const char *name)
{
	for (int i = 0; i < tr->nsr; i++)
		if (!strcmp(tr->sr[i].s->name, name))
			return &tr->sr[i];
	return NULL;
}

static void print_take(const take_report *tr, const opts *o)
{
	const bench_take *t = &tr->t;
	printf("\n%s: %d joints, %d points, %d pairs; %d problems (%d with an anchor) from %d "
	       "frames; target %s\n",
	       t->name, t->joints, t->np, t->npairs, t->nframes, tr->anchored, t->take_frames,
	       t->scale);
	printf("  recording check: %d of %d problems replayed with the retargeter's settings give "
	       "its objective to 1e-6\n",
	       t->replay_identical, t->nframes);
	printf("  references: %.1f s; retargeter as deployed (default options: %d iterations, "
	       "%d on first frames and cuts, gtol %g, %g on those): median excess %.2e, %.1f "
	       "iterations, median %.2f us, p99 %.2f us, max %.1f us (one pass); %d limb-repair "
	       "re-solves not recorded\n",
	       t->ref_seconds, t->nframes > 1 ? t->prod_cap[1] : t->prod_cap[0], t->prod_cap[0],
	       t->nframes > 1 ? t->prod_gtol[1] : t->prod_gtol[0], t->prod_gtol[0], tr->prod_med_ex, tr->prod_iters, tr->prod_med_us, tr->prod_p99_us,
	       tr->prod_max_us, t->resolves);
	printf("  %-15s %-5s %6s %10s %9s %9s %9s %8s %8s %9s %6s %8s %7s %8s\n", "solver", "obj",
	       "budget", "med.excess", "median", "p99", "max", "setup", "solve", "first", "(budg)",
	       "evals", "builds", "allocs");
	printf("  %-15s %-5s %6s %10s %9s %9s %9s %8s %8s %9s %6s %8s %7s %8s\n", "", "", "iter", "",
	       "us", "us", "us", "us", "us", "us", "", "/frame", "/frame", "/frame");
	for (int i = 0; i < tr->nsr; i++) {
		const solver_report *r = &tr->sr[i];
		const run_stats *s = report_run(r);
		if (r->error[0] && !s) {
			printf("  %-15s failed: %s\n", r->s->name, r->error);
			continue;
		}
		if (!s)
			continue;
		char med[32], p99[32], mx[32], setup[32], solve[32], first[32], fb[16], al[32];
		fmt_us(med, sizeof med, s->med_us);
		fmt_us(p99, sizeof p99, s->p99_us);
		fmt_us(mx, sizeof mx, s->max_us);
		fmt_us(setup, sizeof setup, s->setup_med_us);
		fmt_us(solve, sizeof solve, s->solve_med_us);
		fmt_us(first, sizeof first, r->first_budget > 0 ? r->first_us : NAN);
		snprintf(fb, sizeof fb, r->first_budget > 0 ? "%d" : "-", r->first_budget);
		snprintf(al, sizeof al, isfinite(s->allocs) ? "%.1f" : "-", s->allocs);
		printf("  %-15s %-5s %5d%s %10.2e %9s %9s %9s %8s %8s %9s %6s %8.1f %7.3f %8s\n",
		       r->s->name, r->s->objective == OBJ_ANCHORED ? "anch" : "eq5", s->budget,
		       r->chosen < 0 ? "!" : r->loose ? "*" : " ", s->med_ex, med, p99, mx, setup, solve, first, fb,
		       s->evals, s->rebuilds, al);
	}
	/* Eq. 5 is not convex: from the same start a solver may end in a lower
	 * minimum than the reference did. Say how often. */
	printf("  frames below the reference (another, lower minimum; excess < -1e-6) at the "
	       "target budget:");
	for (int i = 0; i < tr->nsr; i++) {
		const solver_report *r = &tr->sr[i];
		if (r->chosen >= 0)
			printf(" %s %.2f%%", r->s->name, 100 * r->runs[r->chosen].below);
	}
	printf("\n");
	/* Equal-accuracy ratios on exactly eq. 5. */
	const solver_report *ref = find_solver(tr, "ours-eq5");
	if (ref && ref->chosen >= 0) {
		const double base = ref->runs[ref->chosen].med_us;
		printf("  median time at equal accuracy (excess <= %.0e), relative to ours-eq5:", o->target);
		for (int i = 0; i < tr->nsr; i++) {
			const solver_report *r = &tr->sr[i];
			if (r == ref || r->chosen < 0)
				continue;
			printf(" %s %.1fx", r->s->name, r->runs[r->chosen].med_us / base);
		}
		printf("\n");
	}
}

static void print_growth(const take_report *tr, int ntr)
{
	const char *names[] = {"ours", "ours-eq5", "paper-spg", "liblbfgs", "ceres-lm",
			       "ceres-lbfgs"};
	printf("\nGrowth: median time per frame (us) at the target accuracy\n");
	printf("  %-36s %6s %6s %6s", "take", "joints", "points", "pairs");
	for (size_t k = 0; k < sizeof names / sizeof *names; k++)
		printf(" %11s", names[k]);
	printf("\n");
	for (int i = 0; i < ntr; i++) {
		const bench_take *t = &tr[i].t;
		printf("  %-36s %6d %6d %6d", t->name, t->joints, t->np, t->npairs);
		for (size_t k = 0; k < sizeof names / sizeof *names; k++) {
			const solver_report *r = find_solver(&tr[i], names[k]);
			char b[32];
			fmt_us(b, sizeof b, r && r->chosen >= 0 ? r->runs[r->chosen].med_us : NAN);
			printf(" %11s", b);
		}
		printf("\n");
	}
}

/* ------------------------------------------------------------ JSON */

static void json_str(FILE *f, const char *s)
{
	fputc('"', f);
	for (; *s; s++) {
		unsigned char c = (unsigned char)*s;
		if (c == '"' || c == '\\')
			fprintf(f, "\\%c", c);
		else if (c < 0x20)
			fprintf(f, "\\u%04x", c);
		else
			fputc(c, f);
	}
	fputc('"', f);
}

/* "model name" from /proc/cpuinfo, or "unknown". */
static void cpu_model(char *out, size_t n)
{
	snprintf(out, n, "unknown");
	FILE *f = fopen("/proc/cpuinfo", "r");
	if (!f)
		return;
	char line[512];
	while (fgets(line, sizeof line, f)) {
		char *c = strchr(line, ':');
		if (strncmp(line, "model name", 10) || !c)
			continue;
		c += 1 + (c[1] == ' ');
		c[strcspn(c, "\n")] = 0;
		snprintf(out, n, "%s", c);
		break;
	}
	fclose(f);
}

static void json_num(FILE *f, double v)
{
	if (isfinite(v))
		fprintf(f, "%.6g", v);
	else
		fprintf(f, "null");
}

static void json_run(FILE *f, const run_stats *s)
{
	fprintf(f, "{\"budget\": %d, \"frames\": %d, \"min_excess\": ", s->budget, s->nframes);
	json_num(f, s->min_ex);
	fprintf(f, ", \"fraction_below_reference\": ");
	json_num(f, s->below);
	fprintf(f, ", \"median_excess\": ");
	json_num(f, s->med_ex);
	fprintf(f, ", \"p90_excess\": ");
	json_num(f, s->p90_ex);
	fprintf(f, ", \"max_excess\": ");
	json_num(f, s->max_ex);
	fprintf(f, ", \"median_us\": ");
	json_num(f, s->med_us);
	fprintf(f, ", \"p99_us\": ");
	json_num(f, s->p99_us);
	fprintf(f, ", \"max_us\": ");
	json_num(f, s->max_us);
	fprintf(f, ", \"mean_us\": ");
	json_num(f, s->mean_us);
	fprintf(f, ", \"setup_median_us\": ");
	json_num(f, s->setup_med_us);
	fprintf(f, ", \"solve_median_us\": ");
	json_num(f, s->solve_med_us);
	fprintf(f, ", \"iterations_per_frame\": ");
	json_num(f, s->iters);
	fprintf(f, ", \"evaluations_per_frame\": ");
	json_num(f, s->evals);
	fprintf(f, ", \"preconditioner_builds_per_frame\": ");
	json_num(f, s->rebuilds);
	fprintf(f, ", \"allocations_per_frame\": ");
	json_num(f, s->allocs);
	fprintf(f, ", \"frame0_us\": ");
	json_num(f, s->f0_us);
	fprintf(f, ", \"frame0_excess\": ");
	json_num(f, s->f0_ex);
	fprintf(f, ", \"failures\": %d, \"timed_passes\": %d}", s->failures, s->repeat);
}

static int write_json(const char *path, const take_report *tr, int ntr, const opts *o,
		      int cpu)
{
	FILE *f = fopen(path, "w");
	if (!f) {
		fprintf(stderr, "retarget-bench: %s: %s\n", path, strerror(errno));
		return 1;
	}
	fprintf(f, "{\n  \"bench\": \"retarget-bench\",\n  \"accuracy_target\": ");
	json_num(f, o->target);
	fprintf(f, ",\n  \"reference\": \"our solver (preconditioned), %d iterations, gtol 0, "
		   "same start\",\n",
		o->ref_iters);
	char model[256];
	cpu_model(model, sizeof model);
	fprintf(f, "  \"build_type\": ");
	json_str(f, RT_BENCH_BUILD_TYPE);
	fprintf(f, ",\n  \"cpu_model\": ");
	json_str(f, model);
	fprintf(f, ",\n  \"pinned_cpu\": %d,\n  \"cpu_features\": {\"avx2\": %s, \"fma\": %s, "
		   "\"avx512f\": %s},\n",
		cpu, __builtin_cpu_supports("avx2") ? "true" : "false",
		__builtin_cpu_supports("fma") ? "true" : "false",
		__builtin_cpu_supports("avx512f") ? "true" : "false");
	fprintf(f, "  \"solver_isa\": \"%s\",\n  \"timed_passes\": %d,\n",
		rt_solver_isa_name(rt_solver_isa_best()), o->repeat);
	fprintf(f, "  \"quick\": %s,\n  \"takes\": [\n", o->quick ? "true" : "false");
	for (int i = 0; i < ntr; i++) {
		const take_report *r = &tr[i];
		const bench_take *t = &r->t;
		fprintf(f, "    {\"name\": ");
		json_str(f, t->name);
		fprintf(f, ", \"path\": ");
		json_str(f, t->path);
		fprintf(f, ", \"target_scale\": ");
		json_str(f, t->scale);
		fprintf(f, ",\n     \"joints\": %d, \"points\": %d, \"pairs\": %d, \"problems\": %d, "
			   "\"take_frames\": %d, \"anchored_problems\": %d, \"limb_resolves\": %d, \"replay_identical\": %d,\n",
			t->joints, t->np, t->npairs, t->nframes, t->take_frames, r->anchored,
			t->resolves, t->replay_identical);
		fprintf(f, "     \"reference_seconds\": ");
		json_num(f, t->ref_seconds);
		fprintf(f, ",\n     \"retargeter\": {\"median_excess\": ");
		json_num(f, r->prod_med_ex);
		fprintf(f, ", \"iterations_per_frame\": ");
		json_num(f, r->prod_iters);
		fprintf(f, ", \"median_us\": ");
		json_num(f, r->prod_med_us);
		fprintf(f, ", \"p99_us\": ");
		json_num(f, r->prod_p99_us);
		fprintf(f, ", \"max_us\": ");
		json_num(f, r->prod_max_us);
		fprintf(f, "},\n     \"solvers\": [\n");
		for (int k = 0; k < r->nsr; k++) {
			const solver_report *s = &r->sr[k];
			fprintf(f, "       {\"name\": ");
			json_str(f, s->s->name);
			fprintf(f, ", \"description\": ");
			json_str(f, s->s->what);
			fprintf(f, ", \"objective\": \"%s\",\n        \"reached\": %s, \"capped\": %s, "
				   "\"budget_upper_bound_only\": %s, \"sweep_seconds\": ",
				s->s->objective == OBJ_ANCHORED ? "eq5+anchor" : "eq5",
				s->chosen >= 0 ? "true" : "false", s->capped ? "true" : "false",
				s->loose ? "true" : "false");
			json_num(f, s->seconds);
			if (s->error[0]) {
				fprintf(f, ", \"error\": ");
				json_str(f, s->error);
			}
			fprintf(f, ",\n        \"at_target\": ");
			if (s->chosen >= 0)
				json_run(f, &s->runs[s->chosen]);
			else
				fprintf(f, "null");
			fprintf(f, ",\n        \"first_frame\": ");
			if (s->first_budget > 0) {
				fprintf(f, "{\"budget\": %d, \"us\": ", s->first_budget);
				json_num(f, s->first_us);
				fprintf(f, ", \"excess\": ");
				json_num(f, s->first_ex);
				fprintf(f, "}");
			} else {
				fprintf(f, "null");
			}
			fprintf(f, ",\n        \"sweep\": [");
			for (int j = 0; j < s->nruns; j++) {
				fprintf(f, "%s\n          ", j ? "," : "");
				json_run(f, &s->runs[j]);
			}
			fprintf(f, "]}%s\n", k + 1 < r->nsr ? "," : "");
		}
		fprintf(f, "     ]}%s\n", i + 1 < ntr ? "," : "");
	}
	fprintf(f, "  ]\n}\n");
	if (fclose(f)) {
		fprintf(stderr, "retarget-bench: %s: write error\n", path);
		return 1;
	}
	return 0;
}

/* ------------------------------------------------------------ the plot */

/* One panel per take: median time per frame against median relative
 * excess, one line per solver over its budget sweep (full runs). Excess
 * at or below 1e-12 (including the odd frame where a solver beats the
 * reference) is drawn at 1e-12. */
static int write_png(const char *path, const take_report *tr, int ntr, const opts *o)
{
	const char *term = "pngcairo size %d,%d font 'Sans,10'";
	if (system("gnuplot -e 'set terminal pngcairo' >/dev/null 2>&1") != 0) {
		if (system("gnuplot -e 'set terminal png' >/dev/null 2>&1") != 0) {
			fprintf(stderr, "retarget-bench: gnuplot (with a png terminal) not found: "
					"no plot written\n");
			return 0;
		}
		term = "png size %d,%d";
	}
	FILE *g = popen("gnuplot", "w");
	if (!g) {
		fprintf(stderr, "retarget-bench: cannot run gnuplot: %s\n", strerror(errno));
		return 1;
	}
	const int cols = ntr > 1 ? 2 : 1, rows = (ntr + cols - 1) / cols;
	for (int i = 0; i < ntr; i++)
		for (int k = 0; k < tr[i].nsr; k++) {
			const solver_report *s = &tr[i].sr[k];
			fprintf(g, "$d%d_%d << EOD\n", i, k);
			int any = 0;
			for (int j = 0; j < s->nruns; j++) {
				const run_stats *r = &s->runs[j];
				if (r->nframes != tr[i].t.nframes || !isfinite(r->med_ex))
					continue;
				fprintf(g, "%.6g %.6g %d\n", r->med_us, fmax(r->med_ex, 1e-12),
					r->budget);
				any = 1;
			}
			if (!any)
				fprintf(g, "NaN NaN 0\n");
			fprintf(g, "EOD\n");
		}
	fprintf(g, "set terminal ");
	fprintf(g, term, 700 * cols, 520 * rows);
	fprintf(g, "\nset output '%s'\n", path);
	fprintf(g, "set multiplot layout %d,%d title 'retarget-bench: time per frame vs "
		   "stress excess (one core; points: iteration budgets)' noenhanced\n",
		rows, cols);
	fprintf(g, "set logscale xy\nset format y '10^{%%L}'\nset grid\nset key bottom left\n"
		   "set xlabel 'median time per frame (us)'\n"
		   "set ylabel 'median relative excess over reference'\n");
	for (int i = 0; i < ntr; i++) {
		const bench_take *t = &tr[i].t;
		fprintf(g, "set title '%s: %d joints, %d points, %d problems' noenhanced\n", t->name,
			t->joints,
			t->np, t->nframes);
		fprintf(g, "plot ");
		for (int k = 0; k < tr[i].nsr; k++)
			fprintf(g, "$d%d_%d using 1:2 with linespoints lw 2 pt %d title '%s' noenhanced, ", i, k,
				k + 4, tr[i].sr[k].s->name);
		fprintf(g, "%g with lines dt 2 lc rgb 'gray40' title 'target'\n", o->target);
	}
	fprintf(g, "unset multiplot\n");
	int rc = pclose(g);
	if (rc != 0) {
		fprintf(stderr, "retarget-bench: gnuplot failed (status %d)\n", rc);
		return 1;
	}
	return 0;
}

/* ------------------------------------------------------------ options */

static int bad(const char *fmt, const char *a)
{
	fprintf(stderr, "retarget-bench: ");
	fprintf(stderr, fmt, a);
	fprintf(stderr, "\nTry 'retarget-bench --help'.\n");
	return 2;
}

static int parse_int(const char *s, int lo, int *v)
{
	char *e;
	errno = 0;
	long x = strtol(s, &e, 10);
	if (!*s || *e || errno || x < lo || x > 100000000)
		return -1;
	*v = (int)x;
	return 0;
}

static int parse_pos(const char *s, double *v)
{
	char *e;
	errno = 0;
	double x = strtod(s, &e);
	if (!*s || *e || errno || !isfinite(x) || x <= 0)
		return -1;
	*v = x;
	return 0;
}

static int parse_args(int argc, char **argv, opts *o)
{
	enum { O_JSON = 256, O_PNG, O_QUICK, O_FRAMES, O_SYN, O_SCALE, O_SOLVERS, O_TARGET,
	       O_FLOOR, O_REF, O_SECONDS, O_BUDGET, O_CPU, O_REPEAT };
	static const struct option lo[] = {
		{"json", required_argument, 0, O_JSON},
		{"png", required_argument, 0, O_PNG},
		{"quick", no_argument, 0, O_QUICK},
		{"frames", required_argument, 0, O_FRAMES},
		{"synthetic", required_argument, 0, O_SYN},
		{"scale", required_argument, 0, O_SCALE},
		{"solvers", required_argument, 0, O_SOLVERS},
		{"target", required_argument, 0, O_TARGET},
		{"floor", required_argument, 0, O_FLOOR},
		{"ref-iters", required_argument, 0, O_REF},
		{"max-seconds", required_argument, 0, O_SECONDS},
		{"max-budget", required_argument, 0, O_BUDGET},
		{"cpu", required_argument, 0, O_CPU},
		{"repeat", required_argument, 0, O_REPEAT},
		{"help", no_argument, 0, 'h'},
		{0, 0, 0, 0},
	};
	memset(o, 0, sizeof *o);
	o->synthetic = -1;
	o->max_seconds = -1;
	o->target = 1e-3;
	o->floor = 1e-6;
	o->ref_iters = 5000;
	o->max_budget = 5000;
	o->cpu = -1;
	o->repeat = -1;
	int c;
	opterr = 0;
	while ((c = getopt_long(argc, argv, "h", lo, NULL)) != -1) {
		switch (c) {
		case O_JSON:
			o->json = optarg;
			break;
		case O_PNG:
			o->png = optarg;
			break;
		case O_QUICK:
			o->quick = 1;
			break;
		case O_FRAMES:
			if (parse_int(optarg, 0, &o->frames))
				return bad("--frames '%s': expected a count >= 0", optarg);
			break;
		case O_SYN:
			if (parse_int(optarg, 0, &o->synthetic))
				return bad("--synthetic '%s': expected a frame count >= 0", optarg);
			break;
		case O_SCALE:
			o->scale = optarg;
			break;
		case O_SOLVERS:
			o->solvers = optarg;
			break;
		case O_TARGET:
			if (parse_pos(optarg, &o->target))
				return bad("--target '%s': expected a number > 0", optarg);
			break;
		case O_FLOOR:
			if (parse_pos(optarg, &o->floor))
				return bad("--floor '%s': expected a number > 0", optarg);
			break;
		case O_REF:
			if (parse_int(optarg, 1, &o->ref_iters))
				return bad("--ref-iters '%s': expected a count >= 1", optarg);
			break;
		case O_SECONDS:
			if (parse_pos(optarg, &o->max_seconds))
				return bad("--max-seconds '%s': expected a number > 0", optarg);
			break;
		case O_BUDGET:
			if (parse_int(optarg, 1, &o->max_budget))
				return bad("--max-budget '%s': expected a count >= 1", optarg);
			break;
		case O_CPU:
			if (parse_int(optarg, 0, &o->cpu))
				return bad("--cpu '%s': expected a CPU number", optarg);
			break;
		case O_REPEAT:
			if (parse_int(optarg, 1, &o->repeat))
				return bad("--repeat '%s': expected a count >= 1", optarg);
			break;
		case 'h':
			fputs(usage_text, stdout);
			exit(0);
		default:
			return bad("unknown or incomplete option '%s'", argv[optind - 1]);
		}
	}
	for (int i = optind; i < argc; i++) {
		if (o->ntakes == (int)(sizeof o->takes / sizeof *o->takes))
			return bad("too many takes (at most %s)", "64");
		o->takes[o->ntakes++] = argv[i];
	}
	if (o->synthetic < 0)
		o->synthetic = o->quick ? 6 : 240;
	if (o->max_seconds < 0)
		o->max_seconds = o->quick ? 2 : 60;
	if (o->repeat < 0)
		o->repeat = o->quick ? 1 : 5;
	if (o->floor > o->target)
		o->floor = o->target;
	return 0;
}

static int solver_selected(const opts *o, const bench_solver *sv)
{
	const char *name = sv->name;
	if (!o->solvers)
		return !sv->optional;
	const size_t n = strlen(name);
	for (const char *p = o->solvers; *p;) {
		const char *e = strchr(p, ',');
		size_t len = e ? (size_t)(e - p) : strlen(p);
		if (len == n && !strncmp(p, name, n))
			return 1;
		p += len + (e ? 1 : 0);
	}
	return 0;
}

/* Pin to one core: every solver sees the same core, caches and clock. */
static int pin(int want)
{
	cpu_set_t set;
	CPU_ZERO(&set);
	if (sched_getaffinity(0, sizeof set, &set))
		return -1;
	int cpu = want;
	if (cpu < 0)
		for (int c = CPU_SETSIZE - 1; c >= 0 && cpu < 0; c--)
			if (CPU_ISSET(c, &set))
				cpu = c;
	if (cpu < 0 || cpu >= CPU_SETSIZE || !CPU_ISSET(cpu, &set)) {
		fprintf(stderr, "retarget-bench: CPU %d is not available to this process\n", want);
		return -1;
	}
	CPU_ZERO(&set);
	CPU_SET(cpu, &set);
	if (sched_setaffinity(0, sizeof set, &set)) {
		fprintf(stderr, "retarget-bench: sched_setaffinity(%d): %s\n", cpu, strerror(errno));
		return -1;
	}
	return cpu;
}

/* ------------------------------------------------------------ main */

static void summarise_production(take_report *tr)
{
	const bench_take *t = &tr->t;
	const int nf = t->nframes;
	double *v = malloc(sizeof(double) * (size_t)nf);
	if (!v)
		return;
	double it = 0;
	tr->anchored = 0;
	for (int f = 0; f < nf; f++) {
		v[f] = rel_excess(t->prod_obj[f], t->ref[OBJ_ANCHORED][f]);
		it += t->prod_iters[f];
		tr->anchored += t->mu[f] > 0;
	}
	tr->prod_med_ex = quantile(v, nf, 0.5);
	tr->prod_iters = it / nf;
	memcpy(v, t->prod_us, sizeof(double) * (size_t)nf);
	tr->prod_med_us = quantile(v, nf, 0.5);
	tr->prod_p99_us = quantile(v, nf, 0.99);
	tr->prod_max_us = v[nf - 1];
	free(v);
}

int main(int argc, char **argv)
{
	opts o;
	int rc = parse_args(argc, argv, &o);
	if (rc)
		return rc;

	const bench_solver *all;
	const int nall = bench_solvers(&all);
	if (o.solvers)
		for (const char *p = o.solvers; *p;) {
			const char *e = strchr(p, ',');
			size_t len = e ? (size_t)(e - p) : strlen(p);
			int ok = 0;
			for (int i = 0; i < nall; i++)
				ok |= strlen(all[i].name) == len && !strncmp(all[i].name, p, len);
			if (!ok)
				return bad("--solvers: unknown or not compiled-in solver in '%s'",
					   o.solvers);
			p += len + (e ? 1 : 0);
		}

	const int cpu = pin(o.cpu);
	if (cpu < 0)
		return 1;

	/* The takes. */
	char paths[64][1024];
	const char *takes[65];
	int ntakes = 0;
	if (o.ntakes)
		for (int i = 0; i < o.ntakes; i++) {
			if (access(o.takes[i], R_OK)) {
				fprintf(stderr, "retarget-bench: %s: %s\n", o.takes[i], strerror(errno));
				return 2;
			}
			takes[ntakes++] = o.takes[i];
		}
	else
		for (size_t i = 0; i < sizeof default_takes / sizeof *default_takes; i++) {
			snprintf(paths[i], sizeof paths[i], "%s/%s", RT_BENCH_MOCAP, default_takes[i]);
			if (access(paths[i], R_OK)) {
				fprintf(stderr, "retarget-bench: %s not found: skipped\n", paths[i]);
				continue;
			}
			takes[ntakes++] = paths[i];
		}
	const int ntr_max = ntakes + (o.synthetic > 0);
	if (ntr_max == 0) {
		fprintf(stderr, "retarget-bench: no takes\n");
		return 2;
	}
	take_report *tr = calloc((size_t)ntr_max, sizeof *tr);
	if (!tr)
		return 1;

	char model[256];
	cpu_model(model, sizeof model);
	printf("retarget-bench: %s build; %s, pinned to CPU %d; CPU has avx2 %s, fma %s, "
	       "avx512f %s; rt_solver kernels: %s (chosen at run time; scalar%s compiled in); "
	       "solvers:",
	       RT_BENCH_BUILD_TYPE, model, cpu, __builtin_cpu_supports("avx2") ? "yes" : "no",
	       __builtin_cpu_supports("fma") ? "yes" : "no",
	       __builtin_cpu_supports("avx512f") ? "yes" : "no",
	       rt_solver_isa_name(rt_solver_isa_best()),
#if defined(__x86_64__) && !defined(RT_SOLVER_SCALAR)
	       ", avx2, avx512"
#else
	       " only"
#endif
	);
	for (int i = 0; i < nall; i++)
		if (solver_selected(&o, &all[i]))
			printf(" %s", all[i].name);
	printf("\n");
	if (!bench_have_lbfgs())
		printf("  (liblbfgs not found at configure time: skipped)\n");
	if (!bench_have_ceres())
		printf("  (Ceres not found at configure time: skipped)\n");
	for (int i = 0; i < nall; i++)
		if (solver_selected(&o, &all[i]))
			printf("  %-12s %s\n", all[i].name, all[i].what);
	printf("Accuracy: per frame, relative excess (f - f_ref) / f_ref over a reference from "
	       "the same start (our solver, %d iterations, gtol 0); reported: the smallest "
	       "iteration budget with median excess <= %.0e ('!': not reached, best shown; '*': the "
	       "time cap cut the budget's bisection short, an upper bound). "
	       "Every solver's own stopping test is off: it runs its budget. Times: that budget "
	       "run %d time%s from a fresh state, each frame's fastest.\n",
	       o.ref_iters, o.target, o.repeat, o.repeat > 1 ? "s" : "");
	fflush(stdout);

	bench_record_opts ro = {o.scale, o.quick ? 20 : 0, o.frames};
	int ntr = 0, status = 0;
	for (int i = 0; i < ntr_max; i++) {
		take_report *r = &tr[ntr];
		rt_err err = {""};
		int64_t t0 = rt_now_ns();
		if (i < ntakes)
			rc = bench_take_record_file(&r->t, takes[i], &ro, &err);
		else
			rc = bench_take_record_synthetic(&r->t, o.synthetic, &ro, &err);
		if (!rc) {
			bench_take_replay(&r->t);
			rc = bench_take_references(&r->t, o.ref_iters, &err);
		}
		if (rc) {
			fprintf(stderr, "retarget-bench: %s\n", err.msg);
			bench_take_free(&r->t);
			status = 2;
			continue;
		}
		fprintf(stderr, "retarget-bench: %s: %d problems recorded and referenced in %.1f s\n",
			r->t.name, r->t.nframes, elapsed_s(t0));
		summarise_production(r);

		const bench_take *t = &r->t;
		scratch sc;
		sc.sink = 0;
		sc.us = malloc(sizeof(double) * (size_t)t->nframes);
		sc.ex = malloc(sizeof(double) * (size_t)t->nframes);
		sc.setup = malloc(sizeof(double) * (size_t)t->nframes);
		sc.solve = malloc(sizeof(double) * (size_t)t->nframes);
		sc.x = malloc(sizeof(double[3]) * (size_t)t->np);
		r->sr = calloc((size_t)nall, sizeof *r->sr);
		if (!sc.us || !sc.ex || !sc.setup || !sc.solve || !sc.x || !r->sr) {
			fprintf(stderr, "retarget-bench: out of memory\n");
			return 1;
		}
		for (int k = 0; k < nall; k++) {
			if (!solver_selected(&o, &all[k]))
				continue;
			solver_report *s = &r->sr[r->nsr++];
			s->s = &all[k];
			s->chosen = s->best = -1;
			s->first_budget = -1;
			s->first_us = s->first_ex = NAN;
			sweep(s, t, &o, &sc);
			if (s->error[0]) {
				fprintf(stderr, "retarget-bench: %s on %s: %s\n", s->s->name, t->name,
					s->error);
				status = 1;
			}
			fprintf(stderr, "retarget-bench: %s: %s swept in %.1f s\n", t->name,
				s->s->name, s->seconds);
		}
		free(sc.us);
		free(sc.ex);
		free(sc.setup);
		free(sc.solve);
		free(sc.x);
		print_take(r, &o);
		fflush(stdout);
		ntr++;
	}
	if (ntr > 0)
		print_growth(tr, ntr);
	if (ntr > 0 && o.json && write_json(o.json, tr, ntr, &o, cpu))
		status = 1;
	if (ntr > 0 && o.png && write_png(o.png, tr, ntr, &o))
		status = 1;
	for (int i = 0; i < ntr; i++) {
		for (int k = 0; k < tr[i].nsr; k++)
			free(tr[i].sr[k].runs);
		free(tr[i].sr);
		bench_take_free(&tr[i].t);
	}
	free(tr);
	return status;
}
